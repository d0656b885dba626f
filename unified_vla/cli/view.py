"""``uvla view DATASET``: log an episode to Rerun (images per view, state and action curves,
trajectory, task and success), saved to an ``.rrd`` file offline or shown in a spawned viewer.

Entity layout: ``camera/<view>`` images, ``state/<channel>`` and ``action/<channel>`` scalar
series named after the embodiment YAML, ``trajectory`` (the EEF path of an arm, or the
ground path of a base, from the state channels of family ``eef_position`` / ``base_pose``),
``task`` text and ``success`` scalar, all on the ``step`` timeline with episode ``episode``.
"""

from __future__ import annotations

from pathlib import Path

import typer

from unified_vla.cli._common import console, user_errors
from unified_vla.data.viewing import view_dataset


@user_errors
def view_command(
    dataset: Path = typer.Argument(..., help="Dataset folder written by uvla collect."),
    episode: list[int] = typer.Option(None, "--episode", "-e", help="Episode index (repeatable; default 0)."),
    save: Path | None = typer.Option(None, "--save", help="Write a .rrd file instead of spawning the viewer."),
    figure: Path | None = typer.Option(None, "--figure", help="Also (or, with no --save, only) draw the first episode as a PNG."),
) -> None:
    """Log an episode to Rerun: camera images, state/action curves, trajectory, success."""
    spawn = save is None and figure is None
    logged = view_dataset(dataset, episode or None, save, spawn=spawn, figure=figure)
    lines = []
    if save:
        lines.append(f"saved {save} ({save.stat().st_size} bytes); open it with `rerun {save}`")
    if figure:
        lines.append(f"figure {figure}")
    if spawn:
        lines.append("sent to the viewer")
    console.print(f"episodes {', '.join(map(str, logged))} of {dataset}: " + "; ".join(lines))
