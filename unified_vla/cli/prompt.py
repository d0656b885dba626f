"""``uvla prompt ...``: embodiment prompts (render, list, validate, scaffold a new robot)."""

from __future__ import annotations

from pathlib import Path

import typer
from rich.markup import escape
from rich.table import Table

from unified_vla.cli._common import console, err_console, user_errors
from unified_vla.embodiment import (
    NAME_PATTERN,
    CAMERA_VIEWS,
    FAMILY_UNITS,
    list_embodiments,
    load_embodiment,
    load_embodiment_file,
)
from unified_vla.errors import ConfigError

app = typer.Typer(
    help="Embodiment prompts: one YAML per robot body in prompts/, rendered into the prompt sentence.",
    no_args_is_help=True,
)


PRESET_HELP = "Model preset (uvla presets): say when chunk_size exceeds its horizon H, and what is used instead."


@app.command()
@user_errors
def render(
    embodiment: str = typer.Option(..., "--embodiment", "-e", help="Embodiment name (prompts/NAME.yaml) or path to a YAML file."),
    instruction: str = typer.Option(..., "--instruction", "-i", help="The task, e.g. 'put the spoon on the towel'."),
    fps: float | None = typer.Option(None, "--fps", help="Override the control frequency in Hz."),
    chunk: int | None = typer.Option(None, "--chunk", help="Override the number of predicted steps."),
    preset: str | None = typer.Option(None, "--preset", help="Render the chunk this model preset is prompted with "
                                      "(the file's chunk_size, at most the preset's horizon; pi0: all H)."),
) -> None:
    """Print the embodiment prompt sentence on stdout (and nothing else; a note on stderr with --preset)."""
    body = load_embodiment(embodiment)
    if preset is not None:
        if chunk is not None:
            raise ConfigError("--chunk", chunk, "give --chunk or --preset, not both (--preset renders the chunk "
                              "that preset's model is prompted with)")
        model = _preset(preset)
        chunk = prompted_chunk(body, model)
        note = chunk_note(body, model)
        if note:
            err_console.print(f"note: {escape(note)}", soft_wrap=True)
    typer.echo(body.render_prompt(instruction, fps=fps, chunk_size=chunk))


def _preset(name: str):
    from unified_vla.presets import get_preset

    try:
        return get_preset(name)
    except ConfigError as err:  # an unknown name: one line naming the option, with the close ones
        raise ConfigError("--preset", name, err.allowed, suggestions=err.suggestions) from None


def prompted_chunk(body, preset) -> int:
    """The steps a prompt of ``body`` asks ``preset``'s model for: the data pipeline's and the policy's
    ``label_steps`` (the chunk, at most H; openpi's pi0 supervises, and so prompts, all H)."""
    horizon = preset.action.horizon
    return horizon if preset.action.supervised_horizon == "horizon" else min(body.chunk_size, horizon)


def chunk_note(body, preset) -> str | None:
    """One line when ``body``'s chunk_size is more than ``preset`` can predict, else None. Said before training by
    ``prompt validate / render --preset``, ``data check`` and ``uvla stage``: a 50-step chunk under a 16-step
    horizon trains, prompts and serves 16 steps, and the user who wrote 50 used to learn it from the served
    actions' shape."""
    horizon = preset.action.horizon
    if body.chunk_size <= horizon:
        return None
    steps = min(body.chunk_size, horizon)
    return (f"{body.name}: chunk_size {body.chunk_size} exceeds {preset.name}'s horizon H = {horizon}: {steps} are "
            f"used (the prompt asks for the next {prompted_chunk(body, preset)}, a policy returns {steps} actions per "
            f"chunk); set chunk_size <= {horizon} to say so in the file, or pick a preset with a longer horizon")


@app.command("list")
@user_errors
def list_() -> None:
    """Show every known embodiment as a table."""
    console.print(embodiments_table())


def embodiments_table() -> Table:
    table = Table(title="Embodiments", title_justify="left")
    for column in ("name", "tag", "kind", "arms", "waist", "base", "fps", "chunk", "channels", "cameras"):
        table.add_column(column, justify="right" if column in ("fps", "chunk", "channels") else "left")
    for body in list_embodiments():
        table.add_row(
            body.name, body.robot_tag, body.kind, body.arms, _yes(body.waist), _yes(body.mobile_base),
            f"{body.control_frequency_hz:g}", str(body.chunk_size), str(body.num_action_channels),
            ", ".join(body.cameras),
        )
    return table


