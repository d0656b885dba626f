"""The unified action space: every embodiment's motion as one masked ``[H, K]`` tensor.

A WidowX (7 channels), a bimanual arm (14) and a navigation waypoint (3) all become
``actions: float32[H, K]`` plus ``action_mask: bool[H, K]`` with ``mask[h, k] = 1`` iff
``k < c`` (the embodiment's channel count) and ``h < H_task`` (this sample's chunk length).
Active channels are the leading ``c``; everything else is exactly zero, so one network output
serves all bodies and the mask keeps padding out of the loss.

Normalisation is per dataset and per channel and happens on the *native* ``[..., c]`` arrays
before packing. Two normalisers, matching the two presets:

* quantile (Qwen-VLA, pi0.5): ``2 (a - q01) / (q99 - q01) - 1`` clipped to ``[-1, 1]``;
* z-score (pi0): ``(a - mean) / std``.

Both inverses are exact (to float rounding) on values that were not clipped.

Degenerate channels: a channel that never moves in a dataset (``q99 == q01`` or ``std == 0``,
e.g. a gripper that is never used) has no scale to divide by. Instead of producing NaN/inf we
*centre without scaling*: quantile maps ``a -> clip(a - (q01 + q99) / 2, -1, 1)`` and z-score maps
``a -> a - mean``. The constant training value therefore normalises to exactly 0 and the inverse
is still exact, so a policy that later outputs 0 on that channel reproduces the constant.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from unified_vla.errors import ConfigError

DEFAULT_HORIZON = 16  # H: the Qwen-VLA chunk length
DEFAULT_ACTION_DIM = 32  # K: wide enough for two human hands (6 + 10) x 2

# A channel whose spread is below this is treated as constant (see the module docstring).
DEGENERATE_EPS = 1e-8

NormalizationMode = Literal["quantile", "zscore"]


# --------------------------------------------------------------------------------------------
# Packing
# --------------------------------------------------------------------------------------------


def action_mask(
    channels: int,
    steps: int,
    horizon: int = DEFAULT_HORIZON,
    action_dim: int = DEFAULT_ACTION_DIM,
) -> np.ndarray:
    """``bool[H, K]`` with ones exactly on the leading ``steps`` rows and ``channels`` columns."""
    _check_fits(channels, steps, horizon, action_dim)
    mask = np.zeros((horizon, action_dim), dtype=bool)  # [H, K]
    mask[:steps, :channels] = True
    return mask


def pack_actions(
    native: np.ndarray,
    horizon: int = DEFAULT_HORIZON,
    action_dim: int = DEFAULT_ACTION_DIM,
) -> tuple[np.ndarray, np.ndarray]:
    """Native chunk ``[H_task, c]`` -> (``actions float32[H, K]``, ``action_mask bool[H, K]``).

    ``H_task`` may be shorter than ``H`` (a short task chunk, or the end of an episode): the
    missing steps are zero and masked out, never filled by repeating the last action.
    """
    native = np.asarray(native)
    if native.ndim != 2:
        raise ConfigError("native.shape", native.shape, "expected a 2-D [H_task, c] action chunk")
    if not np.all(np.isfinite(native)):
        raise ConfigError("native", "non-finite values", "action chunks must be finite (no NaN/inf)")
    steps, channels = native.shape
    mask = action_mask(channels, steps, horizon, action_dim)
    actions = np.zeros((horizon, action_dim), dtype=np.float32)  # [H, K]
    actions[:steps, :channels] = native
    return actions, mask


def unpack_actions(actions, channels: int, steps: int | None = None):
    """``[..., H, K]`` -> native ``[..., steps, channels]`` (numpy or torch; a view, no copy).

    ``steps`` defaults to the full horizon ``H``: a policy may predict further ahead than the
    dataset's chunk, and the caller decides how many steps to execute.
    """
    horizon, action_dim = actions.shape[-2], actions.shape[-1]
    steps = horizon if steps is None else steps
    _check_fits(channels, steps, horizon, action_dim)
    return actions[..., :steps, :channels]


def pack_state(native: np.ndarray, state_dim: int = DEFAULT_ACTION_DIM) -> tuple[np.ndarray, np.ndarray]:
    """Native proprio ``[c_s]`` -> (``state float32[K]``, ``state_mask bool[K]``), leading channels."""
    native = np.asarray(native)
    if native.ndim != 1:
        raise ConfigError("state.shape", native.shape, "expected a 1-D [c_s] proprio vector")
    if native.shape[0] > state_dim:
        raise ConfigError(
            "state channels", native.shape[0], f"at most state_dim = {state_dim} channels fit"
        )
    state = np.zeros(state_dim, dtype=np.float32)  # [K]
    state[: native.shape[0]] = native
    mask = np.zeros(state_dim, dtype=bool)
    mask[: native.shape[0]] = True
    return state, mask


def unpack_state(state, channels: int):
    """``[..., K]`` -> native ``[..., channels]``."""
    if channels > state.shape[-1]:
        raise ConfigError("state channels", channels, f"at most {state.shape[-1]} channels are packed")
    return state[..., :channels]


def _check_fits(channels: int, steps: int, horizon: int, action_dim: int) -> None:
    if horizon < 1:
        raise ConfigError("horizon", horizon, "H must be >= 1")
    if action_dim < 1:
        raise ConfigError("action_dim", action_dim, "K must be >= 1")
    if not 1 <= channels <= action_dim:
        raise ConfigError("channels", channels, f"an embodiment needs 1 <= c <= K = {action_dim} channels")
    if not 1 <= steps <= horizon:
        raise ConfigError("steps", steps, f"a chunk needs 1 <= H_task <= H = {horizon} steps")


# --------------------------------------------------------------------------------------------
# Statistics and normalisation
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class ChannelStats:
    """Per-channel statistics of one dataset's native arrays (all ``float64[c]``)."""

    mean: np.ndarray
    std: np.ndarray
    q01: np.ndarray
    q99: np.ndarray
    min: np.ndarray
    max: np.ndarray
    count: int

    @classmethod
    def from_array(cls, values: np.ndarray) -> ChannelStats:
        """Statistics over all rows of ``[N, c]`` (population std, numpy's linear quantiles)."""
        values = np.asarray(values, dtype=np.float64)
        if values.ndim != 2 or values.shape[0] == 0:
            raise ConfigError("values.shape", values.shape, "expected a non-empty [N, c] array")
        return cls(
            mean=values.mean(axis=0),
            std=values.std(axis=0),
            q01=np.quantile(values, 0.01, axis=0),
            q99=np.quantile(values, 0.99, axis=0),
            min=values.min(axis=0),
            max=values.max(axis=0),
            count=int(values.shape[0]),
        )

    @property
    def channels(self) -> int:
        return int(self.mean.shape[0])

    def to_dict(self) -> dict:
        """JSON-ready form (lists of floats), stored inside datasets and checkpoints."""
        out = {k: getattr(self, k).tolist() for k in ("mean", "std", "q01", "q99", "min", "max")}
        out["count"] = self.count
        return out

    @classmethod
    def from_dict(cls, data: dict) -> ChannelStats:
        try:
            arrays = {k: np.asarray(data[k], dtype=np.float64) for k in ("mean", "std", "q01", "q99", "min", "max")}
            count = int(data["count"])
        except KeyError as missing:
            raise ConfigError(str(missing.args[0]), "<missing>", "channel stats need mean, std, q01, q99, min, max, count") from None
        widths = {k: v.shape for k, v in arrays.items()}
        if len({shape for shape in widths.values()}) != 1 or len(next(iter(widths.values()))) != 1:
            raise ConfigError("stats shapes", widths, "every statistic must be a 1-D array of the same width")
        return cls(count=count, **arrays)


