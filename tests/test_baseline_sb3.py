"""The SB3 PPO baseline: its state observation, its untouched reward, and its results JSON."""

from __future__ import annotations

import json
from types import SimpleNamespace

import gymnasium as gym
import numpy as np
import pytest
from typer.testing import CliRunner

import unified_vla.envs  # noqa: F401  (registers the suite ids)
from unified_vla.baselines.sb3 import (
    NAV_SCALE_M,
    TABLE_SCALE_M,
    EpisodeSeeds,
    StateObservation,
    make_state_env,
    train_sb3,
)
from unified_vla.cli.main import app
from unified_vla.embodiment import load_embodiment
from unified_vla.envs.experts import make_expert
from unified_vla.errors import ConfigError
from unified_vla.evaluation.runner import EVAL_SEED_BASE, evaluate
from unified_vla.evaluation.stats import summarize

NAV = "uvla/MobileNav-v0"
TABLETOP = "uvla/TabletopPickPlace-v0"
TINY_PPO = {"n_steps": 64, "batch_size": 64, "n_epochs": 1}  # one update of 2 x 64 transitions


def _features(wrapper: StateObservation, observation: np.ndarray, prefix: str) -> np.ndarray:
    return observation[[i for i, name in enumerate(wrapper.feature_names) if name.startswith(prefix)]]


def test_mobile_nav_observation_is_in_its_box_and_follows_the_instructed_target():
    wrapper = StateObservation(gym.make(NAV))
    # A room where the split admits at least two targets: option "target" then names another.
    for seed in range(50):
        first, _ = wrapper.reset(seed=seed, options={"target": 0})
        first_target = wrapper.unwrapped.target
        second, _ = wrapper.reset(seed=seed, options={"target": 1})
        if wrapper.unwrapped.target != first_target:
            break
    else:
        pytest.fail("no seed in 0..49 admits two targets")
    for observation in (first, second):
        assert observation.dtype == np.float32 and wrapper.observation_space.contains(observation)
    np.testing.assert_array_equal(_features(wrapper, first, "base_"), _features(wrapper, second, "base_"))
    assert not np.allclose(_features(wrapper, first, "target_"), _features(wrapper, second, "target_"))
    # The target entries are the instructed landmark in the robot frame, in units of NAV_SCALE_M.
    env = wrapper.unwrapped
    x, y, yaw = env.pose()
    goal = env.landmarks[env.target]["xy"]
    ahead = np.cos(yaw) * (goal[0] - x) + np.sin(yaw) * (goal[1] - y)
    left = -np.sin(yaw) * (goal[0] - x) + np.cos(yaw) * (goal[1] - y)
    expected = np.array([ahead, left, np.hypot(ahead, left)]) / NAV_SCALE_M
    np.testing.assert_allclose(_features(wrapper, second, "target_"), expected, rtol=1e-5, atol=1e-6)
    wrapper.close()


