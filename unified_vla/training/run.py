"""Run folders, initialisation from a parent stage, and the supervised training loop.

The stage scripts in ``stages/`` decide *what* trains on *which* data (their freeze and input
rules); this module does the rest the same way for every stage: the run folder, resume, the
loop (grad accumulation, bf16 autocast, clipping, EMA), metrics and checkpoints.
"""

from __future__ import annotations

import math
import os
import signal
import statistics
import time
from collections import deque
from collections.abc import Callable, Iterator
from contextlib import nullcontext
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
import yaml
from torch import nn

from unified_vla.errors import ConfigError, TrainingDiverged
from unified_vla.folder_lock import close_in_forked_children, lock_holder
from unified_vla.training.checkpoint import (
    CheckpointManager,
    gather_full_state,
    is_sharded,
    list_checkpoints,
    load_checkpoint,
    load_sharded_checkpoint,
    parent_record,
    state_field,
    verify_lineage,
)
from unified_vla.training.config import StageConfig, validate_stage_config
from unified_vla.training.distributed import DistContext, all_reduce_mean
from unified_vla.training.ema import EMA
from unified_vla.training.lineage import Lineage, check_init, check_layout
from unified_vla.training.metrics import MetricsLogger
from unified_vla.training.optim import build_optimizer, build_scheduler
from unified_vla.training.seeding import rng_state, set_rng_state

CONFIG_FILE = "config.yaml"
SUMMARY_FILE = "summary.json"
# Fault injection for the resume test: the process SIGKILLs itself right after this step's checkpoint.
FAULT_KILL_ENV = "UVLA_FAULT_KILL_AFTER_STEP"
# trainer_state.json keys: the run's training seconds up to the checkpoint (over its resumes; what max_seconds
# counts), and true on the checkpoint a run stopped at because it reached max_seconds
TRAIN_SECONDS_KEY = "train_seconds"
TIME_LIMIT_KEY = "stopped_at_time_limit"
# the config fields --resume may change: they bound how long the run trains, not what it trains
RESUME_MAY_CHANGE = frozenset({"max_seconds"})


# What a start writes before its first checkpoint (the RL stage evaluates its starting policy first).
START_FILES = (CONFIG_FILE, "metrics.jsonl", "tb", "evaluations", "evaluations.json")
ABORTED_DIR = "aborted_starts"


def prepare_run_dir(out: str | Path, config: Any, resume: bool, ctx: DistContext,
                    validate: Callable[[Any, str], Any] = validate_stage_config,
                    may_change: frozenset[str] = RESUME_MAY_CHANGE) -> Path:
    """Create ``out`` (or check it for ``--resume``); never overwrite a previous run's checkpoints.

    ``config`` is a stage config (``StageConfig``, or ``RLConfig`` with its own ``validate``). A folder
    holding no complete checkpoint (a start killed before its first save) is reused by a fresh start:
    that start's files are moved aside into ``ABORTED_DIR/`` first, so nothing is lost or mixed in.

    The folder is locked (``lock_run_dir``) for the life of this process, or until ``release_run_dir``:
    a second process writing the same run is refused, naming the holder. ``--resume`` refuses a config that differs
    from the saved one except in ``may_change`` (the new values are then saved as the ones in force)."""
    out = Path(out)
    saved = out / CONFIG_FILE
    if not ctx.is_main:  # rank 0 alone checks and writes; the others would race its first metrics line
        return out
    if resume and not out.is_dir():
        raise ConfigError("--resume", str(out), "no complete checkpoint to resume from there (no such folder); "
                          "start a run there without --resume")
    lock_run_dir(out)  # before looking inside: another writer's files are never judged or moved
    try:
        return _prepare_locked(out, saved, config, resume, validate, may_change)
    except BaseException:
        release_run_dir(out)
        raise


