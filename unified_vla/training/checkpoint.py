"""Checkpoints: written atomically, pruned to the last N, resumed from the newest complete one.

Layout of a run folder::

    RUN/checkpoints/step_00000200/
        model.safetensors      weights (safetensors: no pickle)
        ema.safetensors        EMA weights, when EMA is on
        training_state.pt      optimiser, scheduler and RNG states (loaded with weights_only=True)
        trainer_state.json     step, data-sampler position, anything JSON the stage adds
        lineage.json           stage, preset, parent (path + sha256), config, mixture, norm stats, commit
        checksums.json         sha256 and size of each file above but lineage.json, written last

A checkpoint is first written into ``checkpoints/.tmp-step_...`` and then renamed into place;
a rename is atomic, so a run killed at any moment leaves either the complete folder or none.
Leftover ``.tmp-*`` folders are ignored and removed at the next save.

Every load checks the files it uses against ``checksums.json`` before a tensor reaches the caller's
objects: a flipped bit in the weights loads without any error and predicts something else, so a changed
file, a missing digest and a missing ``checksums.json`` (a checkpoint written before it existed) are all
refused, naming the file. ``lineage.json`` is checked by its content digest (``lineage_sha256`` in
``trainer_state.json``, itself in the manifest), so re-indenting it changes nothing and editing a value
is refused. ``--no-verify`` (``verification(False)``, ``verify=False``) loads such a checkpoint anyway.
The digests catch damage and edits, not a forger: whoever can rewrite the files can rewrite the manifest.

A save that fills the disk (or quota) is one line naming the checkpoint and the free space (``disk_full_error``),
its partial ``.tmp-*`` folder removed and the previous checkpoint untouched; any other write error keeps its
traceback, the partial folder removed all the same. ``training_state.pt`` records the preset it was trained as, and a
resume refuses one of another preset, or whose optimiser groups or moments do not fit the model, before anything loads
(``_check_training_state``). ``trainer_state.json``'s ``step`` must be the one its folder is named for.

An FSDP2 run (``distributed: fsdp2``) holds every tensor sharded (DTensors): each save first gathers the model,
optimiser and EMA whole onto rank 0's CPU, every rank taking part (``gather_full_state``), and rank 0 writes those
tensors as the same files a one-process run writes (loadable by ``load_policy`` and ``--init``). Its resume
(``load_sharded_checkpoint``) has rank 0 alone read and check the checkpoint, then broadcast the tensors, each rank
keeping its shards.
"""

from __future__ import annotations

import json
import math
import os
import pickle
import re
import shutil
import sys
from collections.abc import Callable, Iterable, Iterator
from contextlib import contextmanager
from contextvars import ContextVar
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
from safetensors.torch import load_model, save_model
from torch import nn

from unified_vla.disk_space import disk_full, free_text
from unified_vla.errors import ConfigError, _short_repr
from unified_vla.training.lineage import (
    Lineage,
    check_layout,
    lineage_digest,
    sha256_file,
)

CHECKPOINTS = "checkpoints"
_PREFIX = "step_"
_REQUIRED = ("model.safetensors", "training_state.pt", "trainer_state.json", "lineage.json")
FINITE_KEY = "weights_finite"  # in trainer_state.json: save checked every weight tensor is finite
LINEAGE_KEY = "lineage_sha256"  # in trainer_state.json: the digest of lineage.json as written (lineage_digest)
MANIFEST = "checksums.json"  # {"files": {name: {"sha256", "bytes"}}}: every file of the checkpoint but lineage.json
MANIFEST_FORMAT = 1
NO_VERIFY = "pass --no-verify (Python: verify=False) to load it unchecked"