def test_tabletop_observation_tracks_the_instructed_cube():
    wrapper = StateObservation(gym.make(TABLETOP))
    before, _ = wrapper.reset(seed=3)
    assert wrapper.observation_space.contains(before)
    env = wrapper.unwrapped
    np.testing.assert_allclose(before[wrapper.feature_names.index("target_cube_x"):][:3],
                               env.cube_position("cube_a") / TABLE_SCALE_M, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(before[wrapper.feature_names.index("target_square_x"):][:2],
                               env.pad_position("pad_a")[:2] / TABLE_SCALE_M, rtol=1e-5, atol=1e-6)
    adr = env.model.joint("cube_a").qposadr[0]  # move the instructed cube 4 cm along x
    env.data.qpos[adr] += 0.04
    after = wrapper.state()
    assert after[wrapper.feature_names.index("target_cube_x")] == pytest.approx(
        before[wrapper.feature_names.index("target_cube_x")] + 0.04 / TABLE_SCALE_M, abs=1e-5)
    np.testing.assert_array_equal(_features(wrapper, after, "distractor_cube_x"), _features(wrapper, before, "distractor_cube_x"))
    wrapper.close()


@pytest.mark.parametrize("env_id", [NAV, TABLETOP])
def test_the_wrapper_leaves_reward_and_termination_as_the_env_gives_them(env_id):
    """The expert's episode, stepped in the raw env and through the wrapper: same rewards and
    ends, the one reward 1.0 on the terminating success step (so the run must succeed)."""
    raw, wrapped = gym.make(env_id), StateObservation(gym.make(env_id))
    raw.reset(seed=5)
    wrapped.reset(seed=5)
    expert = make_expert(raw)
    raw_steps, wrapped_steps = [], []
    for _ in range(60):
        action = expert.act()[0]
        _, reward, terminated, truncated, info = raw.step(action)
        _, w_reward, w_terminated, w_truncated, w_info = wrapped.step(action)
        raw_steps.append((reward, terminated, truncated, info["success"]))
        wrapped_steps.append((w_reward, w_terminated, w_truncated, w_info["success"]))
        assert w_info["is_success"] == info["success"]
        if terminated or truncated:
            break
    assert wrapped_steps == raw_steps
    assert [r for r, *_ in raw_steps] == [0.0] * (len(raw_steps) - 1) + [1.0]
    raw.close()
    wrapped.close()


def test_state_is_the_same_with_or_without_rendering_the_cameras():
    rendering, blank = make_state_env(NAV, render_cameras=True), make_state_env(NAV)
    a, _ = rendering.reset(seed=11)
    b, _ = blank.reset(seed=11)
    for action in np.random.default_rng(0).uniform(-1, 1, size=(10, 3)).astype(np.float32):
        np.testing.assert_array_equal(a, b)
        a, *_ = rendering.step(action)
        b, *_ = blank.step(action)
    assert rendering.unwrapped.cameras.render(rendering.unwrapped.data)["ego"].any()  # a real frame has colour
    rendering.close()
    blank.close()


def test_training_layout_seeds_are_consecutive_and_below_the_evaluation_seeds():
    envs = [EpisodeSeeds(gym.make(NAV), first=7 + rank, stride=2) for rank in range(2)]
    for env in envs:
        for _ in range(3):
            env.reset()
    assert sorted(envs[0].seeds_used + envs[1].seeds_used) == list(range(7, 13))
    with pytest.raises(ConfigError, match="--seed"):
        train_sb3(NAV, 100, EVAL_SEED_BASE - 50, "unused", num_envs=1, ppo_kwargs=TINY_PPO, progress=False)


@pytest.mark.parametrize("env_id", ["uvla/HighwayParking-v0", "uvla/NoSuchEnv-v0"])
def test_envs_without_a_state_observation_are_refused_naming_the_supported_ones(env_id):
    with pytest.raises(ConfigError) as error:
        make_state_env(env_id)
    assert error.value.field == "--env" and error.value.value == env_id
    assert NAV in str(error.value) and TABLETOP in str(error.value)


class _StillPolicy:
    """Stands in for a VLA ``Policy`` in ``evaluate``: predicts all-zero chunks ``[chunk, c]``."""

    def __init__(self, embodiment: str) -> None:
        body = load_embodiment(embodiment)
        self.chunk = np.zeros((body.chunk_size, body.num_action_channels), np.float32)
        self.processor = SimpleNamespace(chunk_steps=lambda body: body.chunk_size)

    def predict_batch(self, observations):
        return [self.chunk.copy() for _ in observations]


def test_a_tiny_run_writes_uvla_eval_results_plus_the_model_and_a_curve(tmp_path):
    summary = train_sb3(NAV, 200, 0, tmp_path, num_envs=2, episodes=3, curve_every=64, curve_episodes=2,
                        ppo_kwargs=TINY_PPO, progress=False)
    written = json.loads((tmp_path / "results.json").read_text())
    assert written == json.loads(json.dumps(summary))
    # Compare with what uvla eval's runner writes for one episode of the same env.
    reference = evaluate(_StillPolicy("sim_base"), NAV, 1, dataset="sim_base", progress=False)
    assert set(summarize(written["records"])) <= set(written)
    assert set(reference) <= set(written)
    assert set(written) - set(reference) >= {"method", "timesteps", "wall_clock_s"}
    assert set(written["records"][0]) == set(reference["records"][0])
    assert [r["seed"] for r in written["records"]] == [EVAL_SEED_BASE + i for i in range(3)]
    assert written["records"][0]["instruction"] == reference["records"][0]["instruction"]  # the same episode
    assert written["method"] == "sb3-ppo" and written["timesteps"] >= 200 and written["wall_clock_s"] > 0
    assert (tmp_path / "model.zip").stat().st_size > 0
    curve = json.loads((tmp_path / "curve.json").read_text())
    steps = [p["timesteps"] for p in curve["points"]]
    assert steps[0] == 0 and steps[-1] == written["timesteps"] and steps == sorted(steps)
    assert all(p["episodes"] == 2 and 0 <= p["success_rate"] <= 1 for p in curve["points"])


runner = CliRunner()


def test_cli_trains_evaluates_and_prints_the_table(tmp_path):
    result = runner.invoke(app, ["baseline", "sb3", "--env", NAV, "--timesteps", "64", "--episodes", "2",
                                 "--num-envs", "1", "--curve-every", "1000", "--curve-episodes", "1",
                                 "--out", str(tmp_path)])
    assert result.exit_code == 0, result.output
    assert "all" in result.output and "success" in result.output
    written = json.loads((tmp_path / "results.json").read_text())
    assert written["episodes"] == 2 and written["env"] == NAV and written["num_envs"] == 1


@pytest.mark.parametrize(("args", "named"), [
    (["--env", "uvla/NoSuchEnv-v0"], "'--env' has value 'uvla/NoSuchEnv-v0'"),
    (["--env", NAV, "--episodes", "0"], "'--episodes' has value 0"),
    (["--env", NAV, "--split", "test"], "'--split' has value 'test'"),
])
def test_cli_bad_input_is_one_error_line(tmp_path, args, named):
    result = runner.invoke(app, ["baseline", "sb3", *args, "--out", str(tmp_path)])
    assert result.exit_code == 2
    message = " ".join(result.output.split())  # undo rich's wrapping at the console's width
    assert message.startswith("error:") and message.count("error:") == 1 and named in message, result.output
    assert "Traceback" not in result.output


def test_a_tiny_tabletop_run_records_the_tabletop_diagnostics(tmp_path):
    summary = train_sb3(TABLETOP, 64, 0, tmp_path, num_envs=1, episodes=2, curve_every=1000, curve_episodes=1,
                        ppo_kwargs=TINY_PPO, progress=False, split="heldout")
    assert summary["split"] == "heldout" and summary["observation"][:4] == ["hand_x", "hand_y", "hand_z", "gripper_aperture"]
    for record in summary["records"]:
        assert {"cube_to_pad", "hand_to_cube", "cube_height"} <= set(record)
        assert record["decisions"] == 60 or record["success"]  # the tabletop's time limit, unless it succeeded
