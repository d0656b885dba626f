"""``uvla data ...``: inspect mixtures (stats, show) and generate the auxiliary datasets.

Heavy imports (torch, lerobot, datasets) happen inside the commands, so ``uvla --help`` and
``uvla prompt render`` stay fast.
"""

from __future__ import annotations

from pathlib import Path

import typer
from rich.markup import escape
from rich.table import Table

from unified_vla.cli._common import console, user_errors

app = typer.Typer(help="Data: mixtures of LeRobot datasets, their stats, decoded samples, generators.", no_args_is_help=True)

MIXTURE_ARG = typer.Argument(..., help="Mixture name (data_mixtures/NAME.yaml) or path to a YAML file.")
STAGE_OPT = typer.Option(None, "--stage", help="Only the datasets of this stage (t2a, cpt, sft, rl).")
PRESET_OPT = typer.Option("qwen-vla-tiny", "--preset", help="Preset that fixes H, K and the normalisation mode.")
ROOT_OPT = typer.Option(None, "--data-root", help="Folder that relative dataset paths start from (default: cwd).")


def _open(mixture: str, stage: str | None, preset: str, data_root: Path | None, with_images: bool = True):
    from unified_vla.data.loader import open_mixture_for_preset
    from unified_vla.presets import get_preset

    return open_mixture_for_preset(mixture, get_preset(preset), stage=stage, data_root=data_root, with_images=with_images)


@app.command()
@user_errors
def check(mixture: str = MIXTURE_ARG, preset: str = PRESET_OPT, data_root: Path | None = ROOT_OPT) -> None:
    """Validate a mixture file and check each existing dataset against its embodiment prompt (action and
    state widths, cameras, fps, image sizes) from its meta/info.json, before any training; say when a prompt's
    chunk_size exceeds the preset's horizon and when a channel's data leave its declared range."""
    from unified_vla.cli.prompt import chunk_note
    from unified_vla.data.dataset import check_dataset_fits_prompt, declared_range_warnings
    from unified_vla.data.mixture import load_mixture
    from unified_vla.embodiment import embodiment_files
    from unified_vla.images import letterbox_geometry
    from unified_vla.presets import get_preset

    spec, source = load_mixture(mixture)
    model = get_preset(preset)
    size = model.backbone.image_size
    noted: set[str] = set()
    console.print(f"[green]✓[/] {escape(source)}: {spec.name}, {len(spec.datasets)} datasets, stages {', '.join(spec.stages)}")
    if spec.groups:
        console.print("group shares (exact): " + ", ".join(f"{g} {100 * s:.1f}%" for g, s in spec.groups.items()))
    root = Path(data_root) if data_root is not None else Path.cwd()
    for i, entry in enumerate(spec.datasets):
        console.print(f"  {escape(entry.path)}  weight={entry.weight}  loss={entry.loss}  group={entry.group or '-'}"
                      f"  stages={','.join(entry.stages)}")
        path = Path(entry.path) if Path(entry.path).is_absolute() else root / entry.path
        if entry.loss != "action":
            continue
        if not path.exists():
            console.print("    not created yet" + (" (uvla data prepare makes it)" if entry.create else ""))
            continue
        fit = check_dataset_fits_prompt(path, entry.embodiment, entry.cameras, source, f"datasets[{i}]")
        body = fit.embodiment
        prompt_file = embodiment_files().get(body.name, f"prompts/{body.name}.yaml")
        console.print(f"    [green]✓[/] fits {escape(str(prompt_file))}: {fit.action_width} action, "
                      f"{fit.state_width or 0} state channels")
        for view, key in fit.image_keys.items():
            shape = fit.info["features"][key]["shape"]
            height, width = (shape[0], shape[1]) if shape[-1] == 3 else (shape[1], shape[2])
            placed = letterbox_geometry(height, width, size)
            fitted = f"{size}x{size}" + ("" if placed[:2] == (size, size) else f" (letterboxed: {placed[1]}x{placed[0]} + black bars)")
            storage = fit.info["features"][key].get("dtype")
            console.print(f"      view {view} <- {escape(key)} ({storage}, {width}x{height} -> {fitted})")
        if abs(fit.fps - body.control_frequency_hz) > 1e-9:
            console.print(f"      fps: the dataset records {fit.fps:g} Hz, the prompt file says {body.control_frequency_hz:g} Hz; "
                          f"training prompts state the dataset's {fit.fps:g} Hz")
        note = chunk_note(body, model) if body.name not in noted else None
        noted.add(body.name)
        if note:
            console.print(f"      note: {escape(note)}", soft_wrap=True)
        for warning in declared_range_warnings(path, fit):
            console.print(f"      [yellow]warning[/]: {escape(warning)}", soft_wrap=True)


