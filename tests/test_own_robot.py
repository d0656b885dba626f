"""Bringing one's own robot, as a new user would: a dataset written by LeRobot's own API (mp4 video,
camera names no shipped prompt uses, 4:3 images, 6-dim actions, no ``uvla_embodiment``), a prompt
made with ``uvla prompt new``, a mixture binding the two, ``uvla data check / stats / show``, a few
training steps of both preset families, and a prediction from the checkpoint in another working
directory with the prompt file deleted. Each step is one place the path used to break (issue 18)."""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import numpy as np
import pytest
import yaml
from typer.testing import CliRunner

from unified_vla.cli.main import app
from unified_vla.embodiment import clear_embodiment_cache

runner = CliRunner()
NAME = "so100_like"
FPS = 30
HEIGHT, WIDTH = 96, 128  # 4:3, as LeRobot's SO-100 recordings
EPISODES, FRAMES = 3, 20
GRIPPER_RANGE = (0.0, 1.0)
TRAIN = ["--set=steps=2", "--set=batch_size=4", "--set=warmup_steps=1", "--set=log_every=1",
         "--set=save_every=2", "--set=num_workers=0"]


def write_foreign_dataset(root: Path) -> Path:
    """6-DoF arm, cameras ``front`` / ``gripper`` stored as mp4, joint actions in radians, a 0..1 gripper."""
    joints = [f"joint_{i}" for i in range(5)] + ["gripper"]
    write_lerobot_dataset(root, NAME, FPS, {"front": (HEIGHT, WIDTH), "gripper": (HEIGHT, WIDTH)}, joints, joints,
                          EPISODES, FRAMES, robot_type="so100")
    info = json.loads((root / "meta" / "info.json").read_text())
    assert "uvla_embodiment" not in info and info["features"]["observation.images.front"]["dtype"] == "video"
    return root


def write_lerobot_dataset(root: Path, name: str, fps: int, cameras: dict[str, tuple[int, int]], actions: list[str],
                          states: list[str], episodes: int, frames: int, robot_type: str) -> Path:
    """A dataset written with LeRobot's own API, as a user's recording script would: each camera
    ``observation.images.<key>`` an mp4 of its own ``(height, width)``, joint-like actions that ramp
    to a per-episode target (radians), the channels named ``*gripper*`` 1 then 0 (open, then closed),
    the state equal to the action's leading channels."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    features = {f"observation.images.{key}": {"dtype": "video", "shape": (h, w, 3), "names": ["height", "width", "channels"]}
                for key, (h, w) in cameras.items()}
    features["observation.state"] = {"dtype": "float32", "shape": (len(states),), "names": states}
    features["action"] = {"dtype": "float32", "shape": (len(actions),), "names": actions}
    dataset = LeRobotDataset.create(f"local/{name}", fps=fps, root=root, features=features, use_videos=True,
                                    robot_type=robot_type)
    rng = np.random.default_rng(0)
    grippers = np.array(["gripper" in a for a in actions])
    for episode in range(episodes):
        target = rng.uniform(-1.5, 1.5, len(actions))
        for frame in range(frames):
            phase = frame / (frames - 1)
            action = np.where(grippers, 1.0 if phase < 0.5 else 0.0, target * phase).astype(np.float32)
            row = {"observation.state": action[: len(states)].copy(), "action": action, "task": "pick up the cube"}
            for i, (key, (h, w)) in enumerate(cameras.items()):
                picture = np.zeros((h, w, 3), np.uint8)
                picture[:, : int(w * phase) + 1, (episode + i) % 3] = 200  # a bar that grows with the phase
                row[f"observation.images.{key}"] = picture
            dataset.add_frame(row)
        dataset.save_episode()
    dataset.finalize()
    return root


@pytest.fixture(scope="module")
def workspace(tmp_path_factory) -> Path:
    """A user's folder: the dataset, a prompt written by ``uvla prompt new`` and edited, a mixture."""
    root = tmp_path_factory.mktemp("own_robot")
    write_foreign_dataset(root / "data" / NAME)
    with _cwd(root):
        result = runner.invoke(app, ["prompt", "new", NAME])
        assert result.exit_code == 0, result.output
    prompt = root / "prompts" / f"{NAME}.yaml"
    body = yaml.safe_load(prompt.read_text())
    body.update(
        robot_tag="an SO-100 arm", control_frequency_hz=FPS, chunk_size=16,
        cameras=["front", "wrist"],  # 'front' is the dataset's name; 'wrist' is mapped in the mixture
        action_channels=[{"name": f"joint_{i}", "unit": "rad", "family": "joint_position"} for i in range(5)]
        + [{"name": "gripper", "unit": "dimensionless", "family": "gripper", "range": list(GRIPPER_RANGE)}],
        state_channels=[{"name": f"joint_{i}", "unit": "rad", "family": "joint_position"} for i in range(5)]
        + [{"name": "gripper", "unit": "dimensionless", "family": "gripper"}],
    )
    prompt.write_text(yaml.safe_dump(body, sort_keys=False))
    (root / "mix.yaml").write_text(
        "name: mix\ndescription: one foreign LeRobot dataset\nalpha: 0.43\ndatasets:\n"
        f"  - path: data/{NAME}\n    embodiment: {NAME}\n    cameras: {{wrist: observation.images.gripper}}\n"
        "    weight: 1.0\n    stages: [t2a, sft]\n"
    )
    return root


