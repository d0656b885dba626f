"""highway-env parking wrapper: contract, non-black frames, waypoint -> control conversion, expert."""

from __future__ import annotations

import os

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import unified_vla.envs  # noqa: F401
from unified_vla.envs.experts import arc_waypoint, make_expert
from unified_vla.envs.highway import waypoint_to_controls

ENV_ID = "uvla/HighwayParking-v0"


@pytest.fixture(scope="module")
def env():
    made = gym.make(ENV_ID)
    yield made
    made.close()


def test_check_env_passes():
    env = gym.make(ENV_ID)  # its own env: check_env's close check quits pygame's display
    check_env(env.unwrapped)
    env.close()


def test_frames_are_rendered_not_black(env):
    obs, _ = env.reset(seed=0)
    image = obs["images"]["bev"]
    assert image.shape == (64, 64, 3) and image.dtype == np.uint8
    assert image.std() > 10 and len(np.unique(image.reshape(-1, 3), axis=0)) > 3
    assert os.environ.get("SDL_VIDEODRIVER") != "dummy"


def test_same_seed_same_episode(env):
    def run(seed):
        expert = make_expert(env)
        obs, _ = env.reset(seed=seed)
        images, actions = [obs["images"]["bev"]], []
        for _ in range(8):
            action = expert.act(obs)[0]
            obs, *_ = env.step(action)
            images.append(obs["images"]["bev"])
            actions.append(action)
        return np.array(images), np.array(actions), obs["instruction"]

    a, b = run(5), run(5)
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_array_equal(a[1], b[1])
    assert a[2] == b[2]


def test_waypoint_conversion_golden_values():
    # straight 2 m in 0.2 s from rest: full throttle, no steering
    np.testing.assert_allclose(waypoint_to_controls(np.array([2.0, 0, 0]), 0.0, 0.2, 5.0, np.pi / 4, 5.0), [1.0, 0.0])
    # at the target speed already: no acceleration
    np.testing.assert_allclose(waypoint_to_controls(np.array([1.0, 0, 0]), 5.0, 0.2, 5.0, np.pi / 4, 5.0), [0.0, 0.0], atol=1e-6)
    # an arc of curvature 0.1: tan(delta) = k L
    arc = arc_waypoint(0.1, 1.0)
    controls = waypoint_to_controls(arc, 5.0, 0.2, 5.0, np.pi / 4, 5.0)
    assert controls[1] == pytest.approx(np.arctan(0.1 * 5.0) / (np.pi / 4), rel=1e-5)
    # reversing keeps the wheel angle of the same circle and brakes / reverses
    back = waypoint_to_controls(-arc * np.array([1, -1, -1]), 0.0, 0.2, 5.0, np.pi / 4, 5.0)
    assert back[0] < 0


def test_rear_axle_follows_the_commanded_curvature(env):
    """The conversion is exact for highway-env's bicycle model: heading changes by k * s per step."""
    env.reset(seed=1)
    inner = env.unwrapped
    curvature, step = 0.08, 0.8
    headings = []
    for _ in range(12):
        env.step(arc_waypoint(curvature, step))
        headings.append(inner.vehicle.heading)
    per_step = np.diff(headings[-5:])
    np.testing.assert_allclose(per_step, curvature * step, rtol=0.03)


def test_expert_parks_on_a_seed(env):
    expert = make_expert(env)
    obs, _ = env.reset(seed=2)
    for _ in range(env.spec.max_episode_steps):
        obs, reward, terminated, truncated, info = env.step(expert.act(obs)[0])
        if terminated or truncated:
            break
    assert info["success"] and reward == 1.0 and not info["collision"]


@pytest.mark.slow
@pytest.mark.parametrize("split", ["train", "heldout"])
def test_expert_success_rate_over_100_seeds(split):
    env = gym.make(ENV_ID, split=split)
    expert = make_expert(env)
    successes = []
    for seed in range(100):
        obs, _ = env.reset(seed=seed)
        while True:
            obs, _, terminated, truncated, info = env.step(expert.act(obs)[0])
            if terminated or truncated:
                break
        successes.append(info["success"])
    env.close()
    assert np.mean(successes) >= 0.95, np.mean(successes)
