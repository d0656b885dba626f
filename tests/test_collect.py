"""``uvla collect`` / ``uvla view``: datasets reopen offline and hold exactly what was collected."""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from typer.testing import CliRunner

import unified_vla.envs  # noqa: F401
from unified_vla.data.collect import collect
from unified_vla.cli.main import app
from unified_vla.data.viewing import view_dataset
from unified_vla.envs.experts import make_expert
from unified_vla.errors import ConfigError

RERUN = Path(shutil.which("rerun") or Path(__file__).resolve().parents[1] / ".venv" / "bin" / "rerun")


def reference_episode(env_id: str, seed: int) -> dict:
    """What the expert does on ``seed`` without noise, recorded independently of collect."""
    env = gym.make(env_id)
    expert = make_expert(env)
    obs, _ = env.reset(seed=seed)
    frames = {"actions": [], "states": [], "images": [], "task": obs["instruction"]}
    while True:
        action = expert.act(obs)[0]
        frames["actions"].append(action)
        frames["states"].append(obs["state"])
        frames["images"].append(obs["images"])
        obs, _, terminated, truncated, info = env.step(action)
        if terminated or truncated:
            break
    env.close()
    return frames


def lerobot(root: Path):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    return LeRobotDataset(f"uvla/{root.name}", root=root)


@pytest.fixture(scope="module")
def datasets(tmp_path_factory) -> dict[str, Path]:
    out = {}
    for env_id, name in [("uvla/TabletopPickPlace-v0", "tabletop"), ("uvla/MobileNav-v0", "nav")]:
        root = tmp_path_factory.mktemp("collect") / name
        summary = collect(env_id, episodes=3, out=root, seed=10)
        assert summary.episodes_written == 3 and summary.seeds == [10, 11, 12]
        out[env_id] = root
    return out


