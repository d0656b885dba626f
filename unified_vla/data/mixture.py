"""Data mixtures: validated YAML schema, effective shares and the seeded, resumable sampler.

A mixture file (``data_mixtures/NAME.yaml``) lists datasets, each with:

* ``path`` (a LeRobot dataset, or a VL dataset for ``loss: vl``), optional ``name``;
* ``embodiment`` (optional: the dataset's ``meta/info.json`` key ``uvla_embodiment`` is used
  otherwise; if both are given they must agree);
* ``weight``: a positive number, or the rule ``n^alpha`` (``n`` = frames of the dataset,
  ``alpha`` from the file, 0.43 as in pi0) or ``n^0.5`` with an explicit exponent;
* ``loss``: ``action`` or ``vl``; ``stages``: which of ``t2a, cpt, sft, rl`` use it;
* ``instructions``: optional templates such as ``"please {task}"``;
* ``cameras``: optional map from the prompt's view names to the dataset's image keys, for a
  dataset recorded with other camera names (``{third_person: observation.images.front}``);
  views not in the map are read from ``observation.images.<view>``;
* ``episode_frames``: optional ``[start, stop]``, only the frames whose index inside their
  episode is in ``start <= i < stop`` (e.g. ``[0, 8]``, each episode's approach), so a phase of
  a task can be weighted by listing the same dataset twice under two names; normalisation stats
  still come from the whole dataset, so both entries un-normalise alike;
* ``create``: optional, how ``uvla data prepare`` makes the dataset if it is missing
  (``{env: uvla/TabletopPickPlace-v0}`` runs that env's expert, ``{generator: vl}`` or
  ``{generator: human_hands}`` runs a generator of this package).

Optional ``groups`` (e.g. ``manipulation: 0.74``) fix the share of each group exactly; the
weights then split a group's share among its datasets. Without groups the weights are
normalised over the whole file. A pool may not mix explicit numbers and ``n^alpha`` (their
units differ). Shares depend on frame counts, so they are known only when the mixture is
*opened*; the schema itself is checked without any data (every shipped YAML is, in a test).

The sampler is counter-based: draw ``n`` is a pure function of ``(seed, n)``. Draws come in
blocks of ``BLOCK`` whose dataset counts are the shares rounded by largest remainder, shuffled
per block, so proportions hold to ``1 / BLOCK`` within every block; inside a dataset frames
are visited as seeded per-epoch permutations. Resuming from a position therefore continues the
exact same sequence, and the position (an integer) is all a checkpoint has to store.
"""

from __future__ import annotations

import os
import re
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, StrictInt, field_validator, model_validator

from unified_vla.errors import ConfigError
from unified_vla.resources import shipped_dir

STAGES = ("t2a", "cpt", "sft", "rl")
Stage = Literal["t2a", "cpt", "sft", "rl"]
DEFAULT_ALPHA = 0.43  # pi0's n^alpha re-weighting of datasets by frame count
WEIGHT_RULE = re.compile(r"^n\^(alpha|\d+(\.\d+)?)$")
SHIPPED_MIXTURES_DIR = shipped_dir("data_mixtures")
BLOCK = 8192  # sampler block size: proportions are exact to 1 / BLOCK inside each block


