"""SUMO env: contract, determinism, failure signals, one simulation per process, no orphans."""

from __future__ import annotations

import os

import gymnasium as gym
import numpy as np
import psutil
import pytest
from gymnasium.utils.env_checker import check_env

import unified_vla.envs  # noqa: F401
from unified_vla.envs.experts import make_expert
from unified_vla.envs.sumo import SumoDriveEnv, classify_turn, plan_route
from unified_vla.envs.vector import make_vector_env, reset_envs
from unified_vla.errors import ConfigError

ENV_ID = "uvla/SumoDrive-v0"


def children() -> list[psutil.Process]:
    """Processes this test session started, except multiprocessing's resource tracker (one
    shared helper that lives as long as the interpreter and owns no simulation)."""
    out = []
    for process in psutil.Process(os.getpid()).children(recursive=True):
        try:
            if "resource_tracker" not in " ".join(process.cmdline()):
                out.append(process)
        except psutil.NoSuchProcess:
            pass
    return out


@pytest.fixture(scope="session", autouse=True)
def no_orphans_at_the_end():
    before = {p.pid for p in children()}
    yield
    left = [p for p in children() if p.pid not in before and p.is_running() and p.status() != psutil.STATUS_ZOMBIE]
    assert not left, [p.cmdline() for p in left]


@pytest.fixture
def env():
    made = gym.make(ENV_ID)
    yield made
    made.close()


def run_expert(env, seed: int) -> tuple[list[np.ndarray], list[np.ndarray], dict]:
    expert = make_expert(env)
    obs, info = env.reset(seed=seed)
    images, actions = [obs["images"]["bev"]], []
    while True:
        action = expert.act(obs)[0]
        obs, _, terminated, truncated, info = env.step(action)
        images.append(obs["images"]["bev"])
        actions.append(action)
        if terminated or truncated:
            return images, actions, info


def test_check_env_passes():
    made = gym.make(ENV_ID)
    # check_env's render check makes a second env while this one holds libsumo (refused by
    # design), so the render mode is checked on its own below.
    check_env(made.unwrapped, skip_render_check=True)
    made.close()
    rendering = gym.make(ENV_ID, render_mode="rgb_array")
    obs, _ = rendering.reset(seed=0)
    np.testing.assert_array_equal(rendering.render(), obs["images"]["bev"])
    rendering.close()


def test_routes_follow_the_grid_geometry():
    env = SumoDriveEnv()
    net = env.net
    north = net.getEdge("A0A1")  # x = 0, heading north
    assert classify_turn(north, net.getEdge("A1B1")) == "right"
    assert classify_turn(north, net.getEdge("A1A2")) == "straight"
    assert [e.getID() for e in plan_route(north, "right", "second")] == ["A0A1", "A1A2", "A2B2"]
    assert plan_route(north, "left", "first") is None  # the west edge of the town has no left turn
    env.close()


def test_expert_drives_the_route_and_is_deterministic(env):
    first = run_expert(env, seed=3)
    assert first[2]["success"]
    second = run_expert(env, seed=3)
    assert len(first[1]) == len(second[1])
    np.testing.assert_array_equal(np.array(first[1]), np.array(second[1]))
    np.testing.assert_array_equal(first[0][-1], second[0][-1])
    image = first[0][0]
    assert image.shape == (64, 64, 3) and len(np.unique(image.reshape(-1, 3), axis=0)) >= 3  # ground, road, ego


def test_standing_still_times_out_and_driving_off_fails(env):
    obs, _ = env.reset(seed=4)
    for _ in range(env.spec.max_episode_steps):
        obs, reward, terminated, truncated, info = env.step(np.zeros(3, np.float32))
        if terminated or truncated:
            break
    assert truncated and not info["success"] and reward == 0.0
    env.reset(seed=4)
    for _ in range(20):  # full speed with the wheel turned: off the road or into the wrong street
        obs, reward, terminated, truncated, info = env.step(np.array([7.0, 1.5, 0.8], np.float32))
        if terminated:
            break
    assert terminated and not info["success"] and (info["off_road"] or info["wrong_street"] or info["collision"])


def test_second_simulation_in_one_process_is_refused(env):
    env.reset(seed=0)
    other = SumoDriveEnv()
    with pytest.raises(ConfigError) as err:
        other.reset(seed=1)
    assert "subprocesses" in err.value.allowed
    other.close()


def test_vectorised_sumo_runs_in_subprocesses_and_leaves_none_behind():
    before = {p.pid for p in children()}
    envs = make_vector_env(ENV_ID, 2, expert=True)
    workers = [p for p in children() if p.pid not in before]
    assert len(workers) == 2  # one libsumo simulation per worker process
    obs, info = envs.reset(seed=[0, 1])
    assert obs["images"]["bev"].shape == (2, 64, 64, 3)
    obs, reward, terminated, truncated, info = envs.step(info["expert_action"])
    obs, info = reset_envs(envs, np.array([True, False]), [5])
    envs.close()
    for worker in workers:
        worker.wait(timeout=10)
    assert not [p for p in children() if p.pid not in before and p.is_running() and p.status() != psutil.STATUS_ZOMBIE]


@pytest.mark.slow
@pytest.mark.parametrize("split", ["train", "heldout"])
def test_expert_success_rate_over_100_seeds(split):
    made = gym.make(ENV_ID, split=split)
    successes = [run_expert(made, seed)[2]["success"] for seed in range(100)]
    made.close()
    assert np.mean(successes) >= 0.95, np.mean(successes)