def _prepare_locked(out: Path, saved: Path, config: Any, resume: bool, validate: Callable[[Any, str], Any],
                    may_change: frozenset[str]) -> Path:
    from unified_vla.yaml_files import read_yaml_mapping

    leftovers = [out / name for name in START_FILES if (out / name).exists()]
    if resume:
        if not list_checkpoints(out):
            what = ("its start stopped before the first checkpoint: run it again without --resume (the folder "
                    "is reused, the dead start's files are kept aside)" if leftovers else
                    "start a run there without --resume")
            raise ConfigError("--resume", str(out), f"no complete checkpoint to resume from there; {what}")
        previous = validate(read_yaml_mapping(saved, "a run's saved config"), str(saved))
        changed = {k for k, v in config.model_dump().items() if previous.model_dump().get(k) != v}
        if changed - may_change:
            raise ConfigError("--resume", sorted(changed - may_change),
                              f"differ from the run's saved {saved}; resume with the same config")
        if changed:  # a new time limit (or RL's longer run): the saved config says the one in force
            saved.write_text(yaml.safe_dump(config.model_dump(), sort_keys=False))
        return out
    if list_checkpoints(out):
        raise ConfigError("--out", str(out), "already holds a run; pass --resume to continue it or choose another folder")
    if any(path.name != CONFIG_FILE for path in leftovers):  # a lone config: a start that never trained
        _set_aside(out, leftovers)
    out.mkdir(parents=True, exist_ok=True)
    saved.write_text(yaml.safe_dump(config.model_dump(), sort_keys=False))
    return out


LOCK_FILE = "run.lock"
_held_locks: dict[str, int] = {}  # resolved run folder -> the open lock file this process holds


def lock_run_dir(out: str | Path) -> None:
    """Take the run folder's advisory lock (``fcntl.flock`` on ``out/run.lock``, holding this process's PID
    and host) or refuse with one line naming its holder. The kernel drops it when the process ends, however
    it ends (SIGKILL included); taking it again in the holding process is a no-op."""
    import fcntl
    import json
    import socket
    from datetime import UTC, datetime

    out = Path(out)
    key = str(out.resolve())
    if key in _held_locks:
        return
    out.mkdir(parents=True, exist_ok=True)
    fd = os.open(out / LOCK_FILE, os.O_RDWR | os.O_CREAT, 0o644)  # close-on-exec: exec'd children never hold it
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        holder = lock_holder(fd)
        os.close(fd)
        raise ConfigError("--out", str(out), f"is in use by {holder}, which is writing this run; wait for it "
                          "to end (or stop it) or choose another folder") from None
    except OSError:  # a file system without flock (some network mounts): go on unlocked
        os.close(fd)
        return
    os.ftruncate(fd, 0)
    record = {"pid": os.getpid(), "host": socket.gethostname(),
              "since_utc": datetime.now(UTC).isoformat(timespec="seconds")}
    os.write(fd, (json.dumps(record) + "\n").encode())
    _held_locks[key] = fd


close_in_forked_children(_held_locks)  # the lock stays the trainer's alone (DataLoader workers, env processes)


def release_run_dir(out: str | Path) -> None:
    """Give up this process's lock of ``out`` (when its run has ended)."""
    fd = _held_locks.pop(str(Path(out).resolve()), None)
    if fd is not None:
        os.close(fd)


def _set_aside(out: Path, leftovers: list[Path]) -> Path:
    """Move a dead start's files into ``out/ABORTED_DIR/<utc time>/`` and say so on stderr."""
    import sys
    from datetime import UTC, datetime

    stamp = datetime.now(UTC).strftime("%Y%m%dT%H%M%S")
    aside = out / ABORTED_DIR / stamp
    suffix = 1
    while aside.exists():
        aside, suffix = out / ABORTED_DIR / f"{stamp}-{suffix}", suffix + 1
    aside.mkdir(parents=True)
    for path in leftovers:
        os.rename(path, aside / path.name)
    print(f"note: {out} held a start that stopped before its first checkpoint; its files "
          f"({', '.join(p.name for p in leftovers)}) are now in {aside}", file=sys.stderr)
    return aside


def init_from(model: nn.Module, init: str | None, stage: str, preset: str) -> dict[str, Any] | None:
    """Load a parent stage's weights into ``model`` after checking the lineage rules."""
    if init is None:
        return None
    record = parent_record(init)
    parent = Lineage.from_file(Path(record["path"]) / "lineage.json")
    check_init(parent, str(init), stage, preset)
    check_layout(parent, record["path"])  # an old layout is the likelier story than an edit: say that first
    verify_lineage(record["path"])
    load_checkpoint(record["path"], model=model, training_state=False)  # the weights only
    return record