class CreateSpec(BaseModel):
    """How ``uvla data prepare`` makes a missing dataset: a suite env's expert, or a generator."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    env: str | None = Field(default=None, pattern=r"^uvla/[A-Za-z0-9]+-v[0-9]+$")
    generator: Literal["human_hands", "vl"] | None = None

    @model_validator(mode="after")
    def _one_way(self) -> CreateSpec:
        if (self.env is None) == (self.generator is None):
            raise ConfigError("create", self.model_dump(), "give exactly one of env (a suite env id) or generator")
        return self


class DatasetEntry(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)

    path: str = Field(min_length=1, strict=True)
    name: str | None = Field(default=None, pattern=r"^[A-Za-z0-9_.\-]+$")
    embodiment: str | None = None
    loss: Literal["action", "vl"] = "action"
    weight: float | str
    group: str | None = None
    stages: tuple[Stage, ...] = Field(min_length=1)
    instructions: tuple[str, ...] = ()
    episode_frames: tuple[StrictInt, StrictInt] | None = None
    # prompt view -> the dataset's image key, for a dataset whose cameras are named otherwise
    # (e.g. {third_person: observation.images.front}); unmapped views read observation.images.<view>
    cameras: dict[str, str] | None = None
    create: CreateSpec | None = None

    @field_validator("weight", mode="before")
    @classmethod
    def _parse_weight(cls, weight):
        if isinstance(weight, bool):
            raise ConfigError("weight", weight, "a positive number or the rule 'n^alpha' / 'n^<exponent>'")
        if isinstance(weight, (int, float)):
            if not np.isfinite(weight) or weight <= 0:
                raise ConfigError("weight", weight, "an explicit weight must be a finite number > 0")
            return float(weight)
        if isinstance(weight, str) and WEIGHT_RULE.match(weight.replace(" ", "")):
            return weight.replace(" ", "")
        raise ConfigError("weight", weight, "a positive number or the rule 'n^alpha' / 'n^<exponent>' (n = frames)")

    @field_validator("embodiment")
    @classmethod
    def _known_embodiment(cls, name: str | None) -> str | None:
        if name is not None:
            from unified_vla.embodiment import embodiment_files
            from unified_vla.errors import unknown_name_error

            known = embodiment_files()
            if name not in known:
                error = unknown_name_error("embodiment", name, known)
                raise ConfigError("embodiment", name, error.allowed, suggestions=error.suggestions)
        return name

    @field_validator("cameras")
    @classmethod
    def _camera_map(cls, cameras: dict[str, str] | None) -> dict[str, str] | None:
        if cameras is None:
            return None
        from unified_vla.embodiment import check_view_name

        for view, key in cameras.items():
            check_view_name(view, f"cameras.{view}")
            if not isinstance(key, str) or not key.strip():
                raise ConfigError(f"cameras.{view}", key, "the dataset's image key, e.g. observation.images.front")
        keys = list(cameras.values())
        dupes = sorted({k for k in keys if keys.count(k) > 1})
        if dupes:
            raise ConfigError("cameras", dict(cameras), f"each dataset key may feed one view ({', '.join(dupes)} feeds several)")
        return dict(cameras)

    @field_validator("instructions")
    @classmethod
    def _templates(cls, templates: tuple[str, ...]) -> tuple[str, ...]:
        for i, template in enumerate(templates):
            if "{task}" not in template:
                raise ConfigError(f"instructions[{i}]", template, "a template must contain {task}")
        return templates

    @model_validator(mode="after")
    def _rules(self) -> DatasetEntry:
        if len(set(self.stages)) != len(self.stages):
            raise ConfigError("stages", list(self.stages), "each stage may appear once")
        if self.loss == "vl" and "t2a" in self.stages:
            raise ConfigError("stages", list(self.stages), "T2A sees no images: a 'vl' dataset cannot feed stage t2a")
        if self.loss == "vl" and self.instructions:
            raise ConfigError("instructions", list(self.instructions), "instruction templates apply to action datasets only")
        if self.episode_frames is not None:
            start, stop = self.episode_frames
            if start < 0 or stop <= start:
                raise ConfigError("episode_frames", list(self.episode_frames), "[start, stop] with 0 <= start < stop")
            if self.loss == "vl":
                raise ConfigError("episode_frames", list(self.episode_frames), "a window of episode frames applies to action datasets only")
        if self.loss == "vl" and self.cameras:
            raise ConfigError("cameras", self.cameras, "a camera map applies to action datasets only")
        if self.create is not None and (self.create.generator == "vl") != (self.loss == "vl"):
            raise ConfigError("create", self.create.model_dump(exclude_none=True),
                              f"a 'loss: {self.loss}' dataset cannot be made that way (generator vl makes VL data only)")
        return self

    @property
    def display_name(self) -> str:
        return self.name or Path(self.path).name

    @property
    def is_rule(self) -> bool:
        return isinstance(self.weight, str)

    def raw_weight(self, frames: int, alpha: float) -> float:
        if not self.is_rule:
            return float(self.weight)
        exponent = self.weight.split("^", 1)[1]
        return float(frames) ** (alpha if exponent == "alpha" else float(exponent))


class MixtureSpec(BaseModel):
    """A mixture YAML, validated (no data needed)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    name: str = Field(pattern=r"^[a-z0-9][a-z0-9_\-]*$", strict=True)
    description: str = ""
    alpha: float = Field(default=DEFAULT_ALPHA, gt=0, le=1)
    groups: dict[str, float] | None = None
    datasets: tuple[DatasetEntry, ...] = Field(min_length=1)

    @model_validator(mode="after")
    def _rules(self) -> MixtureSpec:
        names = [d.display_name for d in self.datasets]
        dupes = sorted({n for n in names if names.count(n) > 1})
        if dupes:
            raise ConfigError("datasets", dupes, "dataset names must be unique (set 'name' on one of them)")
        if self.groups is not None:
            for group, share in self.groups.items():
                if not (np.isfinite(share) and share > 0):
                    raise ConfigError(f"groups.{group}", share, "a group share must be a number > 0")
            total = sum(self.groups.values())
            if abs(total - 1.0) > 1e-6:
                raise ConfigError("groups", dict(self.groups), f"group shares must sum to 1 (they sum to {total:g})")
            for i, entry in enumerate(self.datasets):
                if entry.group not in self.groups:
                    raise ConfigError(f"datasets[{i}].group", entry.group, f"allowed groups: {', '.join(self.groups)}")
            empty = [g for g in self.groups if not any(d.group == g for d in self.datasets)]
            if empty:
                raise ConfigError("groups", empty, "every group needs at least one dataset")
        else:
            for i, entry in enumerate(self.datasets):
                if entry.group is not None:
                    raise ConfigError(f"datasets[{i}].group", entry.group, "declare the groups and their shares under 'groups'")
        for group in self.pools():
            members = [i for i, d in enumerate(self.datasets) if d.group == group]
            kinds = {self.datasets[i].is_rule for i in members}
            if len(kinds) > 1:
                i = next(i for i in members if self.datasets[i].is_rule != self.datasets[members[0]].is_rule)
                raise ConfigError(
                    f"datasets[{i}].weight", self.datasets[i].weight,
                    "one pool (a group, or the whole file) may not mix explicit weights with n^alpha rules",
                )
        return self

    def pools(self) -> list[str | None]:
        return list(self.groups) if self.groups is not None else [None]

    @property
    def stages(self) -> tuple[str, ...]:
        return tuple(s for s in STAGES if any(s in d.stages for d in self.datasets))

    def shares(self, frames: Sequence[int | None]) -> np.ndarray:
        """Effective probability of each dataset given its frame count, summing to 1.

        A dataset whose count is ``None`` is left out (a stage that does not use it): its
        share is 0 and the groups still present are renormalised among themselves.
        """
        used = np.array([n is not None for n in frames])
        raw = np.array([d.raw_weight(n, self.alpha) if n is not None else 0.0
                        for d, n in zip(self.datasets, frames, strict=True)])
        shares = np.zeros(len(self.datasets))
        for group in self.pools():
            members = np.array([d.group == group for d in self.datasets]) & used
            if members.any():
                group_share = 1.0 if group is None else self.groups[group]
                shares[members] = group_share * raw[members] / raw[members].sum()
        return shares / shares.sum()