@dataclass
class FullState:
    """An FSDP2 run's tensors gathered whole onto rank 0's CPU (``gather_full_state``), or read from a checkpoint for
    it to broadcast (``load_sharded_checkpoint``): what the checkpoint files hold, in place of the sharded objects.
    ``model``: the state dict, tied names each present; ``optimizer``: ``optimizer.state_dict()``'s form (parameters
    numbered, not named); ``tied``: the model's groups of names sharing one tensor (safetensors stores each once).
    Empty on the other ranks."""

    model: dict[str, torch.Tensor] = field(default_factory=dict)
    optimizer: dict[str, Any] = field(default_factory=dict)
    ema: dict[str, torch.Tensor] | None = None
    tied: list[list[str]] = field(default_factory=list)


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
        full: FullState | None = None,
    ) -> Path:
        """``extra``: further modules saved beside the model as ``NAME.safetensors`` (RL's value head),
        so ``model.safetensors`` stays loadable on its own by ``load_policy``. ``full``: an FSDP2 run's tensors,
        gathered (``gather_full_state``), written in place of ``model``'s, ``optimizer``'s and ``ema``'s own (which
        hold shards)."""
        weights = full.model if full is not None else model
        averages = (full.ema if full is not None else ema) if ema is not None else None
        _refuse_non_finite(step, {"model": weights, **({"ema": averages} if ema is not None else {}), **(extra or {})},
                           self.latest_finite)
        self.folder.mkdir(parents=True, exist_ok=True)
        for stale in self.folder.glob(".tmp-*"):
            shutil.rmtree(stale, ignore_errors=True)
        final = self.folder / f"{_PREFIX}{step:08d}"
        tmp = self.folder / f".tmp-{final.name}-{os.getpid()}"
        from safetensors import SafetensorError

        try:
            self._write(tmp, step, model, optimizer, scheduler, lineage, trainer_state, rng, ema, extra, full)
        except (OSError, RuntimeError, SafetensorError) as err:  # torch.save says RuntimeError, safetensors its own
            no_space = disk_full_error(err, final, tmp, self.latest())
            shutil.rmtree(tmp, ignore_errors=True)  # never a half checkpoint beside the good ones
            if no_space is None:
                raise
            raise no_space from None
        if final.exists():  # re-saving the same step (e.g. after a resume): replace it whole
            shutil.rmtree(final)
        os.rename(tmp, final)
        _fsync_dir(self.folder)
        self._prune()
        return final

    @staticmethod
    def _write(tmp: Path, step: int, model, optimizer, scheduler, lineage: Lineage, trainer_state, rng, ema,
               extra, full: FullState | None = None) -> None:
        """Every file of the checkpoint into ``tmp``; ``training_state.pt`` records the preset it was trained as, so
        a resume given another preset's (a copied-in file) says so instead of a ValueError from the optimiser."""
        from safetensors.torch import save_file

        tmp.mkdir()
        if full is None:
            save_model(unwrap(model), str(tmp / "model.safetensors"))
        else:
            _save_full_model(full, tmp / "model.safetensors")
        if ema is not None:
            averages = full.ema if full is not None else ema.state_dict()
            save_file({k: v.contiguous() for k, v in averages.items()}, str(tmp / "ema.safetensors"))
        for name, module in (extra or {}).items():
            save_model(unwrap(module), str(tmp / f"{name}.safetensors"))
        torch.save(
            {"optimizer": full.optimizer if full is not None else optimizer.state_dict(),
             "scheduler": scheduler.state_dict(), "rng": rng or {}, "preset": lineage.preset},
            tmp / "training_state.pt",
        )
        lineage.step = step
        lineage_text = lineage.to_json()
        state = {"step": step, **(trainer_state or {}), FINITE_KEY: True,  # checked above
                 LINEAGE_KEY: lineage_digest(lineage_text)}
        (tmp / "trainer_state.json").write_text(json.dumps(state, indent=2))
        (tmp / "lineage.json").write_text(lineage_text)
        _write_manifest(tmp)  # last: it covers every file above, and the rename below publishes all at once
        _fsync_tree(tmp)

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


def disk_full_error(err: BaseException, final: Path, tmp: Path, previous: Path | None) -> ConfigError | None:
    """The one line for a checkpoint save that filled the disk (None: ``err`` is something else). Measured before
    the partial folder is removed, so the free space shown is what the disk had left when the write failed."""
    if not disk_full(err, tmp):
        return None
    kept = (f"the previous checkpoint {previous} is intact" if previous is not None else
            "no earlier checkpoint exists")
    return ConfigError("checkpoint", str(final), f"could not be written: no space left on device ({free_text(tmp.parent)}); "
                       f"{kept} and the partial files were removed; free some space (or lower keep_last), then "
                       "--resume")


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
        tensors = (module if isinstance(module, dict) else  # an FSDP2 run's gathered tensors
                   unwrap(module).state_dict() if isinstance(module, nn.Module) else module.state_dict())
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


class ChecksumMismatch(DamagedCheckpoint):
    """A checkpoint file that is not what its save wrote (its sha256 or size differs from ``checksums.json``, it
    is missing, or the save never wrote it) or an edited lineage: one line naming the file. A damage like
    any other, so ``--resume`` falls back past it to the newest intact checkpoint."""


class UnverifiedCheckpoint(DamagedCheckpoint):
    """A checkpoint without ``checksums.json`` (written before checkpoints recorded their digests): nothing in it
    can be checked, which is refused like a mismatch; the message says how to load it anyway (``--no-verify``)."""


@dataclass
class _Verification:
    enabled: bool
    warned: set[str] = field(default_factory=set)  # folders already named in the --no-verify warning


_VERIFY: ContextVar[_Verification | None] = ContextVar("uvla_checkpoint_verification", default=None)  # None: on


@contextmanager
def verification(enabled: bool) -> Iterator[None]:
    """Checkpoint verification on or off for every load inside the block: what ``--no-verify`` of ``uvla eval``,
    ``serve`` and ``stage`` sets, so the loads deep inside (``load_policy``, ``init_from``, a resume) need no
    argument of their own. A load's own ``verify=`` wins over it."""
    token = _VERIFY.set(_Verification(enabled))
    try:
        yield
    finally:
        _VERIFY.reset(token)


def _verifying(verify: bool | None, folder: Path) -> bool:
    """Whether to verify ``folder`` (``verify``, else the setting in force); an unverified load says so on stderr
    once per folder and ``verification`` block, so ``--no-verify`` is never silent."""
    setting = _VERIFY.get()
    enabled = verify if verify is not None else setting is None or setting.enabled
    if not enabled:
        key = str(folder.resolve())
        warned = setting.warned if verify is None and setting is not None else set()
        if key not in warned and int(os.environ.get("RANK", "0")) == 0:
            warned.add(key)
            print(f"warning: {folder}: loaded without verifying its files against {MANIFEST} (--no-verify)",
                  file=sys.stderr)
    return enabled