@app.command()
@user_errors
def stats(
    mixture: str = MIXTURE_ARG, stage: str | None = STAGE_OPT, preset: str = PRESET_OPT,
    data_root: Path | None = ROOT_OPT,
    json_out: Path | None = typer.Option(None, "--json", help="Also write the rows and per-dataset stats as JSON."),
) -> None:
    """Table of the mixture: dataset, embodiment, frames, episodes, weight, effective share; then each dataset's
    normalisation stats per channel (q01, q99, mean, std, min, max), as a checkpoint stores them."""
    if json_out is not None:  # before the datasets are opened: a bad target fails at once, not after the table
        _check_json_target(json_out)
    from unified_vla.presets import get_preset

    normalization = get_preset(preset).action.normalization
    opened = _open(mixture, stage, preset, data_root, with_images=False)
    table = Table(title=f"Mixture {opened.spec.name} ({escape(opened.source)})", title_justify="left")
    for column in ("dataset", "embodiment", "loss", "group", "frames", "episodes", "weight", "share", "stages"):
        table.add_column(column, justify="right" if column in ("frames", "episodes", "share") else "left")
    rows = opened.rows()
    for row in rows:
        weight = row["weight"] if isinstance(row["weight"], str) else f"{row['weight']:g}"
        weight = weight.replace("alpha", f"{opened.spec.alpha:g}")  # n^alpha -> n^0.43
        table.add_row(row["dataset"] + (" (synthetic)" if row["synthetic"] else ""), row["embodiment"], row["loss"], row["group"], str(row["frames"]),
                      str(row["episodes"]), weight, f"{100 * row['share']:.2f}%", ",".join(row["stages"]))
    console.print(table)
    if opened.spec.groups:
        totals: dict[str, float] = {}
        for row in rows:
            totals[row["group"]] = totals.get(row["group"], 0.0) + row["share"]
        console.print("group shares: " + ", ".join(f"{g} {100 * s:.2f}% (file: {100 * opened.spec.groups[g]:.1f}%)"
                                                   for g, s in totals.items()))
    console.print("normalisation stats are per dataset (never merged); a checkpoint stores them all.")
    for source in opened.sources:
        if source.stats is not None:
            console.print(stats_table(source, normalization))
    if json_out is not None:
        import json

        from unified_vla.errors import ConfigError

        try:
            json_out.write_text(json.dumps({"mixture": opened.spec.name, "rows": rows, "stats": opened.stats_dict()}, indent=2))
        except OSError as err:
            raise ConfigError("--json", str(json_out), f"cannot be written ({err.strerror})") from None
        console.print(f"wrote {escape(str(json_out))}")