class _cwd:
    """chdir for a block (the prompt search path includes ./prompts of the working directory)."""

    def __init__(self, path: Path) -> None:
        self.path, self.before = path, None

    def __enter__(self):
        import os

        self.before = Path.cwd()
        os.chdir(self.path)
        clear_embodiment_cache()

    def __exit__(self, *_):
        import os

        os.chdir(self.before)
        clear_embodiment_cache()


def test_data_check_stats_and_show_on_the_foreign_dataset(workspace):
    with _cwd(workspace):
        check = runner.invoke(app, ["data", "check", "mix.yaml"])
        assert check.exit_code == 0, check.output
        assert "fits" in check.output and "view wrist <- observation.images.gripper (video, 128x96" in check.output
        assert "letterboxed" in check.output
        stats = runner.invoke(app, ["data", "stats", "mix.yaml"])
        assert stats.exit_code == 0, stats.output
        assert f"{EPISODES * FRAMES}" in stats.output
        show = runner.invoke(app, ["data", "show", "mix.yaml", "--n", "2"])
        assert show.exit_code == 0, show.output
        assert "front 128x96 -> 64x64 (letterboxed)" in show.output
        assert "The robot is an SO-100 arm with single arm. The control frequency is 30 Hz." in show.output


def test_a_video_frame_decodes_to_the_recorded_picture_letterboxed(workspace):
    """torchcodec decodes the mp4 (LeRobot's pyav path is gone with torchvision 0.29); the 4:3 frame
    is fitted into 64 x 48 and centred between black bars of 8 rows, not squashed."""
    from unified_vla.data.dataset import LeRobotSource

    with _cwd(workspace):
        source = LeRobotSource(workspace / "data" / NAME, embodiment=NAME, image_size=64,
                               cameras={"wrist": "observation.images.gripper"})
        sample = source.sample(FRAMES - 1)  # last frame of episode 0: the bar fills the width, channel 0
    views = dict(sample["images"])
    assert list(views) == ["front", "wrist"] and views["front"].shape == (64, 64, 3)
    front = views["front"].astype(int)
    assert front[:8].max() <= 2 and front[-8:].max() <= 2  # the bars (codec noise aside)
    assert abs(front[16:48, 4:60, 0].mean() - 200) < 12 and front[16:48, :, 1].max() < 30  # the picture, undistorted


