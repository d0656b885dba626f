"""Lineage: every checkpoint says which stage and preset made it and which checkpoint it grew from.

The recipe is a chain T2A -> CPT -> SFT -> RL. A stage may only initialise from a checkpoint of
the same preset made by an earlier stage (or resume its own), SFT also from an SFT (more SFT on its
weights); anything else is a user error, caught before a single step is wasted.
"""

from __future__ import annotations

import hashlib
import json
import math
import subprocess
from dataclasses import asdict, dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from unified_vla import __version__
from unified_vla.errors import ConfigError, _short_repr

STAGE_ORDER = ("t2a", "cpt", "sft", "rl")

# Which stages may feed which. pi0 has no T2A of its own (its recipe is pre-train on the mixture
# then fine-tune), but a user may still chain it: the rule is only "strictly earlier".
ALLOWED_PARENTS: dict[str, tuple[str, ...]] = {
    stage: STAGE_ORDER[:i] for i, stage in enumerate(STAGE_ORDER)
}
# SFT may also start from an SFT checkpoint (a new run: its own schedule and optimiser on those weights): more SFT
# is what make results-rl's equal-wall-clock control trains where RL would (recipes/results_rl.py), and a teleop SFT
# after a multitask one is the same move. The lineage still records the parent, so the chain stays traceable.
ALLOWED_PARENTS["sft"] = (*ALLOWED_PARENTS["sft"], "sft")


def _current_layout() -> int:
    from unified_vla.models.processing import MODEL_LAYOUT

    return MODEL_LAYOUT


@dataclass
class Lineage:
    stage: str
    preset: str
    family: str
    size: str
    step: int
    parent: dict[str, Any] | None  # {"path", "sha256", "stage", "preset"} or None for a fresh start
    config: dict[str, Any]
    mixture: dict[str, Any] | None
    normalization_stats: dict[str, Any]  # dataset name -> {"mode", "action": ChannelStats dict, ...}
    # embodiment name -> the prompt YAML's content it trained with: inference uses these, so a
    # checkpoint predicts the same anywhere, whatever prompts/ holds (Policy.embodiment)
    embodiments: dict[str, Any] = field(default_factory=dict)
    package_version: str = __version__
    model_layout: int = field(default_factory=_current_layout)  # token stream + positions, see MODEL_LAYOUT
    git_commit: str | None = field(default_factory=lambda: git_commit())
    created_utc: str = field(default_factory=lambda: datetime.now(UTC).isoformat(timespec="seconds"))

    @classmethod
    def for_run(cls, stage: str, preset: Any, parent: dict[str, Any] | None, config: Any, mixture: Any) -> Lineage:
        """The lineage of a new run: ``preset`` a ``Preset``, ``config`` a ``StageConfig``,
        ``mixture`` an opened mixture (its spec and per-dataset stats are recorded)."""
        bodies = {source.embodiment.name: source.embodiment.model_dump(mode="json")
                  for source in mixture.sources if getattr(source, "embodiment", None) is not None}
        return cls(stage=stage, preset=preset.name, family=preset.family, size=preset.size, step=0,
                   parent=parent, config=config.model_dump(), mixture=mixture.spec.model_dump(),
                   normalization_stats=mixture.stats_dict(), embodiments=bodies)

    def to_json(self) -> str:
        return json.dumps(asdict(self), indent=2, sort_keys=False, default=_jsonable)

    @classmethod
    def from_file(cls, path: str | Path) -> Lineage:
        path = Path(path)
        try:
            data = json.loads(path.read_text())
        except (OSError, ValueError) as err:  # ValueError: JSONDecodeError, UnicodeDecodeError (a binary file)
            raise ConfigError("lineage", str(path), f"cannot read a lineage JSON ({err})") from None
        if not isinstance(data, dict):
            raise ConfigError("lineage", str(path), f"must be a JSON object, not {type(data).__name__}")
        known = set(cls.__dataclass_fields__)
        missing = known - set(data) - {"package_version", "git_commit", "created_utc", "model_layout", "embodiments"}
        if missing:
            raise ConfigError("lineage", str(path), f"missing fields: {', '.join(sorted(missing))}")
        data = {"model_layout": 1, **data}  # written before the field existed: the first layout
        _validate(data, str(path))
        return cls(**{k: v for k, v in data.items() if k in known})