@pytest.mark.parametrize("env_id", ["uvla/TabletopPickPlace-v0", "uvla/MobileNav-v0"])
def test_dataset_reopens_with_the_collected_frames(datasets, env_id):
    root = datasets[env_id]
    dataset = lerobot(root)
    assert dataset.meta.total_episodes == 3
    info = json.loads((root / "meta" / "info.json").read_text())
    body_name = gym.make(env_id).unwrapped.embodiment_name
    assert info["uvla_embodiment"] == body_name and info["robot_type"] == body_name
    assert info["uvla_env"] == env_id and info["uvla_episode_seeds"] == [10, 11, 12]
    for key, feature in info["features"].items():
        if key.startswith("observation.images."):
            assert feature["dtype"] == "image"  # frames, not video

    start = 0
    for episode, seed in enumerate([10, 11, 12]):
        ref = reference_episode(env_id, seed)
        length = dataset.meta.episodes[episode]["length"]
        assert length == len(ref["actions"])
        for t in (0, length // 2, length - 1):
            item = dataset[start + t]
            assert item["task"] == ref["task"]
            np.testing.assert_allclose(item["action"].numpy(), ref["actions"][t], atol=1e-6)
            np.testing.assert_allclose(item["observation.state"].numpy(), ref["states"][t], atol=1e-6)
            for view, image in ref["images"][t].items():
                stored = (item[f"observation.images.{view}"].permute(1, 2, 0).numpy() * 255).round()
                np.testing.assert_array_equal(stored.astype(np.uint8), image)  # PNG is lossless
        assert bool(dataset[start + length - 1]["next.success"].item())
        start += length


def test_stats_are_exact_numpy_stats(datasets):
    root = datasets["uvla/TabletopPickPlace-v0"]
    dataset = lerobot(root)
    actions = np.stack([dataset.hf_dataset[i]["action"].numpy() for i in range(len(dataset))]).astype(np.float64)
    stats = dataset.meta.stats["action"]
    np.testing.assert_allclose(stats["q01"], np.quantile(actions, 0.01, axis=0), atol=1e-6)
    np.testing.assert_allclose(stats["q99"], np.quantile(actions, 0.99, axis=0), atol=1e-6)
    np.testing.assert_allclose(stats["mean"], actions.mean(0), atol=1e-6)
    np.testing.assert_allclose(stats["std"], actions.std(0), atol=1e-6)
    assert int(np.ravel(stats["count"])[0]) == len(actions)


def test_existing_folder_is_refused_then_overwritten_or_appended(tmp_path):
    root = tmp_path / "ds"
    collect("uvla/MobileNav-v0", episodes=1, out=root)
    with pytest.raises(ConfigError) as err:
        collect("uvla/MobileNav-v0", episodes=1, out=root)
    assert err.value.field == "--out" and "--overwrite" in err.value.allowed
    with pytest.raises(ConfigError):
        collect("uvla/TabletopPickPlace-v0", episodes=1, out=root, append=True)  # another env

    summary = collect("uvla/MobileNav-v0", episodes=2, out=root, append=True)
    assert summary.seeds == [1, 2]  # continues after the recorded seeds
    dataset = lerobot(root)
    assert dataset.meta.total_episodes == 3
    assert json.loads((root / "meta" / "info.json").read_text())["uvla_episode_seeds"] == [0, 1, 2]
    actions = np.stack([dataset.hf_dataset[i]["action"].numpy() for i in range(len(dataset))])
    np.testing.assert_allclose(dataset.meta.stats["action"]["q99"], np.quantile(actions.astype(np.float64), 0.99, axis=0), atol=1e-6)

    collect("uvla/MobileNav-v0", episodes=1, out=root, overwrite=True, seed=5)
    assert lerobot(root).meta.total_episodes == 1


def test_cli_refuses_an_existing_folder_with_exit_2(tmp_path):
    root = tmp_path / "cli"
    runner = CliRunner()
    first = runner.invoke(app, ["collect", "--env", "uvla/MobileNav-v0", "--episodes", "1", "--out", str(root)])
    assert first.exit_code == 0, first.output
    assert "expert success" in first.output
    again = runner.invoke(app, ["collect", "--env", "uvla/MobileNav-v0", "--episodes", "1", "--out", str(root)])
    assert again.exit_code == 2 and "--overwrite" in again.output
    unknown = runner.invoke(app, ["collect", "--env", "uvla/MobileNav-v1", "--episodes", "1", "--out", str(tmp_path / "x")])
    assert unknown.exit_code == 2 and "uvla/MobileNav-v0" in unknown.output


def test_noise_perturbs_execution_but_labels_stay_expert(tmp_path):
    root = tmp_path / "noisy"
    collect("uvla/MobileNav-v0", episodes=1, out=root, noise=0.3, seed=3)
    dataset = lerobot(root)
    env = gym.make("uvla/MobileNav-v0")
    expert = make_expert(env)
    env.reset(seed=3)
    # replay the recorded states: every recorded action is the expert's action at that state
    states = [dataset.hf_dataset[i]["observation.state"].numpy() for i in range(len(dataset))]
    clean = reference_episode("uvla/MobileNav-v0", 3)
    assert len(states) != len(clean["states"]) or not np.allclose(states, clean["states"])
    first = dataset.hf_dataset[0]["action"].numpy()
    np.testing.assert_allclose(first, expert.act()[0], atol=1e-6)
    env.close()


def test_chunk_labels_are_the_experts_plan_not_the_noisy_path(tmp_path):
    """Under DART noise the next recorded actions depend on noise still to come; the plan does not."""
    from unified_vla.data.dataset import LeRobotSource

    root = tmp_path / "noisy"
    collect("uvla/MobileNav-v0", episodes=1, out=root, noise=0.3, seed=3)
    raw, source = lerobot(root), LeRobotSource(root)
    recorded = np.stack([raw.hf_dataset[i]["action"].numpy() for i in range(len(raw))])  # [N, 3]
    # Replay the noisy path here: the executed action is the expert's plus 0.3 x the half-range x N(0, 1)
    # (DART, ``uvla collect --noise``; MobileNav has no gripper channel), drawn from the episode seed's
    # generator. At *every* frame the recorded plan is the expert's plan from the state reached.
    env = gym.make("uvla/MobileNav-v0")
    env.reset(seed=3)
    expert = make_expert(env, chunk_size=8)
    low, high = env.action_space.low, env.action_space.high
    rng = np.random.default_rng([3, 1])
    for i in range(len(raw)):
        plan = expert.act()
        np.testing.assert_allclose(raw[i]["action_plan"].numpy(), plan, atol=1e-5, err_msg=f"frame {i}")
        executed = np.clip(plan[0] + 0.3 * (high - low) / 2 * rng.standard_normal(3), low, high)
        env.step(executed.astype(np.float32))
    env.close()
    differs = 0
    for i in range(len(raw)):
        plan = raw[i]["action_plan"].numpy()  # [8, 3]
        np.testing.assert_array_equal(plan[0], recorded[i])
        sample = source.sample(i)
        assert sample["action_mask"][:, :3].all(axis=1).sum() == 8  # whole chunk, even at the episode's end
        expected = source.action_normalizer.normalize(plan.astype(np.float64))
        np.testing.assert_allclose(sample["actions"][:8, :3], expected, atol=1e-6)
        future = recorded[i + 1 : i + 8]
        differs += not np.allclose(plan[1 : 1 + len(future)], future, atol=1e-3)
    assert differs > len(raw) // 2  # the noisy path's later labels are not the plan


def test_a_plan_of_the_wrong_shape_is_refused(datasets, tmp_path):
    from unified_vla.data.dataset import LeRobotSource

    root = tmp_path / "bad_plan"
    shutil.copytree(datasets["uvla/MobileNav-v0"], root)
    info_path = root / "meta" / "info.json"
    info = json.loads(info_path.read_text())
    info["features"]["action_plan"]["shape"] = [4, 3]
    info_path.write_text(json.dumps(info))
    with pytest.raises(ConfigError, match=r"action_plan.*\[4, 3\].*\[>= 8, 3\]"):
        LeRobotSource(root)


def test_vectorised_collection_equals_single_env(tmp_path):
    single = collect("uvla/MobileNav-v0", episodes=3, out=tmp_path / "one", num_envs=1, noise=0.2)
    double = collect("uvla/MobileNav-v0", episodes=3, out=tmp_path / "two", num_envs=2, noise=0.2)
    assert single.seeds == double.seeds and single.frames_written == double.frames_written
    a, b = lerobot(tmp_path / "one"), lerobot(tmp_path / "two")
    np.testing.assert_array_equal(
        np.stack([a.hf_dataset[i]["action"].numpy() for i in range(len(a))]),
        np.stack([b.hf_dataset[i]["action"].numpy() for i in range(len(b))]),
    )


def test_view_writes_a_valid_rrd_with_every_entity(datasets, tmp_path):
    rrd = tmp_path / "episode.rrd"
    view_dataset(datasets["uvla/TabletopPickPlace-v0"], [1], rrd)
    assert rrd.stat().st_size > 10_000
    verify = subprocess.run([str(RERUN), "rrd", "verify", str(rrd)], capture_output=True, text=True)
    assert verify.returncode == 0, verify.stderr
    printed = subprocess.run([str(RERUN), "rrd", "print", str(rrd)], capture_output=True, text=True).stdout
    for entity in ("/camera/third_person", "/camera/cam_wrist", "/action/dx", "/action/gripper", "/state/z", "/trajectory", "/success", "/task"):
        assert entity in printed, entity
    with pytest.raises(ConfigError):
        view_dataset(datasets["uvla/TabletopPickPlace-v0"], [7], tmp_path / "bad.rrd")


def test_view_draws_a_png_figure_without_a_viewer(datasets, tmp_path):
    from PIL import Image

    figure = tmp_path / "episode.png"
    view_dataset(datasets["uvla/MobileNav-v0"], [0], None, figure=figure)
    with Image.open(figure) as image:
        assert image.format == "PNG" and image.width > 400 and image.height > 300


def test_collect_records_to_rerun(tmp_path):
    rrd = tmp_path / "collect.rrd"
    collect("uvla/MobileNav-v0", episodes=1, out=tmp_path / "ds", rerun=rrd)
    printed = subprocess.run([str(RERUN), "rrd", "print", str(rrd)], capture_output=True, text=True).stdout
    assert "/camera/ego" in printed and "/action/dtheta" in printed and "/trajectory" in printed


def _episodes_of(root: Path) -> list[dict]:
    """Per episode: its first ego image, its instruction and its first recorded action."""
    dataset = lerobot(root)
    out = []
    for index in range(dataset.meta.total_episodes):
        start = int(dataset.meta.episodes[index]["dataset_from_index"])
        frame = dataset[start]
        out.append({"image": np.asarray(frame["observation.images.ego"]), "task": frame["task"],
                    "action": np.asarray(frame["action"])})
    return out


def test_paired_collection_gives_the_same_room_for_every_target_of_a_seed(tmp_path):
    """``--paired``: each seed's room once per target its split admits, in (seed, target) order, the same
    dataset for any ``--num-envs``; the rooms look alike at the start and the instructions and actions differ."""
    # seed 100000: its room admits 3 targets, so the first launch of 2 envs already resets 2 options groups
    one = collect("uvla/MobileNav-v0", episodes=6, out=tmp_path / "one", seed=100_000, paired=True)
    two = collect("uvla/MobileNav-v0", episodes=6, out=tmp_path / "two", seed=100_000, paired=True, num_envs=2)
    assert one.seeds == two.seeds and one.targets == two.targets
    info = json.loads((tmp_path / "one" / "meta" / "info.json").read_text())
    assert info["uvla_paired"] is True and info["uvla_episode_targets"] == one.targets
    env = gym.make("uvla/MobileNav-v0")
    expected = []
    for seed in range(100_000, 100_000 + 6):
        _, reset_info = env.reset(seed=seed)
        expected += [(seed, k) for k in range(int(reset_info["targets"]))]
    env.close()
    assert list(zip(one.seeds, one.targets)) == expected[:6]
    episodes, again = _episodes_of(tmp_path / "one"), _episodes_of(tmp_path / "two")
    for a, b in zip(episodes, again, strict=True):
        assert a["task"] == b["task"] and np.array_equal(a["image"], b["image"])
    rooms = {}
    for (seed, _), episode in zip(expected, episodes):
        rooms.setdefault(seed, []).append(episode)
    shared = [room for room in rooms.values() if len(room) > 1]
    assert shared, "no room of these seeds admits two targets: pick other seeds"
    for room in shared:
        assert all(np.array_equal(room[0]["image"], e["image"]) for e in room[1:])  # the same room and start
        assert len({e["task"] for e in room}) == len(room)  # another landmark named each time


def test_paired_collection_is_refused_where_it_means_nothing_and_appends_only_alike(tmp_path):
    with pytest.raises(ConfigError, match="--paired"):
        collect("uvla/HighwayParking-v0", episodes=1, out=tmp_path / "park", paired=True)
    collect("uvla/MobileNav-v0", episodes=1, out=tmp_path / "nav", seed=0)
    with pytest.raises(ConfigError, match="--paired.*without --paired"):
        collect("uvla/MobileNav-v0", episodes=1, out=tmp_path / "nav", append=True, paired=True)
    assert json.loads((tmp_path / "nav" / "meta" / "info.json").read_text())["uvla_episode_seeds"] == [0]
