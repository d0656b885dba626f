"""Checkpoints: written atomically, pruned to the last N, resumed from the newest complete one.

Layout of a run folder::

    RUN/checkpoints/step_00000200/
        model.safetensors      weights (safetensors: no pickle)
        ema.safetensors        EMA weights, when EMA is on
        training_state.pt      optimiser, scheduler and RNG states (loaded with weights_only=True)
        trainer_state.json     step, data-sampler position, anything JSON the stage adds
        lineage.json           stage, preset, parent (path + sha256), config, mixture, norm stats, commit

A checkpoint is first written into ``checkpoints/.tmp-step_...`` and then renamed into place;
a rename is atomic, so a run killed at any moment leaves either the complete folder or none.
Leftover ``.tmp-*`` folders are ignored and removed at the next save.
"""

from __future__ import annotations

import json
import os
import pickle
import re
import shutil
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from safetensors.torch import load_model, save_model
from torch import nn

from unified_vla.errors import ConfigError
from unified_vla.training.lineage import Lineage, check_layout, lineage_digest, sha256_file

CHECKPOINTS = "checkpoints"
_PREFIX = "step_"
_REQUIRED = ("model.safetensors", "training_state.pt", "trainer_state.json", "lineage.json")
FINITE_KEY = "weights_finite"  # in trainer_state.json: save checked every weight tensor is finite
LINEAGE_KEY = "lineage_sha256"  # in trainer_state.json: the digest of lineage.json as written (lineage_digest)


@dataclass
class LoadedCheckpoint:
    path: Path
    step: int
    trainer_state: dict[str, Any]
    lineage: Lineage


class CheckpointManager:
    def __init__(self, run_dir: str | Path, keep_last: int = 2) -> None:
        if keep_last < 1:
            raise ConfigError("keep_last", keep_last, "must keep at least 1 checkpoint")
        self.run_dir = Path(run_dir)
        self.keep_last = keep_last
        self.folder = self.run_dir / CHECKPOINTS

    # ---- writing ------------------------------------------------------------------------------
    def save(
        self,
        step: int,
        model: nn.Module,
        optimizer: torch.optim.Optimizer,
        scheduler: Any,
        lineage: Lineage,
        trainer_state: dict[str, Any] | None = None,
        rng: dict[str, Any] | None = None,
        ema: Any | None = None,
        extra: dict[str, nn.Module] | None = None,
    ) -> Path:
        """``extra``: further modules saved beside the model as ``NAME.safetensors`` (RL's value head),
        so ``model.safetensors`` stays loadable on its own by ``load_policy``."""
        _refuse_non_finite(step, {"model": model, **({"ema": ema} if ema is not None else {}), **(extra or {})},
                           self.latest_finite)
        self.folder.mkdir(parents=True, exist_ok=True)
        for stale in self.folder.glob(".tmp-*"):
            shutil.rmtree(stale, ignore_errors=True)
        final = self.folder / f"{_PREFIX}{step:08d}"
        tmp = self.folder / f".tmp-{final.name}-{os.getpid()}"
        tmp.mkdir()
        save_model(unwrap(model), str(tmp / "model.safetensors"))
        if ema is not None:
            from safetensors.torch import save_file

            save_file({k: v.contiguous() for k, v in ema.state_dict().items()}, str(tmp / "ema.safetensors"))
        for name, module in (extra or {}).items():
            save_model(unwrap(module), str(tmp / f"{name}.safetensors"))
        torch.save(
            {"optimizer": optimizer.state_dict(), "scheduler": scheduler.state_dict(), "rng": rng or {}},
            tmp / "training_state.pt",
        )
        lineage.step = step
        lineage_text = lineage.to_json()
        state = {"step": step, **(trainer_state or {}), FINITE_KEY: True,  # checked above
                 LINEAGE_KEY: lineage_digest(lineage_text)}
        (tmp / "trainer_state.json").write_text(json.dumps(state, indent=2))
        (tmp / "lineage.json").write_text(lineage_text)
        _fsync_tree(tmp)
        if final.exists():  # re-saving the same step (e.g. after a resume): replace it whole
            shutil.rmtree(final)
        os.rename(tmp, final)
        _fsync_dir(self.folder)
        self._prune()
        return final

    def _prune(self) -> None:
        """Keep the last ``keep_last`` checkpoints, and never the newest one whose weights are all finite
        (a checkpoint written before this check existed, or edited, may hold NaN / inf)."""
        found = self.complete()
        old, kept = found[: -self.keep_last], found[-self.keep_last:]
        spare = None
        if old and not any(weights_finite(p) for p in reversed(kept)):
            spare = next((p for p in reversed(old) if weights_finite(p)), None)
        for path in old:
            if path != spare:
                shutil.rmtree(path, ignore_errors=True)

    # ---- reading ------------------------------------------------------------------------------
    def complete(self) -> list[Path]:
        """Complete checkpoints, oldest first."""
        return list_checkpoints(self.run_dir)

    def latest(self) -> Path | None:
        found = self.complete()
        return found[-1] if found else None

    def latest_finite(self) -> Path | None:
        """The newest complete checkpoint whose weights are all finite."""
        return next((p for p in reversed(self.complete()) if weights_finite(p)), None)