def _write_manifest(folder: Path) -> None:
    """``checksums.json``: sha256 and size of every file in ``folder`` but ``lineage.json`` (its content digest
    is in ``trainer_state.json``, so a re-indented lineage still passes). Streams each file: a tiny model's
    checkpoint of a few MB hashes in milliseconds."""
    files = {p.name: {"sha256": sha256_file(p), "bytes": p.stat().st_size}
             for p in sorted(folder.iterdir()) if p.is_file() and p.name not in (MANIFEST, "lineage.json")}
    (folder / MANIFEST).write_text(json.dumps({"format": MANIFEST_FORMAT, "algorithm": "sha256", "files": files},
                                              indent=2))


def _manifest(folder: Path) -> dict[str, dict[str, Any]]:
    path = folder / MANIFEST
    if not path.exists():
        raise UnverifiedCheckpoint("checkpoint", str(path), "is missing: this checkpoint was written before "
                                   "checkpoints recorded the sha256 of their files (or the file was deleted), so "
                                   f"none can be checked; if you trust it, {NO_VERIFY}")
    data = _read_json(path)
    files = data.get("files") if isinstance(data, dict) else None
    if not isinstance(files, dict) or not all(
            isinstance(r, dict) and isinstance(r.get("sha256"), str) and type(r.get("bytes")) is int
            for r in files.values()):
        raise ChecksumMismatch("checkpoint", str(path), "is not a checksum record ({'files': {name: {'sha256', "
                               f"'bytes'}}}}): it was edited or damaged; {NO_VERIFY}")
    return files


def verify_files(folder: str | Path, names: Iterable[str]) -> None:
    """Refuse the checkpoint ``folder`` unless its files ``names`` are byte for byte what its save wrote
    (``checksums.json``), every file the save wrote is still there, and no weights file was added (a copied-in
    ``ema.safetensors`` would silently become the weights ``load_policy`` evaluates). A file without a digest
    counts as a mismatch: an unlisted file is exactly what an edit would leave."""
    folder = Path(folder)
    files = _manifest(folder)
    for name in files:
        if not (folder / name).is_file():
            raise ChecksumMismatch("checkpoint", str(folder / name), f"is missing, but {MANIFEST} lists it: the "
                                   "checkpoint folder was copied incompletely; copy it whole")
    for file in sorted(folder.glob("*.safetensors")):
        if file.name not in files:
            raise ChecksumMismatch("checkpoint", str(file), f"was not written with this checkpoint ({MANIFEST} "
                                   f"does not list it): remove it, or {NO_VERIFY}")
    for name in names:
        file = folder / name
        record = files.get(name)
        if record is None:
            raise ChecksumMismatch("checkpoint", str(file), f"has no sha256 in {MANIFEST} (a missing digest counts "
                                   f"as a mismatch); {NO_VERIFY}")
        size = file.stat().st_size
        if size != record["bytes"]:
            what = (f"is empty (0 bytes; {record['bytes']} when saved)" if size == 0 else
                    f"is {'shorter' if size < record['bytes'] else 'longer'} than when saved ({size} bytes; "
                    f"{record['bytes']} then: {'truncated' if size < record['bytes'] else 'appended to'} or edited)")
        elif sha256_file(file) != record["sha256"]:
            what = f"has another sha256 than the one {MANIFEST} recorded when it was saved"
        else:
            continue
        raise ChecksumMismatch("checkpoint", str(file), f"{what}{_non_finite_note(file)}: it changed after the "
                               f"checkpoint was written (damaged or edited); load an earlier checkpoint, or {NO_VERIFY}")


def _non_finite_note(file: Path) -> str:
    """What a changed weights file now holds, when that is NaN/inf (the likeliest story for a diverged run's
    weights written over a checkpoint): read only once verification has already refused it."""
    if file.suffix != ".safetensors":
        return ""
    from safetensors import SafetensorError
    from safetensors.torch import load_file

    try:
        bad = non_finite_tensors(load_file(str(file)))
    except (SafetensorError, OSError):
        return ""
    return f" and holds NaN/inf in {len(bad)} tensors (e.g. {bad[0]})" if bad else ""


def _check_lineage_digest(folder: Path, trainer_state: dict[str, Any]) -> None:
    """Refuse a ``lineage.json`` whose content is not the one its save wrote, or a trainer state without its
    digest (deleting the digest must not switch the check off)."""
    lineage_path = folder / "lineage.json"
    expected = trainer_state.get(LINEAGE_KEY)
    if not isinstance(expected, str):
        raise ChecksumMismatch("lineage", str(folder / "trainer_state.json"), f"has no {LINEAGE_KEY} (found "
                               f"{expected!r}), so {lineage_path.name} cannot be checked; a missing digest counts as "
                               f"an edit: restore the original checkpoint, or {NO_VERIFY}")
    text = lineage_path.read_text()
    if lineage_digest(text) != expected:
        now = json.loads(text)
        raise ChecksumMismatch("lineage", str(lineage_path),
                               f"was edited after its checkpoint was written (it now says stage '{now.get('stage')}', "
                               f"preset '{now.get('preset')}'; its sha256 differs from {LINEAGE_KEY} in "
                               "trainer_state.json): restore the original; a checkpoint's lineage is what its weights "
                               f"were trained as ({NO_VERIFY})")


