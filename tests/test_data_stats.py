"""Per-dataset statistics equal numpy on the raw arrays; normalisation round trips; never merged."""

from __future__ import annotations

import numpy as np
import pytest

from unified_vla.action_space import unpack_actions
from unified_vla.data.fake import fake_episodes, write_fake_dataset
from unified_vla.data.stats import DatasetStats, unnormalize_chunk
from unified_vla.errors import ConfigError

LENGTHS = [5, 7, 9]


@pytest.fixture(scope="module")
def franka_root(tmp_path_factory):
    return write_fake_dataset(tmp_path_factory.mktemp("stats") / "franka", "franka", LENGTHS, image_size=8, noise=3.0, seed=4)


def raw_arrays():
    """What the fake writer stored, as float32 (the dataset's dtype)."""
    episodes = list(fake_episodes("franka", LENGTHS, image_size=8, seed=4, noise=3.0))
    actions = np.concatenate([e["action"] for e in episodes]).astype(np.float32).astype(np.float64)
    states = np.concatenate([e["state"] for e in episodes]).astype(np.float32).astype(np.float64)
    return actions, states


@pytest.mark.parametrize("mode", ["quantile", "zscore"])
def test_stats_equal_numpy_on_raw_arrays(franka_root, mode):
    from unified_vla.data.dataset import LeRobotSource

    source = LeRobotSource(franka_root, normalization=mode, with_images=False)
    actions, states = raw_arrays()
    assert actions.shape == (sum(LENGTHS), 8)
    for stats, raw in ((source.stats.action, actions), (source.stats.state, states)):
        np.testing.assert_array_equal(stats.q01, np.quantile(raw, 0.01, axis=0))
        np.testing.assert_array_equal(stats.q99, np.quantile(raw, 0.99, axis=0))
        np.testing.assert_allclose(stats.mean, raw.mean(axis=0), rtol=1e-12)
        np.testing.assert_allclose(stats.std, raw.std(axis=0), rtol=1e-12)
        np.testing.assert_array_equal(stats.min, raw.min(axis=0))
        np.testing.assert_array_equal(stats.max, raw.max(axis=0))
    assert source.stats.frames == sum(LENGTHS) and source.stats.episodes == len(LENGTHS)


@pytest.mark.parametrize("mode", ["quantile", "zscore"])
def test_normalised_sample_round_trips_to_native_on_unclipped_values(franka_root, mode):
    from unified_vla.data.dataset import LeRobotSource

    source = LeRobotSource(franka_root, normalization=mode, with_images=False)
    actions, _ = raw_arrays()
    start = LENGTHS[0]  # frame 0 of episode 1: the chunk is that episode's first 7 frames
    sample = source.sample(start)
    steps = LENGTHS[1]
    native = unnormalize_chunk(sample["actions"], source.stats, mode, steps)  # [7, 8]
    expected = actions[start:start + steps]
    unclipped = (expected >= source.stats.action.q01) & (expected <= source.stats.action.q99) if mode == "quantile" \
        else np.ones_like(expected, bool)
    assert unclipped.sum() > 20  # the check covers most entries
    span = source.stats.action.max - source.stats.action.min
    # float32 storage of the normalised value is the only rounding: relative 1e-7 of the span
    np.testing.assert_allclose(native[unclipped], expected[unclipped], rtol=0, atol=float(span.max()) * 2e-7)
    if mode == "quantile":
        normalised = unpack_actions(sample["actions"], 8, steps)
        assert np.all(np.abs(normalised) <= 1.0)
        assert np.all(np.isclose(np.abs(normalised[~unclipped]), 1.0))


def test_stats_are_per_dataset_never_merged(tmp_path):
    from unified_vla.data.dataset import LeRobotSource

    small = write_fake_dataset(tmp_path / "a", "ground_robot", [4, 4], image_size=8, noise=0.5, seed=1)
    large = write_fake_dataset(tmp_path / "b", "ground_robot", [4, 4, 4, 4, 4, 4], image_size=8, noise=0.5, seed=2)
    a = LeRobotSource(small, with_images=False)
    b = LeRobotSource(large, with_images=False)
    assert not np.allclose(a.stats.action.q99, b.stats.action.q99)  # different data, different stats
    # Each dataset's frames normalise into [-1, 1] with its *own* stats: their own extremes hit +-1.
    last_a = a.sample(len(a) - 1)["actions"][0, :3]
    last_b = b.sample(len(b) - 1)["actions"][0, :3]
    np.testing.assert_allclose(last_a, 1.0, atol=0.2)
    np.testing.assert_allclose(last_b, 1.0, atol=0.2)