def test_a_text_only_reader_never_decodes_video(workspace, monkeypatch):
    import lerobot.datasets.lerobot_dataset as lerobot_dataset

    from unified_vla.data.dataset import LeRobotSource

    def refuse(*args, **kwargs):
        raise AssertionError("a video frame was decoded for a text-only stage")

    monkeypatch.setattr(lerobot_dataset, "decode_video_frames", refuse)
    with _cwd(workspace):
        source = LeRobotSource(workspace / "data" / NAME, embodiment=NAME, with_images=False,
                               cameras={"wrist": "observation.images.gripper"})
        sample = source.sample(3)
    assert sample["images"] == [] and sample["action_mask"].any()


def test_a_dataset_lacking_the_prompts_camera_fails_data_stats_naming_the_prompt_file(workspace, tmp_path):
    """Before: ``data stats`` passed and the error came at training, naming the dataset path."""
    mixture = tmp_path / "nomap.yaml"
    mixture.write_text(f"name: nomap\ndescription: no camera map\ndatasets:\n"
                       f"  - {{path: {workspace}/data/{NAME}, embodiment: {NAME}, weight: 1.0, stages: [sft]}}\n")
    with _cwd(workspace):
        for command in ("check", "stats"):
            result = runner.invoke(app, ["data", command, str(mixture)])
            assert result.exit_code == 2, result.output
            message = " ".join(result.stderr.split())
            assert f"prompts/{NAME}.yaml names cameras ['front', 'wrist']" in message
            assert "observation.images.wrist" in message and "cameras: {wrist: observation.images.gripper}" in message


@pytest.mark.parametrize("preset", ["qwen-vla-tiny", "pi0-tiny"])
def test_train_then_predict_from_another_directory_with_the_prompt_deleted(workspace, tmp_path, preset):
    from unified_vla.policy import Policy

    run = tmp_path / "sft"
    with _cwd(workspace):
        result = runner.invoke(app, ["stage", "sft", "--preset", preset, "--mixture", "mix.yaml", "--out", str(run),
                                     "--branch", "teleop", *TRAIN], catch_exceptions=False)
        assert result.exit_code == 0, result.output
    stored = json.loads(next(run.glob("checkpoints/step_*/lineage.json")).read_text())["embodiments"]
    assert stored[NAME]["cameras"] == ["front", "wrist"]

    elsewhere = tmp_path / "robot_pc"
    elsewhere.mkdir()
    prompt = workspace / "prompts" / f"{NAME}.yaml"
    saved = prompt.read_text()
    prompt.unlink()
    try:
        with _cwd(elsewhere), warnings.catch_warnings():
            warnings.simplefilter("error")  # no prompt on disk: nothing to warn about
            policy = Policy.from_checkpoint(run)
            rng = np.random.default_rng(1)
            observation = {"embodiment": NAME, "instruction": "pick up the cube",  # the README's keys, no 'dataset'
                           "images": {"front": rng.integers(0, 255, (HEIGHT, WIDTH, 3), dtype=np.uint8),
                                      "wrist": rng.integers(0, 255, (HEIGHT, WIDTH, 3), dtype=np.uint8)},
                           "state": np.zeros(6)}
            chunk = policy.predict(observation)
            raw = Policy.from_checkpoint(run, clip="none").predict(observation, noise=None)
    finally:
        prompt.write_text(saved)
    assert chunk.shape == (16, 6) and np.isfinite(chunk).all()
    stats = policy.action_stats[NAME]
    assert (chunk[:, :5] >= stats.min[:5] - 1e-9).all() and (chunk[:, :5] <= stats.max[:5] + 1e-9).all()  # radians
    assert ((chunk[:, 5] >= GRIPPER_RANGE[0]) & (chunk[:, 5] <= GRIPPER_RANGE[1])).all()
    assert raw.shape == (16, 6)