class Normalizer:
    """Per-channel affine normaliser over native ``[..., c]`` arrays (numpy float in, float out)."""

    mode: NormalizationMode

    def __init__(self, stats: ChannelStats) -> None:
        self.stats = stats

    def normalize(self, values: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def unnormalize(self, values: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def _check_width(self, values: np.ndarray) -> np.ndarray:
        values = np.asarray(values, dtype=np.float64)
        if values.shape[-1] != self.stats.channels:
            raise ConfigError(
                "channels", values.shape[-1], f"these stats describe {self.stats.channels} channels"
            )
        return values


class QuantileNormalizer(Normalizer):
    """``2 (a - q01) / (q99 - q01) - 1`` clipped to ``[-1, 1]``; degenerate channels centred only."""

    mode = "quantile"

    def __init__(self, stats: ChannelStats) -> None:
        super().__init__(stats)
        spread = stats.q99 - stats.q01
        self.degenerate = spread <= DEGENERATE_EPS  # [c] bool
        # For a degenerate channel use scale 1 around the centre, so a -> a - centre.
        self._half_range = np.where(self.degenerate, 1.0, spread / 2.0)
        self._centre = np.where(self.degenerate, (stats.q01 + stats.q99) / 2.0, stats.q01 + spread / 2.0)

    def normalize(self, values: np.ndarray) -> np.ndarray:
        values = self._check_width(values)
        return np.clip((values - self._centre) / self._half_range, -1.0, 1.0)

    def unnormalize(self, values: np.ndarray) -> np.ndarray:
        values = self._check_width(values)
        return values * self._half_range + self._centre


class ZScoreNormalizer(Normalizer):
    """``(a - mean) / std``; degenerate (std == 0) channels centred only."""

    mode = "zscore"

    def __init__(self, stats: ChannelStats) -> None:
        super().__init__(stats)
        self.degenerate = stats.std <= DEGENERATE_EPS  # [c] bool
        self._scale = np.where(self.degenerate, 1.0, stats.std)

    def normalize(self, values: np.ndarray) -> np.ndarray:
        values = self._check_width(values)
        return (values - self.stats.mean) / self._scale

    def unnormalize(self, values: np.ndarray) -> np.ndarray:
        values = self._check_width(values)
        return values * self._scale + self.stats.mean


NORMALIZERS: dict[str, type[Normalizer]] = {"quantile": QuantileNormalizer, "zscore": ZScoreNormalizer}


def make_normalizer(mode: str, stats: ChannelStats) -> Normalizer:
    """The normaliser a preset names (``quantile`` or ``zscore``) over one dataset's stats."""
    try:
        return NORMALIZERS[mode](stats)
    except KeyError:
        raise ConfigError("normalization", mode, f"allowed: {', '.join(NORMALIZERS)}") from None
