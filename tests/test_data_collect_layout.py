"""The layout ``uvla collect`` writes is the layout the data package reads (one real env)."""

from __future__ import annotations

import numpy as np
import pytest

from unified_vla.data import collect


@pytest.fixture(scope="module")
def collected(tmp_path_factory):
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
    # three frames before the end the label is still a whole chunk: the expert's plan from that state
    sample = source.sample(frames - 3)
    steps = int(sample["action_mask"].any(axis=1).sum())
    assert steps == source.steps
    plan = raw[frames - 3]["action_plan"].numpy()[:steps].astype(np.float64)  # [steps, c]
    np.testing.assert_array_equal(plan[0], actions[frames - 3])  # its first step is the recorded action
    native = source.action_normalizer.unnormalize(sample["actions"][:steps, :body.num_action_channels])
    unclipped = (plan >= source.stats.action.q01) & (plan <= source.stats.action.q99)
    np.testing.assert_allclose(native[unclipped], plan[unclipped], atol=1e-5)
    assert [v for v, _ in sample["images"]] == list(body.cameras)
    assert sample["prompt"] == body.render_prompt(sample["task"], fps=source.fps, chunk_size=source.steps)
