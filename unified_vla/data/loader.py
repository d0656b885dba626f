"""Open a mixture and load it: sources per dataset, the mixture dataset, the resumable loader.

``open_mixture`` turns a validated mixture file into opened sources (one per dataset, each with
its own stats), their effective shares and the stats dict a checkpoint stores. ``MixtureLoader``
wraps a ``torch.utils.data.DataLoader`` (worker processes, collation) around the mixture
sampler; its ``state_dict()`` is the number of draws the *trainer consumed* (not what workers
prefetched), so resuming from a checkpoint continues the exact sequence. ``stream(convert)``
also turns each batch into the model's batch inside the workers, off the trainer's process.
"""

from __future__ import annotations

import functools
import math
import os
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from unified_vla.data.mixture import DatasetEntry, MixtureSampler, MixtureSpec, load_mixture
from unified_vla.errors import ConfigError

MAX_NUM_WORKERS = 256  # DataLoader worker processes, each holding the datasets open and 2 batches prefetched


@dataclass
class OpenedMixture:
    spec: MixtureSpec
    source: str
    entries: list[DatasetEntry]
    sources: list  # LeRobotSource | VLSource, one per entry
    shares: np.ndarray  # [D], sums to 1

    @property
    def sizes(self) -> list[int]:
        return [len(s) for s in self.sources]

    def stats_dict(self) -> dict:
        """Per-dataset normalisation stats (never merged), for checkpoints and inference."""
        return {s.name: s.stats.to_dict() for s in self.sources if s.stats is not None}

    def sampler(self, seed: int = 0, position: int = 0, rank: int = 0, world_size: int = 1) -> MixtureSampler:
        return MixtureSampler(self.shares, self.sizes, seed=seed, position=position, rank=rank, world_size=world_size)

    def rows(self) -> list[dict]:
        """One summary row per dataset (what ``uvla data stats`` prints)."""
        return [
            {"dataset": s.name, "embodiment": s.embodiment.name if s.embodiment else "-", "loss": e.loss,
             "group": e.group or "-", "frames": len(s), "episodes": s.num_episodes,
             "weight": e.weight if e.is_rule else float(e.weight), "share": float(p), "stages": list(e.stages),
             "synthetic": s.synthetic}
            for e, s, p in zip(self.entries, self.sources, self.shares, strict=True)
        ]


def open_mixture(
    mixture: str | os.PathLike,
    *,
    stage: str | None = None,
    horizon: int = 16,
    action_dim: int = 32,
    normalization: str = "quantile",
    with_images: bool = True,
    image_size: int | None = None,
    data_root: str | os.PathLike | None = None,
    seed: int = 0,
    supervised_horizon: str = "chunk",
) -> OpenedMixture:
    """Open every dataset of a mixture (those of ``stage`` only, if given).

    Relative dataset paths are resolved against ``data_root`` (default: the working
    directory). ``with_images=False`` is T2A's text-only mode: no image is ever decoded.
    """
    from unified_vla.data.dataset import LeRobotSource
    from unified_vla.data.vl_data import VLSource

    spec, source = load_mixture(mixture)
    root = Path(data_root) if data_root is not None else Path.cwd()
    indices = [i for i, e in enumerate(spec.datasets) if stage is None or stage in e.stages]
    if not indices:
        raise ConfigError("stage", stage, f"no dataset of this mixture feeds that stage (it has: {', '.join(spec.stages)})", source=source)
    entries, sources = [], []
    for i in indices:
        entry = spec.datasets[i]
        path = Path(entry.path) if Path(entry.path).is_absolute() else root / entry.path
        prefix = f"datasets[{i}]"
        if not path.exists():
            raise ConfigError(f"{prefix}.path", entry.path, f"no dataset at {path}; create it first (see the mixture's description)", source=source)
        if entry.loss == "vl":
            opened = VLSource(path, name=entry.display_name, horizon=horizon, action_dim=action_dim,
                              image_size=image_size, source=source, field_prefix=prefix)
        else:
            opened = LeRobotSource(path, name=entry.display_name, embodiment=entry.embodiment, horizon=horizon,
                                   action_dim=action_dim, normalization=normalization, with_images=with_images,
                                   image_size=image_size, instructions=entry.instructions,
                                   episode_frames=entry.episode_frames, cameras=entry.cameras,
                                   supervised_horizon=supervised_horizon, seed=seed,
                                   source=source, field_prefix=prefix)
        entries.append(entry)
        sources.append(opened)
    frames: list[int | None] = [None] * len(spec.datasets)
    for i, opened in zip(indices, sources, strict=True):
        frames[i] = len(opened)
    shares = spec.shares(frames)[indices]
    return OpenedMixture(spec=spec, source=source, entries=entries, sources=sources, shares=shares)