def weights_finite(folder: str | Path) -> bool:
    """Whether every tensor of the checkpoint's weight files is finite: the mark ``save`` writes after
    checking, else (older checkpoints) a scan of the files. An unreadable file counts as not finite."""
    folder = Path(folder)
    try:
        state = json.loads((folder / "trainer_state.json").read_text())
    except (OSError, ValueError):
        state = None
    if isinstance(state, dict) and state.get(FINITE_KEY) is True:
        return True
    from safetensors import safe_open

    try:
        for file in sorted(folder.glob("*.safetensors")):
            with safe_open(str(file), framework="pt") as handle:
                for key in handle.keys():
                    tensor = handle.get_tensor(key)
                    if tensor.is_floating_point() and not bool(torch.isfinite(tensor).all()):
                        return False
    except Exception:  # noqa: BLE001 - a damaged file (safetensors raises its own error types)
        return False
    return True


def non_finite_tensors(tensors: dict[str, torch.Tensor]) -> list[str]:
    """Names of the floating-point tensors holding NaN or inf."""
    return [name for name, t in tensors.items()
            if torch.is_tensor(t) and t.is_floating_point() and not bool(torch.isfinite(t.detach()).all())]


def _refuse_non_finite(step: int, parts: dict[str, Any], last_finite: Callable[[], Path | None]) -> None:
    from unified_vla.errors import TrainingDiverged

    bad: list[str] = []
    for part, module in parts.items():
        tensors = unwrap(module).state_dict() if isinstance(module, nn.Module) else module.state_dict()
        bad += [f"{part}:{name}" for name in non_finite_tensors(tensors)]
    if bad:
        last = last_finite()
        kept = f"the last finite checkpoint {last} is kept" if last else "no finite checkpoint exists yet"
        raise TrainingDiverged("weights", bad[:3], f"{len(bad)} tensors hold NaN/inf at step {step}: not saved "
                               f"({kept}); start again with a lower lr or grad_clip")


def checkpoint_step(checkpoint: str | Path) -> int:
    """The step a checkpoint folder (``RUN/checkpoints/step_N``) was saved at, read from its name."""
    return int(Path(checkpoint).name.removeprefix(_PREFIX))


def list_checkpoints(run_dir: str | Path) -> list[Path]:
    folder = Path(run_dir) / CHECKPOINTS
    if not folder.is_dir():
        return []
    found = [p for p in folder.glob(f"{_PREFIX}*") if p.is_dir() and all((p / f).exists() for f in _REQUIRED)]
    return sorted(found, key=checkpoint_step)


def resolve_checkpoint(path: str | Path) -> Path:
    """A checkpoint folder, or the newest complete checkpoint of a run folder."""
    path = Path(path)
    if all((path / f).exists() for f in _REQUIRED):
        return path
    found = list_checkpoints(path)
    if not found:
        raise ConfigError("checkpoint", str(path), "no complete checkpoint there (expected RUN/checkpoints/step_*)")
    return found[-1]


class DamagedCheckpoint(ConfigError):
    """A checkpoint file that cannot be read (truncated, empty, garbage): one line naming the file."""