@dataclass
class StageRun:
    """What every supervised stage does the same way: processes, seeds, run folder, data, model, loop.

    A stage script states only its own rules through the arguments of ``data`` and ``model``::

        run = StageRun.start("t2a", config, out, resume)
        mixture, batches = run.data(with_images=False)
        model = run.model(init, freeze_backbone=True, text_only=True)
        return run.train(model, mixture, batches)
    """

    stage: str
    config: StageConfig
    run_dir: Path
    ctx: DistContext
    resume: bool
    preset: Any = None
    parent: dict[str, Any] | None = None
    device: torch.device = field(default_factory=lambda: torch.device("cpu"))

    @classmethod
    def start(cls, stage: str, config: StageConfig, out: str | Path, resume: bool,
              device: str | None = None) -> StageRun:
        """``device``: ``--device`` (cuda, cuda:N, cpu, auto / None: cuda if available); under torchrun each
        process takes ``cuda:LOCAL_RANK`` and the group joins over nccl (gloo for cpu)."""
        from unified_vla.devices import rank_device, resolve_device
        from unified_vla.presets import get_preset
        from unified_vla.training.distributed import init_distributed
        from unified_vla.training.seeding import seed_everything

        chosen = resolve_device(device)  # before any process group, folder or data: a missing GPU is one line
        if int(os.environ.get("WORLD_SIZE", "1")) > 1:
            chosen = rank_device(chosen, int(os.environ.get("LOCAL_RANK", "0")))
        chosen = torch.device(chosen)
        if chosen.type == "cuda":
            torch.cuda.set_device(chosen)  # before nccl joins: each process its own GPU
        ctx = init_distributed("nccl" if chosen.type == "cuda" else "gloo")
        if config.threads is not None:
            torch.set_num_threads(config.threads)
        seed_everything(config.seed + ctx.rank)
        run_dir = prepare_run_dir(out, config, resume, ctx)
        return cls(stage=stage, config=config, run_dir=run_dir, ctx=ctx, resume=resume,
                   preset=get_preset(config.preset), device=chosen)

    def data(self, with_images: bool):
        """The config's mixture (its datasets that feed this stage) and a resumable loader over it."""
        from unified_vla.data.loader import MixtureLoader, open_mixture_for_preset

        config = self.config
        mixture = open_mixture_for_preset(config.mixture, self.preset, stage=self.stage, with_images=with_images,
                                          seed=config.seed, data_root=config.data_root)
        batches = MixtureLoader(mixture, batch_size=config.batch_size, num_workers=config.num_workers,
                                seed=config.seed, rank=self.ctx.rank, world_size=self.ctx.world_size)
        return mixture, batches

    def model(self, init: str | None, freeze_backbone: bool, text_only: bool):
        """A fresh model of the preset, initialised from ``init`` (lineage-checked), with the freeze rules."""
        from unified_vla.models.modeling import build_model

        # each group in its params_dtype from the start (a bf16 VLM is built / loaded in bf16, no fp32 copy first)
        model = build_model(self.preset, params_dtype=self.config.params_dtype.model_dump())
        self.parent = init_from(model, init, self.stage, self.config.preset)  # the parent's weights, cast on copy
        model.configure_stage(freeze_backbone=freeze_backbone, text_only=text_only)
        return model.to(self.device)

    def train(self, model: nn.Module, mixture: Any, batches: Any) -> TrainResult:
        from unified_vla.training.batches import batch_converter
        from unified_vla.training.distributed import shutdown, wrap_model

        lineage = Lineage.for_run(self.stage, self.preset, self.parent, self.config, mixture)
        try:
            result = train_supervised(
                stage=self.stage, config=self.config, run_dir=self.run_dir, model=model,
                wrapped=wrap_model(model, self.ctx, self.config.distributed, bf16=self.config.bf16), batches=batches,
                to_model_batch=batch_converter(model.processor(), self.config.seed), lineage=lineage,
                ctx=self.ctx, resume=self.resume, device=self.device,
            )
        finally:
            release_run_dir(self.run_dir)
        shutdown(self.ctx)
        return result