def open_mixture_for_preset(mixture, preset, *, stage: str | None = None, **kwargs) -> OpenedMixture:
    """``open_mixture`` with H, K, the normalisation mode and the image size taken from a preset;
    refuses an embodiment with more cameras than the preset's per-view parts have slots for."""
    opened = open_mixture(
        mixture, stage=stage, horizon=preset.action.horizon, action_dim=preset.action.action_dim,
        normalization=preset.action.normalization, supervised_horizon=preset.action.supervised_horizon,
        image_size=kwargs.pop("image_size", preset.backbone.image_size), **kwargs,
    )
    slots = preset.expert.spatial_readout_views  # per-view gates of the spatial readout (0: none, any count fits)
    for entry, source in zip(opened.entries, opened.sources, strict=True):
        body = getattr(source, "embodiment", None)
        if slots and body is not None and len(body.cameras) > slots:
            index = opened.spec.datasets.index(entry)
            raise ConfigError(f"datasets[{index}].embodiment", body.name,
                              f"{body.name} has {len(body.cameras)} cameras but preset {preset.name}'s spatial readout "
                              f"has per-view gates for {slots} (expert.spatial_readout_views): drop a camera from the "
                              "prompt, or use a preset with more slots (or none)", source=opened.source)
    return opened


class MixtureDataset:
    """Map-style dataset indexed by the sampler's ``(dataset, frame, draw)`` keys."""

    def __init__(self, sources: list) -> None:
        self.sources = sources

    def __len__(self) -> int:
        return sum(len(s) for s in self.sources)

    def __getitem__(self, key: tuple[int, int, int]) -> dict:
        dataset, frame, draw = key
        return self.sources[dataset].sample(frame, draw)


def _collate_and_convert(samples: list[dict], convert: Callable[[dict], dict]) -> dict:
    """The DataLoader's ``collate_fn`` when the loader converts: collate, then ``convert``."""
    from unified_vla.data.collate import collate_samples

    return convert(collate_samples(samples))


PR_SET_PDEATHSIG = 1  # linux/prctl.h


def die_with_parent(parent: int, worker_id: int | None = None) -> None:
    """A DataLoader worker's ``worker_init_fn``: the kernel SIGKILLs the worker when its parent dies
    (``prctl(PR_SET_PDEATHSIG)``, Linux), so a SIGKILLed trainer leaves no orphaned workers (~500 MB
    each) behind; torch's own watchdog only notices between batches. A worker whose parent died
    before the signal was armed exits at once. Workers must be started from the trainer's main
    thread (the signal follows the thread that forked them), as ``MixtureLoader.stream`` is."""
    import signal
    import sys

    if sys.platform.startswith("linux"):
        import ctypes

        try:
            ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
        except (OSError, AttributeError):  # no libc prctl: torch's watchdog remains
            pass
    if os.getppid() != parent:
        os._exit(1)