def load_checkpoint(
    path: str | Path,
    model: nn.Module | None = None,
    optimizer: torch.optim.Optimizer | None = None,
    scheduler: Any | None = None,
    ema: Any | None = None,
    strict: bool = True,
    extra: dict[str, nn.Module] | None = None,
    training_state: bool = True,
    verify: bool | None = None,
    full: FullState | None = None,
) -> tuple[LoadedCheckpoint, dict[str, Any]]:
    """Load whatever parts are given; returns the metadata and the RNG state dict.

    The files this load uses are checked against ``checksums.json`` first (``verify_files``; ``verify=False``,
    or a ``verification(False)`` block, skips that), then the weights files' names and shapes against the given
    modules from their headers alone: nothing reaches the caller's objects unless all of it passes.

    Weights are refused when the checkpoint's model layout is not this version's (``check_layout``):
    they would load without a shape error and compute something else. ``training_state=False`` (what
    eval and ``--init`` need) leaves ``training_state.pt`` unopened, so it needs no optimizer/scheduler.

    A damaged file is a ``DamagedCheckpoint`` naming it. Resuming (an optimizer given and ``path`` a run
    folder) falls back to the newest intact checkpoint, saying so on stderr.

    ``full`` (rank 0 of an FSDP2 resume, ``load_sharded_checkpoint``): every check runs against the given (sharded)
    objects as usual, but the model's, optimiser's and EMA's tensors are put into ``full`` instead of into them.
    """
    path = Path(path)
    resuming = optimizer is not None and not all((path / f).exists() for f in _REQUIRED)
    if not resuming:
        return _load_one(resolve_checkpoint(path), model, optimizer, scheduler, ema, strict, extra, training_state,
                         verify, full)
    candidates = list(reversed(list_checkpoints(path))) or [resolve_checkpoint(path)]
    damaged: list[str] = []
    for folder in candidates:
        try:
            loaded = _load_one(folder, model, optimizer, scheduler, ema, strict, extra, True, verify, full)
        except DamagedCheckpoint as err:
            damaged.append(f"{folder.name} ({Path(str(err.value)).name} {err.allowed})")
            if folder == candidates[-1]:
                raise type(err)(err.field, err.value, f"{err.allowed}; no older intact checkpoint in {path}") from None
            continue
        if damaged and int(os.environ.get("RANK", "0")) == 0:
            print(f"warning: damaged checkpoint(s) skipped: {'; '.join(damaged)}; resuming from {folder}", file=sys.stderr)
        return loaded
    raise AssertionError("unreachable")