@app.command()
@user_errors
def validate(
    files: list[Path] = typer.Argument(..., help="YAML files to check."),
    preset: str | None = typer.Option(None, "--preset", help=PRESET_HELP),
) -> None:
    """Check embodiment YAML files; exits 1 if any is invalid, naming file, field and value."""
    model = _preset(preset) if preset is not None else None  # a bad --preset: one line, exit 2, before any file
    failures = 0
    for file in files:
        try:
            body = load_embodiment_file(file)
        except ConfigError as err:
            failures += 1
            err_console.print(f"[red]✗[/] {escape(str(err))}")
        else:
            console.print(f"[green]✓[/] {escape(str(file))}: {body.name} ({body.num_action_channels} action channels)")
            note = chunk_note(body, model) if model is not None else None
            if note:
                console.print(f"  note: {escape(note)}")
    if failures:
        raise typer.Exit(1)


@app.command()
@user_errors
def new(
    name: str = typer.Argument(..., help="Embodiment name: lowercase letters, digits, underscores."),
    out: Path | None = typer.Option(None, "--out", "-o", help="Where to write (default: prompts/NAME.yaml)."),
    force: bool = typer.Option(False, "--force", help="Overwrite an existing file."),
) -> None:
    """Scaffold a new embodiment YAML with every field commented; then edit, validate, render."""
    import re

    if not re.match(NAME_PATTERN, name):
        raise ConfigError("name", name, "use lowercase letters, digits and underscores, starting with a letter")
    path = out if out is not None else Path("prompts") / f"{name}.yaml"
    if path.stem != name:
        raise ConfigError("--out", str(path), f"the file must be named {name}.yaml (the name is the file stem)")
    if path.exists() and not force:
        raise ConfigError("--out", str(path), "the file exists; pass --force to overwrite it")
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(scaffold(name))
    load_embodiment_file(path)  # the scaffold itself must be valid
    console.print(f"wrote {escape(str(path))}: edit it, then `uvla prompt validate {escape(str(path))}`")


def scaffold(name: str) -> str:
    """A valid starting YAML (a single arm with EEF deltas + gripper) explaining every field."""
    families = "\n".join(f"#   {family:<24} units: {', '.join(units)}" for family, units in FAMILY_UNITS.items())
    return f"""\
# Embodiment prompt for '{name}'. The prompt sentence is the only way the model learns which
# body it drives, so describe the robot truthfully. Check with:
#   uvla prompt validate prompts/{name}.yaml
#   uvla prompt render --embodiment {name} --instruction "pick up the red block"

# Must equal the file name (without .yaml).
name: {name}
# The word(s) used in the sentence "The robot is <robot_tag> with ...".
robot_tag: {name}
# manipulation | navigation | human
kind: manipulation
# single | dual (manipulation, human) or none (navigation)
arms: single
# Does the robot have an actuated waist? (adds ", waist" to the sentence)
waist: false
# Is the robot on a mobile base? (adds ", and mobile base")
mobile_base: false
# Control frequency in Hz ("The control frequency is <fps> Hz.")
control_frequency_hz: 10
# Steps predicted per chunk, at most the preset's horizon H (16 for Qwen-VLA, 50 for pi0); a larger one
# is cut to H (`uvla prompt validate --preset P` says what is used).
chunk_size: 16
# Camera views in the order images are fed. Any lowercase names (a-z, 0-9, _), e.g. [front, gripper];
# conventional ones: {", ".join(CAMERA_VIEWS)}. A dataset stores view V under observation.images.V,
# or a mixture entry maps them: cameras: {{third_person: observation.images.front}}
cameras: [third_person, cam_wrist]
# Navigation only: how to read the (dx, dy, dtheta) waypoints, stated in the prompt, e.g.
# navigation:
#   waypoint_convention: "(dx, dy, dtheta) relative to the current pose in the robot's ground frame, x forward, y left, in metres and radians"
# The action channels, in the order they fill the leading columns of the [H, K] tensor
# (at most K = 32). Each has a name, a unit and a family:
{families}
# and optionally a range: [low, high] in its unit, what the body can execute: a policy's outputs are
# clipped to it (else to the range the training data covered); `uvla data check` warns when the data
# (q01..q99) leave it -- often a unit mismatch (degrees for rad, 0..100 for 0..1).
action_channels:
  - {{name: dx, unit: m, family: eef_position_delta}}
  - {{name: dy, unit: m, family: eef_position_delta}}
  - {{name: dz, unit: m, family: eef_position_delta}}
  - {{name: droll, unit: rad, family: eef_rotation_delta}}
  - {{name: dpitch, unit: rad, family: eef_rotation_delta}}
  - {{name: dyaw, unit: rad, family: eef_rotation_delta}}
  - {{name: gripper, unit: dimensionless, family: gripper}}
  # e.g. the gripper with its range (in place of the line above):
  # - {{name: gripper, unit: dimensionless, family: gripper, range: [0.0, 1.0]}}
# Proprio state channels, same format (optional; pi0 feeds them as one state token).
state_channels:
  - {{name: gripper, unit: dimensionless, family: gripper}}
# Free text for people; not part of the prompt.
description: ""
"""


def _yes(flag: bool) -> str:
    return "yes" if flag else "-"