class RefusedPickle(DamagedCheckpoint, pickle.UnpicklingError):
    """``training_state.pt`` holds objects other than tensors and plain containers: refused, never unpickled
    (loading it with ``weights_only=False`` would run whatever code it carries)."""


def load_checkpoint(
    path: str | Path,
    model: nn.Module | None = None,
    optimizer: torch.optim.Optimizer | None = None,
    scheduler: Any | None = None,
    ema: Any | None = None,
    strict: bool = True,
    extra: dict[str, nn.Module] | None = None,
    training_state: bool = True,
) -> tuple[LoadedCheckpoint, dict[str, Any]]:
    """Load whatever parts are given; returns the metadata and the RNG state dict.

    Weights are refused when the checkpoint's model layout is not this version's (``check_layout``):
    they would load without a shape error and compute something else. ``training_state=False`` (what
    eval and ``--init`` need) leaves ``training_state.pt`` unopened, so it needs no optimizer/scheduler.

    A damaged file is a ``DamagedCheckpoint`` naming it. Resuming (an optimizer given and ``path`` a run
    folder) falls back to the newest intact checkpoint, saying so on stderr.
    """
    path = Path(path)
    resuming = optimizer is not None and not all((path / f).exists() for f in _REQUIRED)
    if not resuming:
        return _load_one(resolve_checkpoint(path), model, optimizer, scheduler, ema, strict, extra, training_state)
    candidates = list(reversed(list_checkpoints(path))) or [resolve_checkpoint(path)]
    damaged: list[str] = []
    for folder in candidates:
        try:
            loaded = _load_one(folder, model, optimizer, scheduler, ema, strict, extra, True)
        except DamagedCheckpoint as err:
            damaged.append(f"{folder.name} ({Path(str(err.value)).name} {err.allowed})")
            if folder == candidates[-1]:
                raise DamagedCheckpoint(err.field, err.value, f"{err.allowed}; no older intact checkpoint in {path}") from None
            continue
        if damaged and int(os.environ.get("RANK", "0")) == 0:
            import sys

            print(f"warning: damaged checkpoint(s) skipped: {'; '.join(damaged)}; resuming from {folder}", file=sys.stderr)
        return loaded
    raise AssertionError("unreachable")


def _load_one(folder: Path, model, optimizer, scheduler, ema, strict: bool, extra, training_state: bool
              ) -> tuple[LoadedCheckpoint, dict[str, Any]]:
    # Everything is read and checked before anything is loaded into the caller's objects.
    try:
        lineage = Lineage.from_file(folder / "lineage.json")
    except ConfigError as err:  # unreadable or invalid: this checkpoint cannot be used
        raise DamagedCheckpoint(err.field, err.value, err.allowed) from None
    trainer_state = _read_json(folder / "trainer_state.json")
    if not isinstance(trainer_state, dict) or not isinstance(trainer_state.get("step"), int):
        raise DamagedCheckpoint("checkpoint", str(folder / "trainer_state.json"), "is not a trainer state (no integer step)")
    state: dict[str, Any] = {}
    if training_state or optimizer is not None or scheduler is not None:
        state = _torch_load(folder / "training_state.pt")
    if model is not None:
        check_layout(lineage, str(folder))
        missing, unexpected = _safetensors(load_model, unwrap(model), folder / "model.safetensors", strict=strict)
        if strict and (missing or unexpected):
            raise ConfigError("checkpoint", str(folder), f"weights do not match the model: missing {missing[:3]}, unexpected {unexpected[:3]}")
    for name, module in (extra or {}).items():
        file = folder / f"{name}.safetensors"
        if not file.exists():
            raise ConfigError("checkpoint", str(folder), f"has no {file.name} (saved by another stage?)")
        _safetensors(load_model, unwrap(module), file, strict=True)
    if ema is not None and (folder / "ema.safetensors").exists():
        ema.load_state_dict(read_safetensors(folder / "ema.safetensors"))
    if optimizer is not None:
        optimizer.load_state_dict(state["optimizer"])
    if scheduler is not None:
        scheduler.load_state_dict(state["scheduler"])
    meta = LoadedCheckpoint(path=folder, step=int(trainer_state["step"]), trainer_state=trainer_state, lineage=lineage)
    return meta, state.get("rng", {})