@dataclass
class MixtureLoader:
    """Batches from a mixture, forever; ``state_dict`` / ``load_state_dict`` for checkpoints.

    ``rank`` / ``world_size``: each data-parallel process gets a disjoint slice of the same
    global sequence; ``batch_size`` is per process. Iterating gives collated data batches;
    ``stream(convert)`` gives ``convert(batch)`` instead, computed where batches are collated.
    """

    mixture: OpenedMixture
    batch_size: int
    num_workers: int = 0
    seed: int = 0
    rank: int = 0
    world_size: int = 1
    position: int = 0  # global draws consumed so far (all ranks)
    _consumed: int = field(default=0, init=False)

    def __post_init__(self) -> None:
        if self.batch_size < 1:
            raise ConfigError("batch_size", self.batch_size, "must be >= 1")
        if not 0 <= self.num_workers <= MAX_NUM_WORKERS:  # a stage config checks the same; a direct caller too
            raise ConfigError("num_workers", self.num_workers, f"must be in 0..{MAX_NUM_WORKERS}")

    def __iter__(self) -> Iterator[dict]:
        return self.stream()

    def stream(self, convert: Callable[[dict], dict] | None = None) -> Iterator[dict]:
        """Batches from ``position`` on; with ``convert`` (data batch -> model batch) each is converted
        as part of collation: inside the worker processes when ``num_workers > 0``, so the trainer's
        process only runs the model.

        ``convert`` must be picklable (``training.batches.batch_converter`` is) and a pure function
        of its batch (the flow noise is seeded by each sample's global draw), so the batches are the
        same bit for bit whichever process converts them, and resuming continues them exactly.
        """
        import torch

        from unified_vla.data.collate import collate_samples

        sampler = self.mixture.sampler(self.seed, self.position, self.rank, self.world_size)
        collate = collate_samples if convert is None else functools.partial(_collate_and_convert, convert=convert)
        loader = torch.utils.data.DataLoader(
            MixtureDataset(self.mixture.sources), batch_size=self.batch_size, sampler=sampler,
            num_workers=self.num_workers, collate_fn=collate,
            persistent_workers=False, prefetch_factor=2 if self.num_workers else None,
            worker_init_fn=functools.partial(die_with_parent, os.getpid()) if self.num_workers else None,
        )
        for batch in loader:
            self.position += self.batch_size * self.world_size
            yield batch

    def datasets_of(self, end: int) -> list[str]:
        """The dataset of each sample of this rank's batch whose draws end at global ``end`` (the
        ``position`` right after ``stream`` yielded it): what the trainer names when a loss diverges."""
        span = self.batch_size * self.world_size
        sampler = self.mixture.sampler(self.seed, 0, self.rank, self.world_size)
        names = []
        for dataset, _, draw in sampler.draws(max(end - span, 0)):
            if draw >= end:
                break
            if (draw - self.rank) % self.world_size == 0:
                names.append(self.mixture.sources[dataset].name)
        return names

    def state_dict(self) -> dict:
        return {"seed": self.seed, "position": self.position, "world_size": self.world_size,
                "sizes": self.mixture.sizes, "shares": self.mixture.shares.tolist()}

    def load_state_dict(self, state: dict) -> None:
        """Continue from a ``state_dict``. Its fields are checked first, each refused in one line naming it: a
        resume hands this the ``data`` record of a checkpoint's ``trainer_state.json``, and one edited (re-signed,
        or let through by ``--no-verify``) failed with a bare KeyError, TypeError or ValueError (found by the fuzz
        of tests/test_faults.py)."""
        check_loader_state(state)
        if list(state["sizes"]) != self.mixture.sizes or len(state["shares"]) != len(self.mixture.shares) or \
                not np.allclose(state["shares"], self.mixture.shares):
            raise ConfigError("loader state", {"sizes": state["sizes"]},
                              f"was saved for other data (sizes now {self.mixture.sizes}); resume with the same mixture")
        self.seed, self.position = int(state["seed"]), int(state["position"])


LOADER_STATE_KEYS = ("seed", "position", "world_size", "sizes", "shares")


def check_loader_state(state: object) -> None:
    """Refuse a loader state that ``MixtureLoader.state_dict`` cannot have written, naming the key and its value."""
    def integer(value: object, low: int) -> bool:
        return isinstance(value, int) and not isinstance(value, bool) and low <= value < 2**63

    where = "in the 'data' record of the checkpoint's trainer_state.json (edited or damaged): resume from another " \
            "checkpoint or restore that file"
    if not isinstance(state, dict):
        raise ConfigError("loader state", type(state).__name__, f"must be an object {where}")
    for key in LOADER_STATE_KEYS:
        if key not in state:
            raise ConfigError(f"loader state.{key}", "<missing>", f"a resume needs it {where}")
    for key, low in (("seed", 0), ("position", 0), ("world_size", 1)):
        if not integer(state[key], low):
            raise ConfigError(f"loader state.{key}", state[key], f"must be an integer in [{low}, 2**63) {where}")
    sizes, shares = state["sizes"], state["shares"]
    if not isinstance(sizes, list) or not all(integer(n, 0) for n in sizes):
        raise ConfigError("loader state.sizes", sizes, f"must be a list of frame counts {where}")
    if not isinstance(shares, list) or not all(
            isinstance(p, int | float) and not isinstance(p, bool) and math.isfinite(p) and p >= 0 for p in shares):
        raise ConfigError("loader state.shares", shares, f"must be a list of finite shares >= 0 {where}")