def _load_one(folder: Path, model, optimizer, scheduler, ema, strict: bool, extra, training_state: bool,
              verify: bool | None, full: FullState | None = None) -> tuple[LoadedCheckpoint, dict[str, Any]]:
    # Everything is read and checked before anything is loaded into the caller's objects. The small files are
    # parsed first (JSON, and torch.load with weights_only: no code runs): their own errors say more than a
    # digest would (NaN stats, an old model layout, a refused pickle); then the digests of every file this load
    # uses; then the weights files' headers against the modules; then the tensors.
    try:
        lineage = Lineage.from_file(folder / "lineage.json")
    except ConfigError as err:  # unreadable or invalid: this checkpoint cannot be used
        raise DamagedCheckpoint(err.field, err.value, err.allowed) from None
    trainer_state = _read_json(folder / "trainer_state.json")
    step = trainer_state.get("step") if isinstance(trainer_state, dict) else None
    if not isinstance(step, int) or isinstance(step, bool) or step < 0:
        raise DamagedCheckpoint("checkpoint", str(folder / "trainer_state.json"), "is not a trainer state (no integer "
                                f"step >= 0; found {_short_repr(step, 40)})")
    if re.fullmatch(rf"{_PREFIX}\d+", folder.name) and step != checkpoint_step(folder):
        # a resume would count on from the wrong step (true passed as step 1): the folder name is what save wrote
        raise DamagedCheckpoint("checkpoint", str(folder / "trainer_state.json"), f"says step {step}, but its folder "
                                f"is {folder.name}: it was edited or copied from another checkpoint")
    check_layout(lineage, str(folder))  # an old layout is the likelier story than an edit: it speaks first
    for name in extra or {}:
        if not (folder / f"{name}.safetensors").exists():
            raise ConfigError("checkpoint", str(folder), f"has no {name}.safetensors (saved by another stage?)")
    state: dict[str, Any] = {}
    loads_state = training_state or optimizer is not None or scheduler is not None
    if loads_state:
        state = _torch_load(folder / "training_state.pt")
        if optimizer is not None:  # another run's file says more than its digest would: it speaks first
            _check_training_state(state, folder / "training_state.pt", optimizer, lineage)
    ema_file = folder / "ema.safetensors"
    if _verifying(verify, folder):
        used = ["trainer_state.json", *(["training_state.pt"] if loads_state else []),
                *(["model.safetensors"] if model is not None else []),
                *(["ema.safetensors"] if ema is not None and ema_file.exists() else []),
                *(f"{name}.safetensors" for name in extra or {})]
        verify_files(folder, used)
        _check_lineage_digest(folder, trainer_state)
    if model is not None:
        _check_tensors(folder / "model.safetensors", unwrap(model), lineage, "all" if strict else "shapes")
        if ema_file.exists():  # load_policy copies its tensors into the model's parameters
            _check_tensors(ema_file, unwrap(model), lineage, "parameters")
    for name, module in (extra or {}).items():
        _check_tensors(folder / f"{name}.safetensors", unwrap(module), lineage, "all")
    if full is not None:  # an FSDP2 resume's rank 0: the tensors, checked, for every rank to take its shards of
        _read_full_state(folder, full, model, ema, state.get("optimizer") if optimizer is not None else None)
        if scheduler is not None:
            scheduler.load_state_dict(state["scheduler"])
        meta = LoadedCheckpoint(path=folder, step=int(trainer_state["step"]), trainer_state=trainer_state,
                                lineage=lineage)
        return meta, state.get("rng", {})
    if model is not None:
        missing, unexpected = _safetensors(load_model, unwrap(model), folder / "model.safetensors", strict=strict)
        if strict and (missing or unexpected):
            raise ConfigError("checkpoint", str(folder), f"weights do not match the model: missing {missing[:3]}, unexpected {unexpected[:3]}")
    for name, module in (extra or {}).items():
        _safetensors(load_model, unwrap(module), folder / f"{name}.safetensors", strict=True)
    if ema is not None and ema_file.exists():
        ema.load_state_dict(_read_tensors(ema_file))
    if optimizer is not None:
        optimizer.load_state_dict(state["optimizer"])
    if scheduler is not None:
        scheduler.load_state_dict(state["scheduler"])
    meta = LoadedCheckpoint(path=folder, step=int(trainer_state["step"]), trainer_state=trainer_state, lineage=lineage)
    return meta, state.get("rng", {})


def _check_training_state(state: dict[str, Any], file: Path, optimizer: torch.optim.Optimizer, lineage: Lineage) -> None:
    """Refuse, before anything loads, a training state that is not this run's model's: one recording another preset
    than the checkpoint's lineage (``save`` records it), or, whatever it records, parameter groups of other sizes or
    moments of other shapes than the optimiser's parameters. A copied-in ``training_state.pt`` of another preset's
    run failed in ``optimizer.load_state_dict`` with a ValueError traceback, and one of equal sizes but other shapes
    loaded silently, to fail at the first step."""
    theirs = state.get("preset")
    if isinstance(theirs, str) and theirs != lineage.preset:
        raise ConfigError("checkpoint", str(file), f"is the training state of a preset '{theirs}' run, but this "
                          f"checkpoint and run are preset '{lineage.preset}': restore the checkpoint's own "
                          "training_state.pt, or resume from another checkpoint")

    def refuse(what: str) -> ConfigError:
        return ConfigError("checkpoint", str(file), f"holds the optimiser state of another model than this preset "
                           f"'{lineage.preset}' run's ({what}): restore the checkpoint's own training_state.pt, or "
                           "resume from another checkpoint")

    saved = state["optimizer"]
    groups = saved.get("param_groups") if isinstance(saved, dict) else None
    moments = saved.get("state") if isinstance(saved, dict) else None
    if not isinstance(groups, list) or not isinstance(moments, dict) or not all(
            isinstance(g, dict) and isinstance(g.get("params"), list) for g in groups):
        raise DamagedCheckpoint("checkpoint", str(file), "is not a training state (its optimizer holds no "
                                "param_groups / state)")
    ours = [list(group["params"]) for group in optimizer.param_groups]
    sizes, wanted = [len(g["params"]) for g in groups], [len(g) for g in ours]
    if sizes != wanted:
        raise refuse(f"parameter groups of {sizes} tensors there, {wanted} here")
    shapes = {index: list(param.shape) for group, saved_group in zip(ours, groups, strict=True)
              for index, param in zip(saved_group["params"], group, strict=True)}
    for index, moment in moments.items():
        if index not in shapes:
            raise refuse(f"a moment for parameter {index!r}, which no group names")
        for name, value in (moment.items() if isinstance(moment, dict) else ()):
            if torch.is_tensor(value) and value.ndim > 0 and list(value.shape) != shapes[index]:
                raise refuse(f"its '{name}' of parameter {index} is {list(value.shape)} there, {shapes[index]} here")