def stats_table(source, normalization: str) -> Table:
    """One dataset's normalisation stats, a row per action and state channel: what its actions are normalised
    with in training and un-normalised with at inference (``quantile``: q01 -> -1, q99 -> +1; ``zscore``: mean, std)."""
    import numpy as np

    stats = source.stats
    table = Table(title=f"normalisation stats of {escape(source.name)} ({stats.embodiment}, {stats.frames} frames; "
                        f"this preset normalises by {normalization})", title_justify="left")
    for column in ("part", "channel", "unit", "q01", "q99", "mean", "std", "min", "max"):
        table.add_column(column, justify="left" if column in ("part", "channel", "unit") else "right")
    body = source.embodiment
    for part, channels, values in (("action", body.action_channels, stats.action), ("state", body.state_channels, stats.state)):
        if values is None:
            continue
        for i in range(values.channels):
            name, unit = (channels[i].name, channels[i].unit) if i < len(channels) else (f"[{i}]", "")
            table.add_row(part, name, unit, *(f"{float(np.asarray(getattr(values, k))[i]):.4g}"
                                              for k in ("q01", "q99", "mean", "std", "min", "max")))
    return table


def _check_json_target(path: Path) -> None:
    """``--json`` names a file to (over)write in a folder that exists: a folder, or a missing one, was a traceback."""
    from unified_vla.errors import ConfigError

    if path.is_dir():
        raise ConfigError("--json", str(path), "is a folder; name a file, e.g. stats.json inside it")
    if not path.parent.is_dir():
        raise ConfigError("--json", str(path), f"its folder {path.parent} does not exist; create it first or name a "
                          "file in an existing folder")


@app.command()
@user_errors
def show(
    mixture: str = MIXTURE_ARG, n: int = typer.Option(4, "--n", help="How many samples to decode."),
    seed: int = typer.Option(0, "--seed", help="Sampler seed (the same seed gives the same samples)."),
    stage: str | None = STAGE_OPT, preset: str = PRESET_OPT, data_root: Path | None = ROOT_OPT,
) -> None:
    """Decode samples drawn by the mixture sampler: prompt, images, active channels, mask summary."""
    import numpy as np

    from unified_vla.errors import ConfigError

    if n < 1:
        raise ConfigError("--n", n, "must be >= 1")
    opened = _open(mixture, stage, preset, data_root)
    for dataset, frame, draw in opened.sampler(seed=seed).take(n):
        source = opened.sources[dataset]
        sample = source.sample(frame, draw)
        mask = sample["action_mask"]  # [H, K]
        steps, channels = int(mask.any(axis=1).sum()), int(mask.any(axis=0).sum())
        label = f"{sample['loss']}, synthetic" if source.synthetic else sample["loss"]
        console.rule(f"draw {draw}: {escape(sample['dataset'])}[{frame}]  ({label})")
        def size_of(view: str, image) -> str:
            shape = source.lerobot.meta.features[source.image_keys[view]]["shape"]
            height, width = (shape[0], shape[1]) if shape[-1] == 3 else (shape[1], shape[2])
            return f"{view} {width}x{height} -> {image.shape[1]}x{image.shape[0]}" + (
                " (letterboxed)" if width != height and image.shape[0] == image.shape[1] else "")

        views = ", ".join(size_of(v, img) for v, img in sample["images"]) if sample["loss"] == "action" else \
            ", ".join(f"{v} {img.shape[1]}x{img.shape[0]}" for v, img in sample["images"])
        console.print(f"images (stored -> model): {views or '(none)'}")
        if sample["loss"] == "vl":
            console.print(f"question: {escape(sample['vl_question'])}\nanswer:   {escape(sample['vl_answer'])}")
            console.print(f"actions: none (mask all zero, {mask.shape[0]}x{mask.shape[1]})")
            continue
        names = source.embodiment.action_names
        shown = ", ".join(names[:6]) + (f", ... ({len(names)} in all)" if len(names) > 6 else "")
        console.print(f"prompt: {escape(sample['prompt'])}")
        console.print(f"embodiment: {sample['embodiment']}  active channels {channels}/{mask.shape[1]}: {shown}")
        console.print(f"mask: {steps}/{mask.shape[0]} steps x {channels} channels valid "
                      f"({int(mask.sum())} of {mask.size} entries)"
                      + ("" if steps == source.steps else f"; episode ends after {steps} of {source.steps} steps"))
        active = sample["actions"][:steps, :channels]
        console.print(f"normalised actions ({source.normalization}): min {active.min():+.3f} max {active.max():+.3f}; "
                      f"state channels {int(sample['state_mask'].sum())}")
        first = source.action_normalizer.unnormalize(active[:1])[0]
        console.print("first native action: " + escape(np.array2string(first[:8], precision=4, suppress_small=True))
                      + (" ..." if channels > 8 else ""))