@dataclass
class TrainResult:
    run_dir: Path
    step: int  # the last step trained: config.steps, or fewer when the run stopped at its time limit
    final_loss: float
    checkpoint: Path
    history: list[dict[str, Any]] = field(default_factory=list)
    stopped_at_time_limit: bool = False
    train_seconds: float | None = None  # the run's loop seconds over its resumes (what max_seconds counts)


def _clock() -> float:
    """The clock ``max_seconds`` is counted on (a function of its own so a test can step it)."""
    return time.perf_counter()


def train_supervised(
    *,
    stage: str,
    config: StageConfig,
    run_dir: Path,
    model: nn.Module,
    wrapped: nn.Module,
    batches: Any,
    to_model_batch: Callable[[dict], dict],
    lineage: Lineage,
    ctx: DistContext,
    resume: bool,
    progress: bool = True,
    device: str | torch.device | None = None,
) -> TrainResult:
    """The loop shared by T2A, CPT and SFT.

    ``model`` is the bare model (checkpoints, EMA), ``wrapped`` the DDP/FSDP view of it that runs
    forward; ``batches`` is a ``MixtureLoader`` (it has ``state_dict``) yielding collated data
    batches; ``to_model_batch`` turns one into the model's input dict, inside the loader's worker
    processes when it has any (``MixtureLoader.stream``).

    With ``config.max_seconds`` the loop also ends, checkpointed, at the first step at which the run's
    training seconds (``_clock``, summed over its resumes) reach it: a budget of wall-clock rather than steps,
    on a schedule still shaped by ``config.steps``.

    ``device`` (default: where the model's parameters are): each batch is moved there before its forward;
    ``bf16`` autocasts on that device's kind (cuda or cpu).
    """
    device = torch.device(device) if device is not None else _model_device(model)
    if config.compile:  # before the first forward: DDP's wrapper calls the same model, now compiled
        model.enable_compile(training=True, sampling=False)
    optimizer = build_optimizer(model, config.lr, config.weight_decay)
    scheduler = build_scheduler(optimizer, config.warmup_steps, config.steps, config.min_lr_ratio)
    ema = EMA(model, config.ema_decay) if config.ema_decay else None
    checkpoints = CheckpointManager(run_dir, keep_last=config.keep_last)
    # FSDP2: the model, its optimiser moments and EMA are shards; a save gathers them and a resume scatters them, on
    # every rank (collectives), in the files a one-process run writes
    sharded = is_sharded(model)
    start, spent_before, loss_value = 0, 0.0, float("nan")  # spent_before: training seconds before this process
    if resume:
        meta, rng = (load_sharded_checkpoint if sharded else load_checkpoint)(run_dir, model, optimizer, scheduler,
                                                                               ema=ema)
        batches.load_state_dict(state_field(meta, "data", dict))
        set_rng_state(rng)
        start = meta.step
        spent_before = float(state_field(meta, TRAIN_SECONDS_KEY, (int, float), 0.0))  # older checkpoints: not recorded
        loss_value = float(state_field(meta, "loss", (int, float), float("nan")))
    logger = MetricsLogger(run_dir, enabled=ctx.is_main, resume_step=start if resume else None)  # drops rows past it
    autocast = (lambda: torch.autocast(device.type, dtype=torch.bfloat16)) if config.bf16 else nullcontext
    warning = precision_warning(config.bf16) if device.type == "cpu" else None  # the CPU's bf16 matmul, not a GPU's
    if warning is not None and ctx.is_main:
        import warnings

        warnings.warn(warning, stacklevel=2)
    stream: Iterator[dict] = batches.stream(convert=to_model_batch)  # converted in its workers, if any
    history: list[dict[str, Any]] = []
    guard = DivergenceGuard(stage, config.divergence_factor, checkpoints)
    kill_after = int(os.environ.get(FAULT_KILL_ENV, "-1"))

    limit = config.max_seconds
    spent = spent_before
    # a resumed run that had already reached its limit trains no step (a larger --set max_seconds trains on)
    stopped = limit is not None and spent >= limit and start < config.steps
    bar = _progress(stage, start, config.steps) if (progress and ctx.is_main and not stopped) else None
    wrapped.train()
    tick, samples = time.perf_counter(), 0
    started, samples_total = tick, 0
    clock_start, reached = _clock(), start
    for step in range(start, start if stopped else config.steps):
        optimizer.zero_grad(set_to_none=True)
        metrics_sum: dict[str, float] = {}
        ends: list[int] = []  # where this step's batches end in the loader's sequence: names their datasets
        for _ in range(config.grad_accum):
            batch = to_device(next(stream), device)
            ends.append(getattr(batches, "position", 0))
            with autocast():
                loss, metrics = _forward_loss(wrapped, batch)
            (loss / config.grad_accum).backward()
            for key, value in metrics.items():
                metrics_sum[key] = metrics_sum.get(key, 0.0) + value / config.grad_accum
            samples += batch["action_mask"].shape[0] * ctx.world_size
            samples_total += batch["action_mask"].shape[0] * ctx.world_size
        grad_norm = torch.nn.utils.clip_grad_norm_([p for p in model.parameters() if p.requires_grad], config.grad_clip)
        if hasattr(grad_norm, "full_tensor"):  # FSDP2: a DTensor over the shards; the global norm on every rank
            grad_norm = grad_norm.full_tensor()
        lr = optimizer.param_groups[0]["lr"]
        loss_value = float(all_reduce_mean(torch.tensor(metrics_sum["loss"]), ctx))  # the same on every rank
        diverged = guard.check(step + 1, loss_value, float(grad_norm), lambda: _batch_datasets(batches, ends))
        if diverged is not None:  # before the step: the weights stay those of the last finite step
            logger.log(step + 1, {"loss": loss_value, "grad_norm": float(grad_norm), "diverged": True})
            logger.close()
            if bar is not None:
                bar[0].stop()
            raise diverged
        optimizer.step()
        scheduler.step()
        if ema is not None:
            ema.update(model)
        done = reached = step + 1
        spent = spent_before + _clock() - clock_start
        if limit is not None and done < config.steps:  # every rank stops at the same step, or DDP would hang
            stopped = float(all_reduce_mean(torch.tensor(float(spent >= limit)), ctx)) > 0
        if done % config.log_every == 0 or done == config.steps or stopped:
            elapsed = time.perf_counter() - tick
            row = {**metrics_sum, "loss": loss_value, "lr": lr, "grad_norm": float(grad_norm),
                   "samples_per_s": samples / max(elapsed, 1e-9), TRAIN_SECONDS_KEY: spent}
            if stopped:
                row[TIME_LIMIT_KEY] = True
            logger.log(done, row)
            history.append({"step": done, **row})
            tick, samples = time.perf_counter(), 0
        if bar is not None:
            rate = samples_total / max(time.perf_counter() - started, 1e-9)
            bar[0].update(bar[1], advance=1, loss=loss_value, lr=lr, rate=rate)
        if done % config.save_every == 0 or done == config.steps or stopped:
            full = gather_full_state(model, optimizer, ema) if sharded else None  # every rank, or rank 0 waits
            if ctx.is_main:
                state = {"data": batches.state_dict(), "loss": loss_value, TRAIN_SECONDS_KEY: spent,
                         **({TIME_LIMIT_KEY: True} if stopped else {})}
                checkpoints.save(done, model, optimizer, scheduler, lineage, trainer_state=state,
                                 rng=rng_state(), ema=ema, full=full)
            if done == kill_after:
                os.kill(os.getpid(), signal.SIGKILL)
        if stopped:
            break
    if bar is not None:
        bar[0].stop()
    logger.close()
    latest = checkpoints.latest()
    if stopped and ctx.is_main:
        print(f"{stage}: stopped at the time limit (max_seconds {limit:g}, {spent:.1f} s trained) at step "
              f"{reached} of {config.steps}; checkpoint {latest}" + (
                  "" if reached > start else "; it had reached the limit before this resume: "
                  "--set max_seconds=LONGER (or null) trains on toward steps"), flush=True)
    return TrainResult(run_dir=run_dir, step=reached, final_loss=loss_value,
                       checkpoint=latest if latest is not None else run_dir, history=history,
                       stopped_at_time_limit=stopped, train_seconds=spent)


