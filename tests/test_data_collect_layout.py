"""The layout ``uvla collect`` writes is the layout the data package reads (one real env)."""

from __future__ import annotations

import numpy as np
import pytest


@pytest.fixture(scope="module")
def collected(tmp_path_factory):
    collect = pytest.importorskip("unified_vla.cli.collect")
    root = tmp_path_factory.mktemp("collect") / "mobile_nav"
    collect.collect("uvla/MobileNav-v0", episodes=1, out=root, seed=0, resolution=64)
    return root


def test_collected_dataset_opens_as_unified_samples(collected):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from unified_vla.data.dataset import LeRobotSource
    from unified_vla.embodiment import load_embodiment

    source = LeRobotSource(collected, image_size=64)
    body = load_embodiment(source.embodiment.name)  # from meta/info.json
    raw = LeRobotDataset("x", root=collected)
    frames = len(raw)
    actions = np.stack([raw[i]["action"].numpy() for i in range(frames)]).astype(np.float64)  # [N, c]
    np.testing.assert_array_equal(source.stats.action.q99, np.quantile(actions, 0.99, axis=0))
    sample = source.sample(frames - 3)  # three frames before the end
    steps = int(sample["action_mask"].any(axis=1).sum())
    assert steps == min(3, source.steps)
    native = source.action_normalizer.unnormalize(sample["actions"][:steps, :body.num_action_channels])
    unclipped = (actions[frames - 3:frames - 3 + steps] >= source.stats.action.q01) & \
                (actions[frames - 3:frames - 3 + steps] <= source.stats.action.q99)
    np.testing.assert_allclose(native[unclipped], actions[frames - 3:frames - 3 + steps][unclipped], atol=1e-5)
    assert [v for v, _ in sample["images"]] == list(body.cameras)
    assert sample["prompt"] == body.render_prompt(sample["task"], fps=source.fps, chunk_size=source.steps)