def test_a_mixture_keeps_each_datasets_stats_never_merged(tmp_path):
    """At mixture level too: the checkpoint's stats dict holds each dataset's own numpy stats, not the
    pooled ones, and every drawn sample is normalised with its own dataset's quantiles (worked here)."""
    from unified_vla.data.loader import MixtureDataset, open_mixture

    lengths = {"a": [4, 4], "b": [4, 4, 4, 4, 4, 4]}
    raw = {}
    for name, seed in (("a", 1), ("b", 2)):
        write_fake_dataset(tmp_path / name, "ground_robot", lengths[name], image_size=8, noise=0.5, seed=seed)
        episodes = fake_episodes("ground_robot", lengths[name], image_size=8, seed=seed, noise=0.5)
        raw[name] = np.concatenate([e["action"] for e in episodes]).astype(np.float32).astype(np.float64)
    (tmp_path / "m.yaml").write_text("name: m\ndatasets:\n  - {path: a, weight: 1, stages: [sft]}\n"
                                     "  - {path: b, weight: 1, stages: [sft]}\n")
    opened = open_mixture(tmp_path / "m.yaml", data_root=tmp_path, with_images=False)
    stats = opened.stats_dict()
    assert set(stats) == {"a", "b"}
    pooled = np.concatenate([raw["a"], raw["b"]])
    for name in ("a", "b"):
        for key, q in (("q01", 0.01), ("q99", 0.99)):
            np.testing.assert_array_equal(stats[name]["action"][key], np.quantile(raw[name], q, axis=0))
            assert not np.allclose(stats[name]["action"][key], np.quantile(pooled, q, axis=0)), (name, key)
        assert stats[name]["frames"] == len(raw[name])
    dataset = MixtureDataset(opened.sources)
    seen = set()
    for source_index, frame, draw in opened.sampler(seed=0).take(12):
        name = opened.sources[source_index].name
        seen.add(name)
        sample = dataset[(source_index, frame, draw)]
        q01, q99 = np.quantile(raw[name], 0.01, axis=0), np.quantile(raw[name], 0.99, axis=0)
        expected = np.clip(2 * (raw[name][frame] - q01) / (q99 - q01) - 1, -1, 1)  # docs/design.md, "The unified action space"
        np.testing.assert_allclose(sample["actions"][0, :3], expected, atol=1e-6)
        assert sample["dataset"] == name
    assert seen == {"a", "b"}


def test_stats_dict_round_trip_and_bad_format():
    actions = np.random.default_rng(0).normal(size=(50, 3))
    stats = DatasetStats.from_arrays("nav", "ground_robot", actions, None, episodes=2)
    back = DatasetStats.from_dict(stats.to_dict())
    np.testing.assert_array_equal(back.action.q01, stats.action.q01)
    assert back.state is None and back.frames == 50 and back.embodiment == "ground_robot"
    with pytest.raises(ConfigError, match="format"):
        DatasetStats.from_dict({"format": "lerobot", "action": {}})


def test_checkpoint_stats_un_normalise_at_inference(franka_root):
    """The stats dict a checkpoint stores (JSON) is enough to turn a model chunk back into native actions."""
    import json

    from unified_vla.data.loader import open_mixture

    mixture = franka_root.parent / "one.yaml"
    mixture.write_text("name: one\ndatasets:\n  - {path: franka, weight: 1, stages: [sft]}\n")
    opened = open_mixture(mixture, data_root=franka_root.parent, with_images=False, normalization="zscore")
    stored = json.loads(json.dumps(opened.stats_dict()))  # what lineage.json holds
    stats = DatasetStats.from_dict(stored["franka"])
    sample = opened.sources[0].sample(LENGTHS[0])
    native = unnormalize_chunk(sample["actions"], stats, "zscore", LENGTHS[1])
    actions, _ = raw_arrays()
    np.testing.assert_allclose(native, actions[LENGTHS[0]:LENGTHS[0] + LENGTHS[1]], atol=1e-3)
