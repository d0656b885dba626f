"""``uvla demo``: the README's main job on the embedded default.

Today it exercises the shared contracts end to end on every shipped embodiment: render the
prompt, normalise a synthetic trajectory with per-dataset quantile stats, pack it into the
unified ``[H, K]`` tensor, unpack and un-normalise, and report the mask and the round-trip
error. Later stages (collect -> T2A -> CPT -> SFT -> eval) are appended as they land.
"""

from __future__ import annotations

import numpy as np
import typer
from rich.table import Table

from unified_vla.action_space import ChannelStats, make_normalizer, pack_actions, unpack_actions
from unified_vla.cli._common import console, user_errors
from unified_vla.cli.presets import presets_table
from unified_vla.cli.prompt import embodiments_table
from unified_vla.embodiment import list_embodiments
from unified_vla.presets import DEFAULT_PRESET, get_preset


@user_errors
def demo(
    preset: str = typer.Option(DEFAULT_PRESET, "--preset", help="Preset whose action tensor shape is used."),
    seed: int = typer.Option(0, "--seed", help="Seed of the synthetic trajectories."),
) -> None:
    """Run the tiny end-to-end job on the embedded default (currently: the shared contracts)."""
    chosen = get_preset(preset)
    horizon, action_dim = chosen.action.horizon, chosen.action.action_dim
    console.print(embodiments_table())
    console.print(presets_table())
    rng = np.random.default_rng(seed)
    prompts: list[tuple[str, str]] = []

    table = Table(title=f"Pack / unpack round trip ({preset}: H={horizon}, K={action_dim}, {chosen.action.normalization})",
                  title_justify="left")
    for column in ("embodiment", "c", "H_task", "active cells", "max |round-trip error|"):
        table.add_column(column)
    for body in list_embodiments():
        c = body.num_action_channels
        steps = min(body.chunk_size, horizon)
        # A synthetic "dataset": a smooth random walk per channel with its own scale.
        scale = rng.uniform(0.01, 2.0, size=c)
        trajectory = np.cumsum(rng.normal(size=(500, c)) * scale, axis=0)  # [N, c]
        normalizer = make_normalizer(chosen.action.normalization, ChannelStats.from_array(trajectory))
        chunk = trajectory[100 : 100 + steps]  # [H_task, c]
        packed, mask = pack_actions(normalizer.normalize(chunk), horizon, action_dim)  # [H, K] x2
        restored = normalizer.unnormalize(unpack_actions(packed, c, steps))
        clipped = np.abs(normalizer.normalize(chunk)) >= 1.0
        error = np.abs(restored - chunk)[~clipped].max(initial=0.0)
        table.add_row(body.name, str(c), str(steps), f"{int(mask.sum())}/{mask.size}", f"{error:.2e}")
        prompts.append((body.name, body.render_prompt("pick up the red block")))
    console.print(table)
    for name, sentence in prompts:
        console.print(f"[bold]{name}[/]: {sentence}", highlight=False, soft_wrap=True)
    console.print("[dim]Unclipped values round-trip up to float32 packing precision; clipped ones saturate at ±1.[/]")
