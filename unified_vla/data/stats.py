"""Per-dataset statistics: computed exactly from the raw arrays, never merged across datasets.

LeRobot's own ``meta/stats.json`` holds histogram-approximated quantiles aggregated over
episodes by weighted means; those are fine for a dashboard but are not the numbers a
normaliser should use. We therefore recompute every statistic here from the full ``action``
and ``observation.state`` columns with ``ChannelStats.from_array`` (numpy's mean, population
std and linear quantiles). Each dataset keeps its own stats; a mixture carries a dict of them,
keyed by dataset name, and that dict is what a checkpoint stores for un-normalising at
inference.

Each record also keeps the dataset's control frequency (``fps``, from its ``meta/info.json``):
the data pipeline states it in every prompt it renders (``The control frequency is {fps} Hz``),
so the policy, which un-normalises with a dataset's stats, renders the same sentence from the
same record (``Policy.from_stats``). Records written before the field existed read as ``None``
(the embodiment's default rate).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from unified_vla.action_space import ChannelStats, Normalizer, make_normalizer
from unified_vla.errors import ConfigError

STATS_FORMAT = "uvla-dataset-stats-v1"


@dataclass(frozen=True)
class DatasetStats:
    """Everything needed to (un)normalise one dataset's actions and state."""

    dataset: str
    embodiment: str
    action: ChannelStats
    state: ChannelStats | None
    frames: int
    episodes: int
    fps: float | None = None  # the dataset's recorded control frequency (its prompts' FPS)

    @classmethod
    def from_arrays(
        cls, dataset: str, embodiment: str, actions: np.ndarray, states: np.ndarray | None, episodes: int,
        fps: float | None = None,
    ) -> DatasetStats:
        """Stats over every frame's native action ``[N, c]`` and state ``[N, c_s]``; a NaN/inf value is
        refused naming the dataset, column, frames and channels (its stats and every chunk would be NaN)."""
        _refuse_non_finite(dataset, "action", actions)
        if states is not None:
            _refuse_non_finite(dataset, "observation.state", states)
        return cls(
            dataset=dataset,
            embodiment=embodiment,
            action=ChannelStats.from_array(actions),
            state=None if states is None else ChannelStats.from_array(states),
            frames=int(np.asarray(actions).shape[0]),
            episodes=int(episodes),
            fps=None if fps is None else float(fps),
        )

    def action_normalizer(self, mode: str) -> Normalizer:
        return make_normalizer(mode, self.action)

    def state_normalizer(self, mode: str) -> Normalizer | None:
        return None if self.state is None else make_normalizer(mode, self.state)

    def to_dict(self) -> dict:
        return {
            "format": STATS_FORMAT,
            "dataset": self.dataset,
            "embodiment": self.embodiment,
            "frames": self.frames,
            "episodes": self.episodes,
            "fps": self.fps,
            "action": self.action.to_dict(),
            "state": None if self.state is None else self.state.to_dict(),
        }

    @classmethod
    def from_dict(cls, data: dict) -> DatasetStats:
        if not isinstance(data, dict) or data.get("format") != STATS_FORMAT:
            found = data.get("format") if isinstance(data, dict) else type(data).__name__
            raise ConfigError("format", found, f"expected dataset stats of format '{STATS_FORMAT}'")
        return cls(
            dataset=str(data["dataset"]),
            embodiment=str(data["embodiment"]),
            action=ChannelStats.from_dict(data["action"]),
            state=None if data.get("state") is None else ChannelStats.from_dict(data["state"]),
            frames=int(data["frames"]),
            episodes=int(data["episodes"]),
            fps=None if data.get("fps") is None else float(data["fps"]),
        )


def _refuse_non_finite(dataset: str, column: str, values: np.ndarray) -> None:
    values = np.asarray(values, dtype=np.float64)
    bad = ~np.isfinite(values)
    if not bad.any():
        return
    bad = bad.reshape(len(values), -1)
    frames, channels = np.flatnonzero(bad.any(axis=1)), np.flatnonzero(bad.any(axis=0))
    shown = ", ".join(map(str, frames[:5])) + (", ..." if len(frames) > 5 else "")
    raise ConfigError("dataset", dataset, f"its {column} column holds {int(bad.sum())} NaN/inf values "
                      f"({len(frames)} frames: {shown}; channels {channels.tolist()}): its stats and "
                      "normalised chunks would be NaN; fix or drop those frames")


def unnormalize_chunk(actions: np.ndarray, stats: DatasetStats, mode: str, steps: int | None = None) -> np.ndarray:
    """A normalised ``[H, K]`` chunk -> native ``[steps, c]`` actions of that dataset's embodiment."""
    from unified_vla.action_space import unpack_actions

    native = unpack_actions(np.asarray(actions), stats.action.channels, steps)  # [steps, c]
    return stats.action_normalizer(mode).unnormalize(native)