def _safetensors(load, module: nn.Module | None, file: Path, **kwargs):
    """``load(module, file)`` (or ``load(file)``) with a damaged file as one line naming it."""
    from safetensors import SafetensorError

    try:
        return load(str(file), **kwargs) if module is None else load(module, str(file), **kwargs)
    except (SafetensorError, OSError) as err:
        size = file.stat().st_size if file.exists() else 0
        what = "is empty" if size == 0 else f"is damaged or truncated ({size} bytes)"
        raise DamagedCheckpoint("checkpoint", str(file), f"{what}: {' '.join(str(err).split())}") from None


def read_safetensors(file: str | Path) -> dict[str, torch.Tensor]:
    """The tensors of a safetensors file; a damaged one is a ``DamagedCheckpoint`` naming it."""
    from safetensors.torch import load_file

    return _safetensors(load_file, None, Path(file))


def _torch_load(file: Path) -> dict[str, Any]:
    try:
        state = torch.load(file, weights_only=True, map_location="cpu")
    except pickle.UnpicklingError as err:
        found = re.search(r"Unsupported global: GLOBAL ([\w.]+)", str(err))
        what = f" (a {found.group(1)})" if found else ""
        raise RefusedPickle("checkpoint", str(file), f"holds a Python object{what}, not only tensors: refused, never "
                            "unpickled (it could run any code); this is not a training state this program wrote") from None
    except (RuntimeError, EOFError, OSError, ValueError) as err:
        size = file.stat().st_size if file.exists() else 0
        what = "is empty" if size == 0 else f"is damaged or truncated ({size} bytes)"
        raise DamagedCheckpoint("checkpoint", str(file), f"{what}: {str(err).split('. ')[0]}") from None
    if not isinstance(state, dict) or not {"optimizer", "scheduler"} <= set(state):
        raise DamagedCheckpoint("checkpoint", str(file), "is not a training state (optimizer, scheduler, rng)")
    return state


def parent_record(path: str | Path) -> dict[str, Any]:
    """What a child's lineage stores about its parent: path, weights and lineage hashes, stage, preset."""
    folder = resolve_checkpoint(path)
    lineage = Lineage.from_file(folder / "lineage.json")
    return {
        "path": str(folder.resolve()),
        "sha256": sha256_file(folder / "model.safetensors"),
        "lineage_sha256": lineage_digest((folder / "lineage.json").read_text()),
        "stage": lineage.stage,
        "preset": lineage.preset,
        "step": lineage.step,
    }


def verify_lineage(path: str | Path) -> None:
    """Refuse a checkpoint whose ``lineage.json`` was edited after it was written (e.g. its stage changed
    from sft to cpt so that it passes as an ``--init`` parent). Checkpoints written before the digest
    existed have none and pass."""
    folder = resolve_checkpoint(path)
    lineage_path = folder / "lineage.json"
    state = _read_json(folder / "trainer_state.json")
    expected = state.get(LINEAGE_KEY) if isinstance(state, dict) else None
    if expected is None:
        return
    text = lineage_path.read_text()
    if lineage_digest(text) != expected:
        now = json.loads(text)
        raise ConfigError("lineage", str(lineage_path),
                          f"was edited after its checkpoint was written (it now says stage '{now.get('stage')}', "
                          f"preset '{now.get('preset')}'; its sha256 differs from {LINEAGE_KEY} in trainer_state.json): "
                          "restore the original; a checkpoint's lineage is what its weights were trained as")


def _read_json(path: Path) -> Any:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError) as err:  # UnicodeDecodeError and JSONDecodeError are ValueErrors
        raise DamagedCheckpoint("checkpoint", str(path), f"is not readable JSON ({err})") from None


def unwrap(model: nn.Module) -> nn.Module:
    """The module inside a DDP wrapper (FSDP2 modules are their own module)."""
    return model.module if hasattr(model, "module") and isinstance(model.module, nn.Module) else model


def _fsync_tree(folder: Path) -> None:
    for file in folder.iterdir():
        with open(file, "rb") as handle:
            os.fsync(handle.fileno())
    _fsync_dir(folder)


def _fsync_dir(folder: Path) -> None:
    fd = os.open(folder, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)