def _check_tensors(file: Path, module: nn.Module, lineage: Lineage, names: str) -> None:
    """Refuse, from the file's header alone (no tensor is read), weights of another model: tensors of other
    shapes, and by ``names``: "all" (a strict load) also missing or unexpected names (tensors the module shares,
    tied weights, count as present when one of them is); "parameters" (an EMA file: trainable parameters only)
    names that are no parameter of the module; "shapes" (a non-strict load) nothing more. Such weights loaded
    with a multi-line RuntimeError, or in ``load_policy`` a bare KeyError."""
    from safetensors import safe_open

    def header(name: str) -> dict[str, list[int]]:
        with safe_open(name, framework="pt") as handle:
            return {key: list(handle.get_slice(key).get_shape()) for key in handle.keys()}

    found = _safetensors(header, None, file)
    tensors = dict(module.named_parameters()) if names == "parameters" else module.state_dict()
    wanted = {name: list(t.shape) for name, t in tensors.items()}
    shapes = [f"'{name}' {shape} here, {wanted[name]} in the model" for name, shape in found.items()
              if name in wanted and shape != wanted[name]]
    unexpected = sorted(set(found) - set(wanted)) if names != "shapes" else []
    missing = sorted(_uncovered(module, set(wanted) - set(found), set(found))) if names == "all" else []
    if shapes or unexpected or missing:
        parts = ([f"{len(shapes)} tensors of other shapes (e.g. {shapes[0]})"] if shapes else []) + \
            ([f"unexpected {unexpected[:3]}"] if unexpected else []) + ([f"missing {missing[:3]}"] if missing else [])
        raise ConfigError("checkpoint", str(file), f"holds the weights of another model than this "
                          f"{type(module).__name__} (its lineage says preset '{lineage.preset}'): {', '.join(parts)}; "
                          "nothing was loaded: load it with the preset it was trained with")


def _uncovered(module: nn.Module, absent: set[str], present: set[str]) -> set[str]:
    """The names of ``absent`` that share no storage with a ``present`` one (safetensors saves tied weights once)."""
    storage: dict[int, set[str]] = {}
    for name, tensor in module.state_dict().items():
        if _is_dtensor(tensor):  # an FSDP2 shard: tied names share its local tensor (a DTensor has no storage)
            tensor = tensor.to_local()
        pointer = tensor.untyped_storage().data_ptr()
        if pointer:
            storage.setdefault(pointer, set()).add(name)
    tied = {name for names in storage.values() if names & present for name in names}
    return absent - tied


def _safetensors(load, module: nn.Module | None, file: Path, **kwargs):
    """``load(module, file)`` (or ``load(file)``) with a damaged file as one line naming it."""
    from safetensors import SafetensorError

    try:
        return load(str(file), **kwargs) if module is None else load(module, str(file), **kwargs)
    except (SafetensorError, OSError) as err:
        size = file.stat().st_size if file.exists() else 0
        what = "is empty" if size == 0 else f"is damaged or truncated ({size} bytes)"
        raise DamagedCheckpoint("checkpoint", str(file), f"{what}: {' '.join(str(err).split())}") from None


def read_safetensors(file: str | Path, verify: bool | None = None) -> dict[str, torch.Tensor]:
    """The tensors of a safetensors file; a damaged one is a ``DamagedCheckpoint`` naming it. A file of a
    checkpoint folder (``ema.safetensors``, ``noise_actor.safetensors``) is first checked against its
    ``checksums.json`` (``verify_files``), unless ``verify=False`` or a ``verification(False)`` block."""
    file = Path(file)
    if (file.parent / "trainer_state.json").exists() and _verifying(verify, file.parent):
        verify_files(file.parent, [file.name])
    return _read_tensors(file)


def _read_tensors(file: Path) -> dict[str, torch.Tensor]:
    from safetensors.torch import load_file

    return _safetensors(load_file, None, file)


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


def verify_lineage(path: str | Path, verify: bool | None = None) -> None:
    """Refuse a checkpoint whose ``lineage.json`` was edited after it was written (e.g. its stage changed
    from sft to cpt so that it passes as an ``--init`` parent), or whose ``trainer_state.json`` lost the
    digest (deleting it used to switch this check off). ``verify=False`` (``--no-verify``) skips it."""
    folder = resolve_checkpoint(path)
    if not _verifying(verify, folder):
        return
    state = _read_json(folder / "trainer_state.json")
    _check_lineage_digest(folder, state if isinstance(state, dict) else {})


_REQUIRED_FIELD = object()


def state_field(meta: LoadedCheckpoint, key: str, kind: type | tuple[type, ...], default: Any = _REQUIRED_FIELD) -> Any:
    """``meta.trainer_state[key]`` (``default`` when absent, if given), refused in one line naming the file and
    the field when it is missing or not a ``kind``: a hand-edited ``trainer_state.json`` that ``--no-verify``
    let through would otherwise fail the resume with a bare KeyError or ValueError (or, for a ``float`` field, an
    OverflowError from an integer too large for a float: refused as well)."""
    file = meta.path / "trainer_state.json"
    value = meta.trainer_state.get(key, default)
    if value is _REQUIRED_FIELD:
        raise ConfigError(f"trainer_state.{key}", "<missing>", f"in {file}: a resume needs it; restore the "
                          "checkpoint's original trainer_state.json or resume from another checkpoint")
    kinds = kind if isinstance(kind, tuple) else (kind,)
    if not isinstance(value, kinds) or (isinstance(value, bool) and bool not in kinds) or (
            float in kinds and isinstance(value, int) and not math.isfinite(_as_float(value))):  # 2**1024: no float
        fits = " that fits a float" if float in kinds else ""
        raise ConfigError(f"trainer_state.{key}", value, f"in {file}: must be a "
                          f"{' or '.join(k.__name__ for k in kinds)}{fits}; restore the checkpoint's original "
                          "trainer_state.json")
    return value


