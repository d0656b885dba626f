"""``uvla collect``: scripted-expert demonstrations written as a LeRobot (v3) dataset (``unified_vla.data.collect``)."""

from __future__ import annotations

from pathlib import Path

import typer

from unified_vla.cli._common import console, user_errors
from unified_vla.data.collect import collect


@user_errors
def collect_command(
    env: str = typer.Option(..., "--env", help="Suite env id, e.g. uvla/TabletopPickPlace-v0."),
    episodes: int = typer.Option(..., "--episodes", "-n", help="Number of episodes to write (successful ones unless --keep-failures)."),
    out: Path = typer.Option(..., "--out", help="Dataset folder to create."),
    seed: int | None = typer.Option(None, "--seed", help="Seed of the first episode (default 0, or after the last one with --append)."),
    noise: float = typer.Option(0.0, "--noise", help="Executed-action noise, a fraction of each channel's half-range (not grippers); labels stay clean."),
    split: str = typer.Option("train", "--split", help="Instruction/layout split: train or heldout."),
    resolution: int = typer.Option(64, "--resolution", help="Camera image side in pixels (64..224)."),
    num_envs: int = typer.Option(1, "--num-envs", help="Parallel envs (subprocesses for MuJoCo and SUMO)."),
    overwrite: bool = typer.Option(False, "--overwrite", help="Replace an existing dataset at --out."),
    append: bool = typer.Option(False, "--append", help="Add episodes to an existing dataset at --out."),
    keep_failures: bool = typer.Option(False, "--keep-failures", help="Also write episodes the expert failed."),
    rerun: Path | None = typer.Option(None, "--rerun", help="Also record the written episodes to this .rrd file."),
    repo_id: str | None = typer.Option(None, "--repo-id", help="LeRobot repo id stored in the dataset (default uvla/<folder name>)."),
    paired: bool = typer.Option(False, "--paired", help="Collect every room once per target its split may name (same layout, another instruction)."),
) -> None:
    """Run the scripted expert and write a LeRobot dataset of its demonstrations."""
    summary = collect(
        env, episodes, out, seed=seed, noise=noise, split=split, resolution=resolution, num_envs=num_envs,
        overwrite=overwrite, append=append, keep_failures=keep_failures, rerun=rerun, repo_id=repo_id,
        show_progress=True, paired=paired,
    )
    from rich.table import Table

    table = Table(title=f"uvla collect: {summary.root}", title_justify="left")
    for column in ("env", "embodiment", "episodes", "frames", "expert success", "seeds"):
        table.add_column(column)
    seeds = f"{summary.seeds[0]}..{summary.seeds[-1]}" if summary.seeds else "-"
    table.add_row(
        summary.env_id, summary.embodiment, str(summary.episodes_written), str(summary.frames_written),
        f"{summary.successes}/{summary.attempts} ({100 * summary.expert_success_rate:.0f}%)", seeds,
    )
    console.print(table)
    if rerun:
        console.print(f"rerun recording: {rerun}")