@app.command()
@user_errors
def prepare(
    mixture: str = MIXTURE_ARG, stage: str | None = STAGE_OPT, data_root: Path | None = ROOT_OPT,
    episodes: int = typer.Option(20, "--episodes", help="Expert episodes per env dataset."),
    hands_episodes: int = typer.Option(8, "--hands-episodes", help="Episodes of the synthetic human hands."),
    vl_samples: int = typer.Option(512, "--vl-samples", help="Samples of the VL dataset."),
    resolution: int = typer.Option(64, "--resolution", help="Image side in pixels for what is created."),
    num_envs: int = typer.Option(1, "--num-envs", help="Parallel envs while collecting."),
    seed: int = typer.Option(0, "--seed"),
    redo_incomplete: bool = typer.Option(False, "--redo-incomplete",
                                         help="Delete and create again a dataset whose creation was interrupted."),
) -> None:
    """Create every missing dataset of a mixture as its entries' `create` say; complete ones are kept.

    A folder left by an interrupted creation (its completion mark missing) is refused, naming it,
    unless ``--redo-incomplete``: it is never trained on as if it were whole, nor deleted unasked.
    """
    from unified_vla.data.mixture import load_mixture
    from unified_vla.data.prepare import prepare_mixture

    rows = prepare_mixture(mixture, stage, data_root, episodes=episodes, hands_episodes=hands_episodes,
                           vl_samples=vl_samples, resolution=resolution, num_envs=num_envs, seed=seed,
                           redo_incomplete=redo_incomplete)
    console.print(prepared_table(load_mixture(mixture)[0].name, rows))


def prepared_table(name: str, rows) -> Table:
    table = Table(title=f"prepare {name}", title_justify="left")
    for column in ("dataset", "path", "how", "status"):
        table.add_column(column)
    for row in rows:
        table.add_row(escape(row.name), escape(str(row.path)), row.how, row.status)
    return table


@app.command()
@user_errors
def vl(
    out: Path = typer.Option(..., "--out", help="Folder to create, e.g. runs/data/vl_scenes."),
    samples: int = typer.Option(512, "--samples", help="Number of (image, question, answer) samples."),
    image_size: int = typer.Option(64, "--image-size", help="Rendered image side in pixels."),
    seed: int = typer.Option(0, "--seed"),
    scenes: str = typer.Option("shapes", "--scenes",
                               help="shapes (drawn top-down tables), mobile_nav or tabletop (the suite envs' own views)."),
) -> None:
    """Generate a vision-language dataset: rendered scenes with questions and answers."""
    from unified_vla.data.vl_data import generate_vl_dataset

    path = generate_vl_dataset(out, samples=samples, image_size=image_size, seed=seed, scenes=scenes)
    console.print(f"wrote {samples} VL samples ({scenes}) to {escape(str(path))}")


@app.command()
@user_errors
def hands(
    out: Path = typer.Option(..., "--out", help="Folder to create, e.g. runs/data/human_hands."),
    episodes: int = typer.Option(8, "--episodes"),
    image_size: int = typer.Option(64, "--image-size"),
    seed: int = typer.Option(0, "--seed"),
) -> None:
    """Generate SYNTHETIC two-hand demonstrations (32 channels) as a LeRobot dataset."""
    from unified_vla.data.human_hands import generate_human_hands_dataset

    path = generate_human_hands_dataset(out, episodes=episodes, image_size=image_size, seed=seed)
    console.print(f"wrote {episodes} synthetic human-hands episodes to {escape(str(path))} (labelled synthetic)")
