"""One LeRobot dataset -> unified samples: chunks, end-of-episode masks, images, prompts, errors."""

from __future__ import annotations

import json

import numpy as np
import pytest

from unified_vla.data.fake import fake_action_value, fake_episodes, write_fake_dataset
from unified_vla.embodiment import load_embodiment
from unified_vla.errors import ConfigError

LENGTHS = [3, 20]  # a 3-frame episode, then a long one


@pytest.fixture(scope="module")
def franka_root(tmp_path_factory):
    return write_fake_dataset(tmp_path_factory.mktemp("ds") / "franka", "franka", LENGTHS, image_size=16, seed=7)


@pytest.fixture(scope="module")
def source(franka_root):
    from unified_vla.data.dataset import LeRobotSource

    return LeRobotSource(franka_root, normalization="zscore")


def native_chunk(source, sample):
    valid = int(sample["action_mask"].any(axis=1).sum())
    c = source.embodiment.num_action_channels
    return source.action_normalizer.unnormalize(sample["actions"][:valid, :c]), valid


@pytest.mark.parametrize("frame, valid", [(0, 3), (1, 2), (2, 1)])
def test_three_frame_episode_chunks_are_masked_not_repeated(source, frame, valid):
    sample = source.sample(frame)
    mask = sample["action_mask"]  # [H, K]
    assert mask.shape == (16, 32) and sample["actions"].shape == (16, 32)
    c = 8  # franka's channel count
    expected_mask = np.zeros((16, 32), bool)
    expected_mask[:valid, :c] = True
    np.testing.assert_array_equal(mask, expected_mask)
    assert np.all(sample["actions"][~mask] == 0.0)  # padding is exact zeros, never the last action repeated
    native, steps = native_chunk(source, sample)
    assert steps == valid
    expected = np.array([[fake_action_value(0, frame + h, k) for k in range(c)] for h in range(valid)])
    np.testing.assert_allclose(native, expected, atol=1e-3)


def test_full_chunk_inside_a_long_episode(source):
    sample = source.sample(LENGTHS[0] + 2)  # episode 1, frame 2: 18 frames remain, chunk is 16
    assert sample["action_mask"].any(axis=1).sum() == 16
    native, _ = native_chunk(source, sample)
    np.testing.assert_allclose(native[:, 0], [fake_action_value(1, 2 + h, 0) for h in range(16)], atol=1e-3)
    # the last frame of the episode: one valid step only
    assert source.sample(sum(LENGTHS) - 1)["action_mask"].any(axis=1).sum() == 1


def test_images_prompt_and_state(source):
    body = load_embodiment("franka")
    sample = source.sample(1)
    episodes = list(fake_episodes("franka", LENGTHS, image_size=16, seed=7))
    assert [view for view, _ in sample["images"]] == list(body.cameras)
    for view, image in sample["images"]:
        assert image.dtype == np.uint8 and image.shape == (16, 16, 3)
        np.testing.assert_array_equal(image, episodes[0]["images"][view][1])
    assert sample["prompt"] == body.render_prompt(episodes[0]["task"], fps=body.control_frequency_hz, chunk_size=16)
    assert sample["state_mask"].sum() == body.num_state_channels and sample["state"][body.num_state_channels:].sum() == 0
    assert sample["embodiment"] == "franka" and sample["dataset"] == "franka" and sample["loss"] == "action"


def test_pi0_horizon_keeps_the_embodiment_chunk(franka_root):
    from unified_vla.data.dataset import LeRobotSource

    pi0 = LeRobotSource(franka_root, horizon=50, action_dim=32, normalization="zscore", with_images=False)
    sample = pi0.sample(LENGTHS[0])
    assert sample["actions"].shape == (50, 32)
    assert sample["action_mask"].any(axis=1).sum() == 16  # H_task = min(chunk_size 16, H 50)
    assert sample["images"] == []
    assert "next 16 control actions" in sample["prompt"]


def test_instruction_templates_are_reproducible_per_draw(franka_root):
    from unified_vla.data.dataset import LeRobotSource

    templated = LeRobotSource(franka_root, with_images=False, instructions=("please {task}", "{task} now"), seed=3)
    tasks = {templated.sample(0, draw)["prompt"].rsplit(": ", 1)[1] for draw in range(20)}
    assert tasks == {"please pick up the red block.", "pick up the red block now."}
    assert templated.sample(0, 5)["prompt"] == templated.sample(0, 5)["prompt"]


def test_channel_count_mismatch_names_the_field(franka_root):
    from unified_vla.data.dataset import LeRobotSource

    with pytest.raises(ConfigError) as err:
        LeRobotSource(franka_root, embodiment="widowx", source="mix.yaml", field_prefix="datasets[0]")
    # franka's metadata records 'franka': asking for another body is refused before widths
    assert err.value.field == "datasets[0].embodiment" and err.value.value == "widowx"


def test_action_width_differing_from_the_embodiment_is_refused(tmp_path):
    from unified_vla.data.dataset import LeRobotSource
    from unified_vla.data.writer import update_info

    root = write_fake_dataset(tmp_path / "arm", "widowx", [4], image_size=8)
    update_info(root, {"uvla_embodiment": None})  # metadata silent: the caller's name is used
    franka, widowx = load_embodiment("franka"), load_embodiment("widowx")
    assert franka.num_action_channels != widowx.num_action_channels
    with pytest.raises(ConfigError) as err:
        LeRobotSource(root, embodiment="franka", source="mix.yaml", field_prefix="datasets[1]")
    assert err.value.field == "datasets[1].embodiment" and err.value.value == "franka"
    assert f"{widowx.num_action_channels} wide" in str(err.value) and "mix.yaml" in str(err.value)


def test_missing_dataset_and_missing_metadata(tmp_path):
    from unified_vla.data.dataset import LeRobotSource

    with pytest.raises(ConfigError, match="meta/info.json") as err:
        LeRobotSource(tmp_path / "nothing", source="m.yaml", field_prefix="datasets[2]")
    assert err.value.field == "datasets[2].path" and "m.yaml" in str(err.value)
    root = write_fake_dataset(tmp_path / "anon", "ground_robot", [3], image_size=8)
    info_path = root / "meta" / "info.json"
    info = json.loads(info_path.read_text())
    del info["uvla_embodiment"]
    info_path.write_text(json.dumps(info))
    with pytest.raises(ConfigError, match="name the embodiment"):
        LeRobotSource(root)
    assert LeRobotSource(root, embodiment="ground_robot").embodiment.name == "ground_robot"


def test_a_camera_of_the_embodiment_missing_from_the_dataset_is_refused(tmp_path):
    from unified_vla.data.dataset import LeRobotSource

    root = write_fake_dataset(tmp_path / "nav", "ground_robot", [3], image_size=8)
    info_path = root / "meta" / "info.json"
    info = json.loads(info_path.read_text())
    del info["features"]["observation.images.ego"]
    info_path.write_text(json.dumps(info))
    for with_images in (True, False):  # text-only readers (T2A, data stats) refuse it too: before any training
        with pytest.raises(ConfigError, match="names cameras") as err:
            LeRobotSource(root, source="m.yaml", field_prefix="datasets[0]", with_images=with_images)
        assert err.value.field == "datasets[0].cameras" and "observation.images.ego" in str(err.value)
        assert "prompts/ground_robot.yaml" in str(err.value)  # the file to fix, or the mixture's cameras: map