class DivergenceGuard:
    """Stops a run whose loss or gradient norm is not finite, or whose loss exceeds ``factor`` x the
    running median of the last ``WINDOW`` finite losses (``StageConfig.divergence_factor``).

    ``check`` returns the error to raise (one line: stage, step, value, the datasets of the batch and
    the checkpoint that is kept) or None. The median has a floor (``FLOOR``) so a run that reached a
    tiny loss is not stopped by an ordinary bump, and needs ``MIN_HISTORY`` steps before it judges."""

    WINDOW = 50
    MIN_HISTORY = 3
    FLOOR = 1e-2

    def __init__(self, stage: str, factor: float | None, checkpoints: CheckpointManager) -> None:
        self.stage, self.factor, self.checkpoints = stage, factor, checkpoints
        self.recent: deque[float] = deque(maxlen=self.WINDOW)

    def check(self, step: int, loss: float, grad_norm: float,
              datasets: Callable[[], list[str]]) -> TrainingDiverged | None:
        if not math.isfinite(loss):
            field, value, what = "loss", loss, "is not finite"
        elif not math.isfinite(grad_norm):
            field, value, what = "grad_norm", grad_norm, "is not finite"
        elif (self.factor is not None and len(self.recent) >= self.MIN_HISTORY
              and loss > self.factor * max(statistics.median(self.recent), self.FLOOR)):
            median = statistics.median(self.recent)
            field, value = "loss", loss
            what = (f"exceeds divergence_factor {self.factor:g} x the median {median:.4g} of the last "
                    f"{len(self.recent)} steps")
        else:
            self.recent.append(loss)
            return None
        names = ", ".join(dict.fromkeys(datasets())) or "unknown datasets"
        last = self.checkpoints.latest_finite()
        kept = f"the last finite checkpoint {last} is kept" if last else "no checkpoint had been written yet"
        return TrainingDiverged(field, value, f"{what} at step {step} (a batch of {names}); the run is stopped, "
                                f"{kept}; start again with a lower lr or grad_clip", source=self.stage)