def _as_float(value: int) -> float:
    try:
        return float(value)
    except OverflowError:
        return math.inf


def _read_json(path: Path) -> Any:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError) as err:  # UnicodeDecodeError and JSONDecodeError are ValueErrors
        raise DamagedCheckpoint("checkpoint", str(path), f"is not readable JSON ({err})") from None


# ---- FSDP2: a sharded run's checkpoints, in the same files ---------------------------------------------------------


def _is_dtensor(tensor: Any) -> bool:
    if not torch.distributed.is_available():
        return False
    from torch.distributed.tensor import DTensor

    return isinstance(tensor, DTensor)


def is_sharded(model: nn.Module) -> bool:
    """Whether ``model`` holds DTensor shards (``fully_shard``: FSDP2), whose saves and resumes are collectives."""
    return any(_is_dtensor(p) for p in model.parameters())


def gather_full_state(model: nn.Module, optimizer: torch.optim.Optimizer, ema: Any | None = None) -> FullState:
    """The model, optimiser and EMA of an FSDP2 run gathered whole onto rank 0's CPU, for ``CheckpointManager.save``
    to write as a one-process run would (sharded DTensors have no storage safetensors could read: "Attempted to access
    the data pointer on an invalid python storage"). A collective: every rank calls it, in step; the others get an
    empty ``FullState``. One tensor is gathered at a time, so a GPU holds at most one whole tensor beside its shards."""
    import torch.distributed as dist
    from torch.distributed.checkpoint.state_dict import (
        StateDictOptions,
        get_model_state_dict,
        get_optimizer_state_dict,
    )

    options = StateDictOptions(full_state_dict=True, cpu_offload=True)  # cpu_offload: rank 0 alone gets them
    weights = get_model_state_dict(model, options=options)
    moments = get_optimizer_state_dict(model, optimizer, options=options)
    main = dist.get_rank() == 0
    averages: dict[str, torch.Tensor] | None = None
    if ema is not None:
        averages = {}
        for name, tensor in ema.state_dict().items():  # the same order on every rank: one all-gather per tensor
            whole = tensor.full_tensor() if _is_dtensor(tensor) else tensor
            if main:
                averages[name] = whole.detach().cpu()
    if not main:
        return FullState()
    return FullState(model=weights, optimizer=_numbered(moments), ema=averages, tied=_tied_groups(model))


def _numbered(state: dict[str, Any]) -> dict[str, Any]:
    """``get_optimizer_state_dict``'s state (parameters by name) in ``optimizer.state_dict()``'s form (numbered in
    the order of the parameter groups), so ``training_state.pt`` is the one a one-process run writes."""
    order = [name for group in state["param_groups"] for name in group["params"]]
    number = {name: i for i, name in enumerate(order)}
    return {"state": {number[name]: moments for name, moments in state["state"].items()},
            "param_groups": [{**group, "params": [number[name] for name in group["params"]]}
                             for group in state["param_groups"]]}


def _named(model: nn.Module, optimizer: torch.optim.Optimizer, state: dict[str, Any]) -> dict[str, Any]:
    """A saved ``optimizer.state_dict()`` with its parameter numbers turned into the names
    ``set_optimizer_state_dict`` matches shards by (the inverse of ``_numbered``)."""
    names = {id(p): name for name, p in model.named_parameters()}
    order = [names[id(p)] for group in optimizer.param_groups for p in group["params"]]
    return {"state": {order[i]: moments for i, moments in state["state"].items()},
            "param_groups": [{**group, "params": [order[i] for i in group["params"]]}
                             for group in state["param_groups"]]}


def _tied_groups(model: nn.Module) -> list[list[str]]:
    """The model's state-dict names that share one tensor (tied embeddings and LM head: the same Parameter, sharded
    or not), each group sorted."""
    names: dict[int, list[str]] = {}
    for name, tensor in model.state_dict(keep_vars=True).items():
        names.setdefault(id(tensor), []).append(name)
    return [sorted(group) for group in names.values() if len(group) > 1]


def _save_full_model(full: FullState, file: Path) -> None:
    """``full.model`` as safetensors' ``save_model`` writes the unsharded model: each tied group stored once, under
    its first name, the others recorded in the metadata, so the two files are the same bytes for the same weights."""
    from safetensors.torch import save_file

    tensors = dict(full.model)
    metadata: dict[str, str] | None = None
    for group in full.tied:
        present = [name for name in group if name in tensors]
        for name in present[1:]:
            metadata = {} if metadata is None else metadata
            metadata.setdefault(name, present[0])
            del tensors[name]
    save_file({k: v.contiguous() for k, v in tensors.items()}, str(file), metadata=metadata)