def test_an_edited_prompt_after_training_warns_and_never_changes_the_output(workspace, tmp_path):
    """Before: editing chunk_size to 8 after training silently made predict return 8 steps."""
    from unified_vla.policy import Policy

    run = tmp_path / "sft"
    with _cwd(workspace):
        result = runner.invoke(app, ["stage", "sft", "--mixture", "mix.yaml", "--out", str(run), "--branch", "teleop",
                                     *TRAIN], catch_exceptions=False)
        assert result.exit_code == 0, result.output
    prompt = workspace / "prompts" / f"{NAME}.yaml"
    saved = prompt.read_text()
    observation = {"embodiment": NAME, "instruction": "pick up the cube", "state": np.zeros(6)}
    import torch

    noise = torch.randn(16, 32)
    try:
        with _cwd(workspace):
            before = Policy.from_checkpoint(run).predict(observation, noise=noise)
            prompt.write_text(saved.replace("chunk_size: 16", "chunk_size: 8"))
            with pytest.warns(UserWarning, match=f"{NAME}.yaml differs"):
                after = Policy.from_checkpoint(run).predict(observation, noise=noise)
    finally:
        prompt.write_text(saved)
    assert before.shape == after.shape == (16, 6)
    np.testing.assert_array_equal(before, after)


def test_outputs_are_clipped_to_the_declared_range_else_the_datas(workspace):
    """Before: after a short run a 0..1 gripper got 1.82 and a +-1.5 rad joint 5.2 rad."""
    import torch

    from unified_vla.action_space import ChannelStats
    from unified_vla.embodiment import load_embodiment
    from unified_vla.models.modeling import build_model
    from unified_vla.policy import Policy
    from unified_vla.presets import get_preset

    with _cwd(workspace):
        body = load_embodiment(NAME)
    values = np.concatenate([np.random.default_rng(0).uniform(-1.5, 1.5, (50, 5)), np.full((50, 1), 0.5)], axis=1)
    stats = ChannelStats.from_array(values)
    model = build_model(get_preset("qwen-vla-tiny"))
    observation = {"embodiment": NAME, "instruction": "pick up the cube"}
    huge = torch.full((16, 32), 30.0)  # far outside anything the flow maps to the data range
    clipped = Policy(model, {NAME: stats}, embodiments={NAME: body}).predict(observation, noise=huge)
    raw = Policy(model, {NAME: stats}, embodiments={NAME: body}, clip="none").predict(observation, noise=huge)
    assert np.abs(raw).max() > 2.0  # the raw chunk does leave the range
    assert (clipped[:, :5] >= stats.min[:5]).all() and (clipped[:, :5] <= stats.max[:5]).all()
    assert ((clipped[:, 5] >= 0.0) & (clipped[:, 5] <= 1.0)).all()  # the declared range, wider than the data's 0.5
    inside = (raw >= np.append(stats.min[:5], 0.0)) & (raw <= np.append(stats.max[:5], 1.0))
    np.testing.assert_array_equal(clipped[inside], raw[inside])  # values inside are untouched


def test_a_policy_without_a_default_dataset_names_the_choices(workspace):
    from unified_vla.action_space import ChannelStats
    from unified_vla.data.stats import DatasetStats
    from unified_vla.errors import ConfigError
    from unified_vla.models.modeling import build_model
    from unified_vla.policy import Policy
    from unified_vla.presets import get_preset

    rng = np.random.default_rng(0)
    stats = {name: DatasetStats.from_arrays(name, NAME, rng.normal(size=(20, 6)), None, 2, fps=FPS) for name in ("a", "b")}
    with _cwd(workspace):
        policy = Policy.from_stats(build_model(get_preset("qwen-vla-tiny")), stats)
        with pytest.raises(ConfigError) as err:
            policy.predict({"embodiment": NAME, "instruction": "pick up the cube"})
        assert err.value.field == "dataset" and "a, b" in str(err.value)
        assert policy.predict({"embodiment": NAME, "instruction": "pick", "dataset": "b"}).shape == (16, 6)
    assert isinstance(stats["a"].action, ChannelStats)