def _validate(data: dict, path: str) -> None:
    """What the fields must be for anything to trust them: a known stage, a preset name, finite stats."""
    if data["stage"] not in STAGE_ORDER:
        raise ConfigError("lineage.stage", data["stage"], f"in {path}: must be one of {', '.join(STAGE_ORDER)}")
    if not isinstance(data["preset"], str):
        raise ConfigError("lineage.preset", data["preset"], f"in {path}: must be a preset name")
    stats = data["normalization_stats"]
    if not isinstance(stats, dict):
        raise ConfigError("lineage.normalization_stats", type(stats).__name__, f"in {path}: must map dataset -> stats")
    bodies = data.get("embodiments", {})
    if not isinstance(bodies, dict):
        raise ConfigError("lineage.embodiments", type(bodies).__name__, f"in {path}: must map embodiment -> prompt")
    for name, record in stats.items():
        where = _non_finite_at(record)
        if where is not None:
            raise ConfigError("lineage.normalization_stats", name, f"in {path}: {where} is NaN/inf; un-normalised "
                              "actions would be NaN (retrain on finite data)")
        _check_stats_record(name, record, bodies, path)


STATISTICS = ("mean", "std", "q01", "q99", "min", "max")  # ChannelStats' per-channel arrays


def _check_stats_record(name: str, record: Any, bodies: dict, path: str) -> None:
    """One dataset's stats, as far as it is written (``DatasetStats.to_dict``): every statistic a list of numbers,
    counts integers, all statistics of a part one width, and that width the channels of the embodiment's prompt
    stored in the same lineage. Checked here, when the lineage is read and before any tensor loads: a string made
    numpy raise a ValueError traceback in ``load_policy``, and stats of another width loaded fine, so that
    ``uvla serve`` started and then refused every request ("these stats describe 2 channels")."""
    def bad(where: str, what: str) -> ConfigError:
        return ConfigError("lineage.normalization_stats", name, f"in {path}: {where} {what}; the lineage was edited "
                           "or damaged: restore the checkpoint's original lineage.json")

    if not isinstance(record, dict):
        raise bad("the record", f"is a {type(record).__name__}, not an object of stats")
    for key in ("frames", "episodes"):
        if key in record and not _is_int(record[key]):
            raise bad(key, f"is {_shown(record[key])}, not an integer")
    if record.get("fps") is not None and not _is_number(record["fps"]):
        raise bad("fps", f"is {_shown(record['fps'])}, not a number")
    body = bodies.get(record.get("embodiment")) if isinstance(record.get("embodiment"), str) else None
    for part, channels_field in (("action", "action_channels"), ("state", "state_channels")):
        stats = record.get(part)
        if stats is None:
            continue
        if not isinstance(stats, dict):
            raise bad(part, f"is a {type(stats).__name__}, not an object of per-channel statistics")
        if "count" in stats and not _is_int(stats["count"]):
            raise bad(f"{part}.count", f"is {_shown(stats['count'])}, not an integer")
        widths = {}
        for key in STATISTICS:
            if key not in stats:
                continue
            values = stats[key]
            if not isinstance(values, list):
                raise bad(f"{part}.{key}", f"is {_shown(values)}, not a list of numbers (one per channel)")
            for i, value in enumerate(values):
                if not _is_number(value):
                    raise bad(f"{part}.{key}[{i}]", f"is {_shown(value)}, not a number")
            widths[key] = len(values)
        if len(set(widths.values())) > 1:
            first = next(iter(widths))
            odd = next(key for key in widths if widths[key] != widths[first])
            raise bad(f"{part}.{odd}", f"has {widths[odd]} channels but {part}.{first} has {widths[first]}")
        declared = body.get(channels_field) if isinstance(body, dict) else None
        if widths and isinstance(declared, list | tuple):
            width = next(iter(widths.values()))
            if width != len(declared):
                raise bad(f"{part}.{next(iter(widths))}", f"has {width} {part} channels but embodiment "
                          f"'{record['embodiment']}' (its prompt stored in this lineage) declares {len(declared)}: "
                          "the policy would refuse every request")