def _batch_datasets(batches: Any, ends: list[int]) -> list[str]:
    """The datasets of the batches that ended at ``ends`` (a ``MixtureLoader`` knows; others may not)."""
    if not hasattr(batches, "datasets_of"):
        return []
    return [name for end in ends for name in batches.datasets_of(end)]


def precision_warning(bf16: bool) -> str | None:
    """The line a ``bf16: true`` run prints on a CPU without native bf16 matmul (no AMX / AVX512-BF16),
    where oneDNN emulates it: a bf16 matmul measured ~60x slower than fp32 there (bench/precision_ops.py)."""
    from unified_vla.models import precision

    if not bf16 or precision.native_bf16():
        return None
    return ("bf16: true on a CPU without native bf16 matmul (no AMX / AVX512-BF16): bf16 autocast runs "
            "emulated and is several times slower than fp32 here; set bf16: false (docs/throughput.md)")


def _forward_loss(wrapped: nn.Module, batch: dict) -> tuple[torch.Tensor, dict[str, float]]:
    # DDP must see a forward() call to synchronise gradients, and FSDP2's root must too (its hooks gather the
    # parameters it holds itself); the bare model exposes compute_loss.
    from torch.distributed.fsdp import FSDPModule

    if (hasattr(wrapped, "module") and isinstance(wrapped.module, nn.Module)) or isinstance(wrapped, FSDPModule):
        return wrapped(batch)
    return wrapped.compute_loss(batch)


def to_device(batch: dict, device: torch.device) -> dict:
    """``batch`` with every tensor on ``device`` (the loader builds batches on the CPU, in its workers)."""
    if device.type == "cpu":
        return batch
    return {k: v.to(device, non_blocking=True) if isinstance(v, torch.Tensor) else v for k, v in batch.items()}


def _model_device(model: nn.Module) -> torch.device:
    param = next(model.parameters(), None)
    return param.device if param is not None else torch.device("cpu")


def _progress(stage: str, start: int, total: int):
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

    bar = Progress(
        TextColumn(f"[bold]{stage}[/]"), BarColumn(), MofNCompleteColumn(),
        TextColumn("loss {task.fields[loss]:.4f}"), TextColumn("lr {task.fields[lr]:.2e}"),
        TextColumn("{task.fields[rate]:.1f} samples/s"), TimeRemainingColumn(), transient=False,
    )
    task = bar.add_task(stage, total=total, completed=start, loss=float("nan"), lr=0.0, rate=0.0)
    bar.start()
    return bar, task