def _read_full_state(folder: Path, full: FullState, model: nn.Module | None, ema: Any | None,
                     optimizer_state: dict[str, Any] | None) -> None:
    """Rank 0's part of an FSDP2 resume: the checked files' tensors into ``full``, each tied name given its group's
    tensor (the file stores it once), the EMA's names checked as ``EMA.load_state_dict`` does, so that nothing is
    broadcast unless all of it loads."""
    if model is not None:
        full.tied = _tied_groups(unwrap(model))
        full.model = _read_tensors(folder / "model.safetensors")
        for group in full.tied:
            present = next((name for name in group if name in full.model), None)
            for name in group if present is not None else ():
                full.model.setdefault(name, full.model[present])
    ema_file = folder / "ema.safetensors"
    if ema is not None and ema_file.exists():
        full.ema = _read_tensors(ema_file)
        missing = set(ema.state_dict()) - set(full.ema)
        if missing:
            raise ConfigError("ema", sorted(missing)[:3], "the checkpoint's EMA lacks these parameters")
    if optimizer_state is not None:
        full.optimizer = optimizer_state


def load_sharded_checkpoint(path: str | Path, model: nn.Module, optimizer: torch.optim.Optimizer, scheduler: Any,
                            ema: Any | None = None, strict: bool = True,
                            verify: bool | None = None) -> tuple[LoadedCheckpoint, dict[str, Any]]:
    """``load_checkpoint`` for an FSDP2 run's resume, a collective: rank 0 alone reads and checks the checkpoint (the
    digests, the fallback past damaged ones, the model's names and shapes), then broadcasts its tensors one at a time
    (``set_model_state_dict`` / ``set_optimizer_state_dict`` with ``broadcast_from_rank0``), each rank keeping its
    shards: one full copy on rank 0's CPU rather than one per rank. A checkpoint rank 0 refuses is refused on every
    rank (rank 0 raises its own error, the others one line saying so), so no rank waits for a broadcast forever.
    Returns what ``load_checkpoint`` returns, on every rank: the metadata and rank 0's RNG state."""
    import torch.distributed as dist
    from torch.distributed.checkpoint.state_dict import (
        StateDictOptions,
        set_model_state_dict,
        set_optimizer_state_dict,
    )

    main = dist.get_rank() == 0
    full = FullState()
    outcome: dict[str, Any] = {}
    if main:
        try:
            meta, rng = load_checkpoint(path, model, optimizer, scheduler, ema=ema, strict=strict, verify=verify,
                                        full=full)
        except Exception as err:
            dist.broadcast_object_list([{"error": f"{type(err).__name__}: {err}"}], src=0)
            raise
        outcome = {"meta": meta, "rng": rng, "ema": full.ema is not None, "moments": sorted(full.optimizer.get("state", {})),
                   "scheduler": scheduler.state_dict() if scheduler is not None else None}
    box = [outcome]
    dist.broadcast_object_list(box, src=0)
    outcome = box[0]
    if "error" in outcome:
        raise ConfigError("checkpoint", str(path), f"rank 0 could not load it, so no rank resumes ({outcome['error']})")
    options = StateDictOptions(full_state_dict=True, broadcast_from_rank0=True, strict=strict)
    set_model_state_dict(model, full.model, options=options)
    # not strict: a trainable parameter that never had a gradient (the LM head of an action-only SFT) has no moments,
    # as in a one-process run; DSD first gives every parameter zero moments at step 1 (a step at lr 0), so those it
    # gave the parameters the checkpoint has none for are dropped again: their first real step is then step 1
    moments = StateDictOptions(full_state_dict=True, broadcast_from_rank0=True, strict=False)
    set_optimizer_state_dict(model, optimizer, _named(model, optimizer, full.optimizer) if main else {},
                             options=moments)
    saved = set(outcome["moments"])
    for index, param in enumerate(p for group in optimizer.param_groups for p in group["params"]):
        if index not in saved:
            optimizer.state.pop(param, None)
    if outcome["ema"]:
        ema.load_state_dict(_scatter(ema.state_dict(), full.ema if main else {}))
    if not main and scheduler is not None:
        scheduler.load_state_dict(outcome["scheduler"])
    return outcome["meta"], outcome["rng"]


def _scatter(mine: dict[str, torch.Tensor], whole: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """Rank 0's whole tensors ``whole`` (empty elsewhere) as each rank's tensors shaped like ``mine``: a DTensor's
    shards of it (``distribute_tensor`` sends rank 0's), a plain tensor all of it (broadcast). A collective, one
    tensor at a time, in ``mine``'s order (the same on every rank)."""
    import torch.distributed as dist
    from torch.distributed.tensor import distribute_tensor

    comm = torch.device("cuda", torch.cuda.current_device()) if dist.get_backend() == "nccl" else torch.device("cpu")
    out: dict[str, torch.Tensor] = {}
    for name, tensor in mine.items():
        source = whole[name].to(tensor.dtype) if name in whole else torch.empty(tensor.shape, dtype=tensor.dtype)
        if _is_dtensor(tensor):
            out[name] = distribute_tensor(source.to(tensor.device), tensor.device_mesh, tensor.placements)
        else:
            source = source.to(comm)
            dist.broadcast(source, src=0)
            out[name] = source.to(tensor.device)
    return out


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