def resolve_mixture_path(name_or_path: str | os.PathLike) -> Path:
    """A mixture by path, or by name in the shipped ``data_mixtures/``."""
    text = str(name_or_path)
    path = Path(text)
    if path.is_file():
        return path
    if not path.is_absolute() and path.parent == Path("data_mixtures") and (SHIPPED_MIXTURES_DIR / path.name).is_file():
        return SHIPPED_MIXTURES_DIR / path.name  # the stage configs' relative name, run outside a checkout
    shipped = SHIPPED_MIXTURES_DIR / f"{text}.yaml"
    if not text.endswith((".yaml", ".yml")) and shipped.is_file():
        return shipped
    from unified_vla.errors import unknown_name_error

    known = sorted(p.stem for p in SHIPPED_MIXTURES_DIR.glob("*.yaml"))
    if text.endswith((".yaml", ".yml")) or os.sep in text:
        raise ConfigError("mixture", text, f"no such file; shipped mixtures: {', '.join(known)}")
    raise unknown_name_error("mixture", text, known)


def load_mixture(name_or_path: str | os.PathLike) -> tuple[MixtureSpec, str]:
    """Parse and validate a mixture YAML; returns the spec and its source (the file path)."""
    from unified_vla.yaml_files import load_yaml_model

    path = resolve_mixture_path(name_or_path)
    return load_yaml_model(path, MixtureSpec, "a mixture file"), str(path)


# --------------------------------------------------------------------------------------------
# The sampler
# --------------------------------------------------------------------------------------------


