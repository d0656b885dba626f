"""``uvla presets [show NAME]``: the validated model presets."""

from __future__ import annotations

import typer
import yaml
from rich.markup import escape
from rich.syntax import Syntax
from rich.table import Table

from unified_vla.cli._common import console, user_errors
from unified_vla.presets import DEFAULT_PRESET, get_preset, preset_names

app = typer.Typer(help="Model presets: the Qwen-VLA and pi0 designs at tiny / small / full sizes.")


@app.callback(invoke_without_command=True)
@user_errors
def list_presets(ctx: typer.Context) -> None:
    """List the presets (or `uvla presets show NAME` for one)."""
    if ctx.invoked_subcommand is None:
        console.print(presets_table())


def presets_table() -> Table:
    table = Table(title="Presets", title_justify="left")
    for column in ("name", "backbone", "expert", "H", "K", "norm", "description"):
        table.add_column(column)
    for name in preset_names():
        preset = get_preset(name)
        b, e = preset.backbone, preset.expert
        table.add_row(
            name + (" (default)" if name == DEFAULT_PRESET else ""),
            f"{b.architecture} d={b.text_hidden_size} L={b.text_layers}",
            f"{e.architecture} d={e.width} L={e.depth}" + (" cached-ctx" if e.context_cached else ""),
            str(preset.action.horizon), str(preset.action.action_dim), preset.action.normalization,
            escape(preset.description),
        )
    return table


@app.command()
@user_errors
def show(
    name: str = typer.Argument(..., help="Preset name, e.g. qwen-vla-tiny."),
    params: bool = typer.Option(True, "--params/--no-params", help="Count parameters on the meta device."),
) -> None:
    """Print one preset's every field and its parameter breakdown (meta device, no weights)."""
    preset = get_preset(name)
    console.print(Syntax(yaml.safe_dump(preset.model_dump(), sort_keys=False), "yaml", theme="ansi_dark"))
    if params:
        console.print(parameter_table(name))


def parameter_table(name: str) -> Table:
    from unified_vla.models.param_report import parameter_breakdown  # heavy: torch + transformers

    table = Table(title=f"Parameters of {name} (counted on the meta device)", title_justify="left")
    for column, justify in (("component", "left"), ("ours", "right"), ("paper", "right"), ("diff", "right")):
        table.add_column(column, justify=justify)
    for row in parameter_breakdown(get_preset(name)):
        diff = "" if row.deviation is None else f"{row.deviation:+.1%}"
        table.add_row(row.component, _human(row.ours), "" if row.paper is None else _human(row.paper), diff)
    return table


def _human(n: float) -> str:
    for unit, scale in (("B", 1e9), ("M", 1e6), ("k", 1e3)):
        if n >= scale:
            return f"{n / scale:.3g}{unit}" if n < 100 * scale else f"{n / scale:.4g}{unit}"
    return str(int(n))
