"""Create the missing datasets of a mixture, as its entries' ``create`` say (the engine of ``uvla data prepare``).

A complete dataset is kept. A folder left by an interrupted creation (the mark its creator writes last is
missing) is refused, naming it, unless ``redo_incomplete``: it is never trained on as if it were whole, nor
deleted unasked.
"""

from __future__ import annotations

import json
import shutil
from dataclasses import dataclass
from pathlib import Path

from unified_vla.errors import ConfigError
from unified_vla.reporting import say


@dataclass(frozen=True)
class PreparedDataset:
    """One row of the preparation: which dataset, where, how it was made, what happened."""

    name: str
    path: Path
    how: str  # "-" for a dataset that was kept
    status: str


def creation_mark_missing(path: Path, create) -> str | None:
    """What ``path`` lacks of the mark each creator writes last (None: the creation completed)."""
    if create.generator == "vl":
        from unified_vla.data.vl_data import VL_INFO_FILE

        return None if (path / VL_INFO_FILE).is_file() else f"no {VL_INFO_FILE}"
    if create.env is not None:
        from unified_vla.data.collect import SEEDS_INFO_KEY, collected_episodes, manifest_mismatch

        if collected_episodes(path) is None:
            return f"no {SEEDS_INFO_KEY} in meta/info.json"
        return manifest_mismatch(path)  # a file torn or lost after the collection finished
    try:
        info = json.loads((path / "meta" / "info.json").read_text())
    except (OSError, ValueError):  # missing or torn: the generator did not finish
        info = {}
    from unified_vla.data.human_hands import GENERATOR_INFO_KEY

    return None if isinstance(info, dict) and GENERATOR_INFO_KEY in info else f"no {GENERATOR_INFO_KEY} in meta/info.json"


def prepare_mixture(mixture: str, stage: str | None = None, data_root: Path | None = None, *, episodes: int = 20,
                    hands_episodes: int = 8, vl_samples: int = 512, resolution: int = 64, num_envs: int = 1,
                    seed: int = 0, redo_incomplete: bool = False) -> list[PreparedDataset]:
    """Every dataset of ``mixture`` (of ``stage``'s entries, if given) present afterwards; one row per dataset."""
    from unified_vla.data.mixture import load_mixture

    spec, source = load_mixture(mixture)
    root = data_root if data_root is not None else Path.cwd()
    rows: list[PreparedDataset] = []
    plan = []
    for i, entry in enumerate(spec.datasets):
        if stage is not None and stage not in entry.stages:
            continue
        path = Path(entry.path) if Path(entry.path).is_absolute() else root / entry.path
        missing = creation_mark_missing(path, entry.create) if path.exists() and entry.create is not None else None
        if missing is not None and not redo_incomplete:
            raise ConfigError(f"datasets[{i}].path", entry.path,
                              f"{path} is an interrupted or damaged creation ({missing}); delete it or pass --redo-incomplete",
                              source=source)
        if missing is not None:
            say(f"{path} is an interrupted creation ({missing}): creating it again")
            shutil.rmtree(path)
            plan.append((entry, path))
        elif path.exists():
            rows.append(PreparedDataset(entry.display_name, path, "-", "exists (kept)"))
        elif entry.create is None:
            raise ConfigError(f"datasets[{i}].create", None,
                              f"{path} is missing and the entry does not say how to create it", source=source)
        else:
            plan.append((entry, path))
    for entry, path in plan:
        how = entry.create.env or f"generator {entry.create.generator}"
        say(f"creating {entry.display_name} at {path} ({how})")
        path.parent.mkdir(parents=True, exist_ok=True)
        if entry.create.env is not None:
            from unified_vla.data.collect import collect

            summary = collect(entry.create.env, episodes=episodes, out=path, seed=seed, resolution=resolution,
                              num_envs=num_envs, show_progress=True)
            status = f"created: {summary.episodes_written} episodes, {summary.frames_written} frames"
        elif entry.create.generator == "human_hands":
            from unified_vla.data.human_hands import generate_human_hands_dataset

            generate_human_hands_dataset(path, episodes=hands_episodes, image_size=resolution, seed=seed)
            status = f"created: {hands_episodes} synthetic episodes"
        else:
            from unified_vla.data.vl_data import generate_vl_dataset

            generate_vl_dataset(path, samples=vl_samples, image_size=resolution, seed=seed)
            status = f"created: {vl_samples} VL samples"
        rows.append(PreparedDataset(entry.display_name, path, how, status))
    return rows
