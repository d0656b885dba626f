"""The unified action space: packing, masks and the two normalisers."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from unified_vla.action_space import (
    DEFAULT_ACTION_DIM,
    DEFAULT_HORIZON,
    ChannelStats,
    QuantileNormalizer,
    ZScoreNormalizer,
    action_mask,
    make_normalizer,
    pack_actions,
    pack_state,
    unpack_actions,
    unpack_state,
)
from unified_vla.embodiment import list_embodiments
from unified_vla.errors import ConfigError

EMBODIMENTS = list_embodiments()
finite = st.floats(-1e3, 1e3, allow_nan=False, allow_infinity=False, width=32)


@pytest.mark.parametrize("body", EMBODIMENTS, ids=lambda b: b.name)
@pytest.mark.parametrize("horizon", [DEFAULT_HORIZON, 50])
def test_mask_for_every_embodiment_and_every_task_length(body, horizon):
    c = body.num_action_channels
    for steps in range(1, horizon + 1):
        mask = action_mask(c, steps, horizon)
        assert mask.shape == (horizon, DEFAULT_ACTION_DIM) and mask.dtype == bool
        rows, cols = np.nonzero(mask)
        assert mask.sum() == c * steps
        assert rows.max() == steps - 1 and cols.max() == c - 1
        # mask[h, k] == 1 iff k < c and h < H_task, checked cell by cell
        h, k = np.meshgrid(np.arange(horizon), np.arange(DEFAULT_ACTION_DIM), indexing="ij")
        np.testing.assert_array_equal(mask, (k < c) & (h < steps))


@st.composite
def native_chunks(draw):
    body = draw(st.sampled_from(EMBODIMENTS))
    steps = draw(st.integers(1, DEFAULT_HORIZON))
    chunk = draw(arrays(np.float32, (steps, body.num_action_channels), elements=finite))
    return body, chunk


@given(native_chunks())
def test_pack_unpack_round_trip_is_exact(case):
    body, chunk = case
    steps, c = chunk.shape
    actions, mask = pack_actions(chunk)
    assert actions.shape == (DEFAULT_HORIZON, DEFAULT_ACTION_DIM) and actions.dtype == np.float32
    np.testing.assert_array_equal(mask, action_mask(c, steps))
    assert np.all(actions[~mask] == 0.0), "padding must be exactly zero"
    np.testing.assert_array_equal(unpack_actions(actions, c, steps), chunk)


def test_short_chunk_is_masked_not_repeated():
    chunk = np.arange(9, dtype=np.float32).reshape(3, 3) + 1.0  # 3 steps of a navigation chunk
    actions, mask = pack_actions(chunk)
    assert mask[:3, :3].all() and not mask[3:].any() and not mask[:, 3:].any()
    assert np.all(actions[3:] == 0.0), "steps past the chunk must not repeat the last action"


def test_unpack_works_on_batched_torch_tensors():
    import torch
    batch = torch.randn(5, DEFAULT_HORIZON, DEFAULT_ACTION_DIM)
    native = unpack_actions(batch, channels=7, steps=4)
    assert native.shape == (5, 4, 7)
    assert torch.equal(native, batch[:, :4, :7])


@given(arrays(np.float32, st.integers(1, DEFAULT_ACTION_DIM), elements=finite))
def test_state_round_trip(state):
    packed, mask = pack_state(state)
    assert packed.shape == (DEFAULT_ACTION_DIM,) and mask.sum() == state.shape[0]
    assert np.all(packed[~mask] == 0.0)
    np.testing.assert_array_equal(unpack_state(packed, state.shape[0]), state)


@pytest.mark.parametrize(
    ("shape", "field"),
    [((4, DEFAULT_ACTION_DIM + 1), "channels"), ((DEFAULT_HORIZON + 1, 3), "steps"), ((5,), "native.shape")],
)
def test_pack_rejects_what_does_not_fit(shape, field):
    with pytest.raises(ConfigError) as err:
        pack_actions(np.zeros(shape))
    assert err.value.field == field


def test_pack_rejects_non_finite():
    chunk = np.zeros((2, 3))
    chunk[1, 2] = np.nan
    with pytest.raises(ConfigError, match="finite"):
        pack_actions(chunk)


# ---- statistics and normalisers ------------------------------------------------------------

datasets = st.integers(2, 6).flatmap(
    lambda c: arrays(np.float64, st.tuples(st.integers(2, 200), st.just(c)),
                     elements=st.floats(-1e4, 1e4, allow_nan=False, allow_infinity=False))
)


@given(datasets)
def test_stats_equal_numpy(values):
    stats = ChannelStats.from_array(values)
    np.testing.assert_array_equal(stats.mean, values.mean(axis=0))
    np.testing.assert_array_equal(stats.std, values.std(axis=0))
    np.testing.assert_array_equal(stats.q01, np.quantile(values, 0.01, axis=0))
    np.testing.assert_array_equal(stats.q99, np.quantile(values, 0.99, axis=0))
    np.testing.assert_array_equal(stats.min, values.min(axis=0))
    np.testing.assert_array_equal(stats.max, values.max(axis=0))
    assert stats.count == values.shape[0]
    again = ChannelStats.from_dict(stats.to_dict())
    np.testing.assert_array_equal(again.q99, stats.q99)


def _tolerance(stats: ChannelStats) -> float:
    return 1e-9 * (1.0 + float(np.max(np.abs(np.concatenate([stats.q01, stats.q99, stats.mean, stats.std])))))


@given(datasets)
def test_quantile_normalizer_matches_formula_and_inverts_unclipped(values):
    stats = ChannelStats.from_array(values)
    norm = QuantileNormalizer(stats)
    out = norm.normalize(values)
    assert np.all(np.isfinite(out)) and np.all(np.abs(out) <= 1.0)
    live = ~norm.degenerate
    expected = np.clip(2 * (values - stats.q01) / (stats.q99 - stats.q01 + (~live)) - 1, -1, 1)
    np.testing.assert_allclose(out[:, live], expected[:, live], rtol=1e-9, atol=1e-9)
    unclipped = np.abs(out) < 1.0
    back = norm.unnormalize(out)
    np.testing.assert_allclose(back[unclipped], values[unclipped], rtol=1e-9, atol=_tolerance(stats))


@given(datasets)
def test_zscore_normalizer_inverts_exactly(values):
    stats = ChannelStats.from_array(values)
    norm = ZScoreNormalizer(stats)
    out = norm.normalize(values)
    assert np.all(np.isfinite(out))
    np.testing.assert_allclose(norm.unnormalize(out), values, rtol=1e-9, atol=_tolerance(stats))


@pytest.mark.parametrize("mode", ["quantile", "zscore"])
def test_degenerate_channel_gives_zero_not_nan(mode):
    values = np.stack([np.linspace(-1, 1, 50), np.full(50, 0.7)], axis=1)  # channel 1 is constant
    norm = make_normalizer(mode, ChannelStats.from_array(values))
    assert norm.degenerate.tolist() == [False, True]
    out = norm.normalize(values)
    assert np.all(np.isfinite(out))
    np.testing.assert_allclose(out[:, 1], 0.0, atol=1e-12)
    # a policy that outputs 0 on the constant channel reproduces the constant
    np.testing.assert_allclose(norm.unnormalize(np.zeros((1, 2)))[0, 1], 0.7, rtol=1e-12)
    np.testing.assert_allclose(norm.unnormalize(out)[:, 1], values[:, 1], atol=1e-12)


def test_quantile_clips_outliers():
    values = np.concatenate([np.linspace(0, 1, 1000), [50.0]])[:, None]
    out = QuantileNormalizer(ChannelStats.from_array(values)).normalize(np.array([[50.0], [-50.0]]))
    np.testing.assert_array_equal(out, [[1.0], [-1.0]])


def test_normalizer_errors_name_the_field():
    stats = ChannelStats.from_array(np.random.default_rng(0).normal(size=(10, 3)))
    with pytest.raises(ConfigError) as err:
        make_normalizer("minmax", stats)
    assert err.value.field == "normalization" and "quantile" in str(err.value)
    with pytest.raises(ConfigError) as err:
        make_normalizer("zscore", stats).normalize(np.zeros((2, 4)))
    assert err.value.field == "channels" and err.value.value == 4
    with pytest.raises(ConfigError) as err:
        ChannelStats.from_dict({"mean": [0.0]})
    assert "std" in str(err.value)