def test_processor_and_data_path_letterbox_alike():
    """A frame handed to a policy at inference is placed as the data pipeline placed it in training."""
    from unified_vla.data.dataset import to_uint8_image
    from unified_vla.models.modeling import build_model
    from unified_vla.presets import get_preset

    processor = build_model(get_preset("qwen-vla-tiny")).processor()
    frame = np.random.default_rng(0).integers(0, 255, (HEIGHT, WIDTH, 3), dtype=np.uint8)
    direct = processor.image_tensor(frame)  # [3, 64, 64]
    via_data = processor.image_tensor(to_uint8_image(frame, 64))
    black = processor.image_tensor(np.zeros((64, 64, 3), np.uint8))
    assert direct.shape == (3, 64, 64)
    np.testing.assert_allclose(direct[:, :8], black[:, :8])  # top bar is black in both
    np.testing.assert_allclose(via_data[:, :8], black[:, :8])
    assert (direct[:, 8:56] - via_data[:, 8:56]).abs().mean() < 0.1  # PIL vs torch resampling only
    square = np.ascontiguousarray(frame[:, :HEIGHT])
    np.testing.assert_array_equal(to_uint8_image(square, 64).shape, (64, 64, 3))


def test_more_cameras_than_the_readout_has_slots_is_refused_before_training(tmp_path):
    """qwen-vla-tiny's spatial readout has per-view gates for 3 views; a 4-camera robot fails when its
    mixture is opened for that preset, naming the field and the preset (pi0-tiny has no readout)."""
    from unified_vla.data.fake import write_fake_dataset
    from unified_vla.data.loader import open_mixture_for_preset
    from unified_vla.errors import ConfigError
    from unified_vla.presets import get_preset

    (tmp_path / "prompts").mkdir()
    body = yaml.safe_load((Path(__file__).parents[1] / "prompts" / "franka.yaml").read_text())
    body.update(name="four_eyes", cameras=["front", "back", "left", "right"])
    (tmp_path / "prompts" / "four_eyes.yaml").write_text(yaml.safe_dump(body))
    with _cwd(tmp_path):
        write_fake_dataset(tmp_path / "eyes", "four_eyes", [4], image_size=8)
        (tmp_path / "m.yaml").write_text(f"name: m\ndescription: four cameras\ndatasets:\n"
                                          f"  - {{path: {tmp_path}/eyes, weight: 1.0, stages: [sft]}}\n")
        with pytest.raises(ConfigError) as err:
            open_mixture_for_preset(tmp_path / "m.yaml", get_preset("qwen-vla-tiny"))
        assert err.value.field == "datasets[0].embodiment" and "gates for 3" in str(err.value)
        assert len(open_mixture_for_preset(tmp_path / "m.yaml", get_preset("pi0-tiny")).sources) == 1


@pytest.mark.parametrize("cameras, field, says", [
    ({"top": "observation.images.front"}, "cameras.top", "'top' is not a camera of so100_like"),
    ({"wrist": "observation.images.elbow"}, "cameras.wrist", "its cameras: ['observation.images.front', 'observation.images.gripper']"),
])
def test_a_bad_camera_map_names_the_view_and_what_exists(workspace, cameras, field, says):
    from unified_vla.data.dataset import LeRobotSource
    from unified_vla.errors import ConfigError

    with _cwd(workspace), pytest.raises(ConfigError) as err:
        LeRobotSource(workspace / "data" / NAME, embodiment=NAME, cameras=cameras, with_images=False)
    assert err.value.field == field and says in str(err.value)


def test_a_short_camera_key_is_read_under_the_image_prefix(workspace):
    from unified_vla.data.dataset import LeRobotSource

    with _cwd(workspace):
        source = LeRobotSource(workspace / "data" / NAME, embodiment=NAME, cameras={"wrist": "gripper"}, with_images=False)
    assert source.image_keys == {"front": "observation.images.front", "wrist": "observation.images.gripper"}