def _is_number(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool)


def _is_int(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _shown(value: Any) -> str:
    return _short_repr(value, 40)


def _non_finite_at(value: Any, at: str = "") -> str | None:
    """The path of the first NaN/inf number inside ``value`` (JSON data), or None."""
    if isinstance(value, float) and not math.isfinite(value):
        return at or "the value"
    if isinstance(value, dict):
        for key, item in value.items():
            found = _non_finite_at(item, f"{at}.{key}" if at else str(key))
            if found is not None:
                return found
    if isinstance(value, list):
        for i, item in enumerate(value):
            found = _non_finite_at(item, f"{at}[{i}]")
            if found is not None:
                return found
    return None


def lineage_digest(text: str) -> str:
    """sha256 of a lineage's content (its JSON parsed and re-serialised canonically: layout changes do
    not count, any edit of a value does). A checkpoint stores it in ``trainer_state.json``."""
    canonical = json.dumps(json.loads(text), sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(canonical.encode()).hexdigest()


def check_layout(lineage: Lineage, path: str) -> None:
    """Refuse a checkpoint whose weights were trained for another token stream / positional encoding."""
    from unified_vla.models.processing import LAYOUTS_STILL_VALID

    current = _current_layout()
    if lineage.model_layout != current and lineage.model_layout not in LAYOUTS_STILL_VALID.get(lineage.family, ()):
        commit = f" (it was written by commit {lineage.git_commit})" if lineage.git_commit else ""
        raise ConfigError(
            "checkpoint", path,
            f"was trained with model layout {lineage.model_layout}{commit}; this version uses layout {current} "
            "(see MODEL_LAYOUT in unified_vla/models/processing.py): retrain, or use that commit",
        )


def check_init(parent: Lineage, parent_path: str, stage: str, preset: str) -> None:
    """Refuse an ``--init`` from a stage that does not precede ``stage`` or from another preset."""
    if stage not in ALLOWED_PARENTS:
        raise ConfigError("stage", stage, f"known stages: {', '.join(STAGE_ORDER)}")
    allowed = ALLOWED_PARENTS[stage]
    if parent.stage not in allowed:
        wanted = ", ".join(allowed) if allowed else "nothing (it starts from scratch)"
        raise ConfigError(
            "--init", parent_path,
            f"is a '{parent.stage}' checkpoint; stage '{stage}' initialises from: {wanted}",
        )
    if parent.preset != preset:
        raise ConfigError(
            "--init", parent_path,
            f"was trained with preset '{parent.preset}', but this run uses '{preset}'",
        )


def sha256_file(path: str | Path, chunk: int = 1 << 20) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        while block := handle.read(chunk):
            digest.update(block)
    return digest.hexdigest()


def git_commit() -> str | None:
    """The commit of the source tree this package runs from, if it is a git checkout."""
    root = Path(__file__).resolve().parents[2]
    try:
        out = subprocess.run(
            ["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True, text=True, timeout=5
        )
    except (OSError, subprocess.TimeoutExpired):
        return None
    return out.stdout.strip() or None if out.returncode == 0 else None


def _jsonable(value: Any) -> Any:
    if hasattr(value, "tolist"):
        return value.tolist()
    if isinstance(value, Path):
        return str(value)
    raise TypeError(f"not JSON-serialisable: {type(value).__name__}")