def block_counts(shares: np.ndarray, block: int = BLOCK) -> np.ndarray:
    """Per-dataset draws in one block: ``shares * block`` rounded by largest remainder."""
    exact = np.asarray(shares, dtype=np.float64) * block
    counts = np.floor(exact).astype(np.int64)
    remainder = block - counts.sum()
    order = np.argsort(-(exact - counts), kind="stable")
    counts[order[:remainder]] += 1
    return counts


@dataclass
class MixtureSampler:
    """Yields ``(dataset_index, frame_index, draw)`` forever, a pure function of ``(seed, draw)``.

    ``rank`` / ``world_size`` split the one global sequence across data-parallel processes
    (rank ``r`` takes draws ``r, r + W, r + 2W, ...``). ``position`` is the next global draw.
    """

    shares: np.ndarray
    sizes: Sequence[int]
    seed: int = 0
    position: int = 0
    rank: int = 0
    world_size: int = 1
    block: int = BLOCK

    def __post_init__(self) -> None:
        self.shares = np.asarray(self.shares, dtype=np.float64)
        if len(self.shares) != len(self.sizes) or not np.isclose(self.shares.sum(), 1.0):
            raise ConfigError("shares", self.shares.tolist(), "one share per dataset, summing to 1")
        if any(int(n) < 1 for n in self.sizes):
            raise ConfigError("sizes", list(self.sizes), "every dataset needs at least one frame")
        if not 0 <= self.rank < self.world_size:
            raise ConfigError("rank", self.rank, f"must be in [0, world_size = {self.world_size})")
        self.counts = block_counts(self.shares, self.block)
        starved = [i for i, (p, n) in enumerate(zip(self.shares, self.counts, strict=True)) if p > 0 and n == 0]
        if starved:
            raise ConfigError("shares", [float(self.shares[i]) for i in starved],
                              f"below 1/{self.block}: such a dataset would never be drawn; raise its weight or drop it")

    # ---- pure functions of the draw -------------------------------------------------------
    def _block_assignment(self, block_index: int) -> np.ndarray:
        labels = np.repeat(np.arange(len(self.counts)), self.counts)  # [block]
        return np.random.default_rng([self.seed, block_index, 1]).permutation(labels)

    def _epoch_order(self, dataset: int, epoch: int) -> np.ndarray:
        return np.random.default_rng([self.seed, dataset, epoch, 2]).permutation(int(self.sizes[dataset]))

    def draws(self, start: int) -> Iterator[tuple[int, int, int]]:
        """Every global draw from ``start`` on (all ranks), as ``(dataset, frame, draw)``."""
        block_index, offset = divmod(start, self.block)
        assignment = self._block_assignment(block_index)
        # How many times each dataset was drawn before `start`: whole blocks, then this block's prefix.
        seen = self.counts * block_index + np.bincount(assignment[:offset], minlength=len(self.counts))
        orders: dict[tuple[int, int], np.ndarray] = {}
        draw = start
        while True:
            dataset = int(assignment[offset])
            epoch, within = divmod(int(seen[dataset]), int(self.sizes[dataset]))
            key = (dataset, epoch)
            if key not in orders:
                orders = {k: v for k, v in orders.items() if k[0] != dataset}  # keep one epoch per dataset
                orders[key] = self._epoch_order(dataset, epoch)
            yield dataset, int(orders[key][within]), draw
            seen[dataset] += 1
            draw += 1
            offset += 1
            if offset == self.block:
                block_index, offset = block_index + 1, 0
                assignment = self._block_assignment(block_index)

    def __iter__(self) -> Iterator[tuple[int, int, int]]:
        """This rank's draws from ``position`` on; advances ``position`` as it goes."""
        first = self.position + (self.rank - self.position) % self.world_size
        for dataset, frame, draw in self.draws(first):
            if (draw - self.rank) % self.world_size:
                continue
            self.position = draw + 1
            yield dataset, frame, draw

    def take(self, n: int) -> list[tuple[int, int, int]]:
        iterator = iter(self)
        return [next(iterator) for _ in range(n)]

    def state_dict(self) -> dict:
        return {"seed": int(self.seed), "position": int(self.position), "shares": self.shares.tolist(),
                "sizes": [int(n) for n in self.sizes]}

    def load_state_dict(self, state: dict) -> None:
        if list(state["sizes"]) != [int(n) for n in self.sizes] or not np.allclose(state["shares"], self.shares):
            raise ConfigError("sampler state", {"sizes": state["sizes"]},
                              f"was saved for another mixture (sizes {list(self.sizes)} now); resume with the same data")
        self.seed, self.position = int(state["seed"]), int(state["position"])
