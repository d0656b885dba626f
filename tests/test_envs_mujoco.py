"""MuJoCo envs of the suite: API contract, determinism, splits, expert success."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import unified_vla.envs  # noqa: F401  (registers the ids)
from unified_vla.action_space import pack_actions, unpack_actions
from unified_vla.embodiment import load_embodiment
from unified_vla.envs.base import execute_chunk
from unified_vla.envs.experts import make_expert
from unified_vla.errors import ConfigError

MUJOCO_ENVS = ["uvla/TabletopPickPlace-v0", "uvla/MobileNav-v0", "uvla/BimanualHandover-v0", "uvla/BimanualLiftBar-v0",
               "uvla/MobileNavDiffDrive-v0"]


def rollout(env: gym.Env, seed: int, max_steps: int = 200) -> tuple[list[np.ndarray], list[np.ndarray], bool]:
    """Expert episode: (first-view images, actions, success)."""
    expert = make_expert(env)
    obs, info = env.reset(seed=seed)
    view = next(iter(obs["images"]))
    images, actions = [obs["images"][view]], []
    for _ in range(max_steps):
        action = expert.act(obs)[0]
        obs, reward, terminated, truncated, info = env.step(action)
        images.append(obs["images"][view])
        actions.append(action)
        if terminated or truncated:
            break
    return images, actions, bool(info["success"])


@pytest.fixture(scope="module", params=MUJOCO_ENVS)
def env(request):
    made = gym.make(request.param)
    yield made
    made.close()


def test_check_env_passes(env):
    checked = gym.make(env.spec.id)
    check_env(checked.unwrapped, skip_render_check=False)
    checked.close()


def test_observation_layout_matches_the_embodiment(env):
    body = load_embodiment(env.unwrapped.embodiment_name)
    obs, info = env.reset(seed=0)
    assert set(obs["images"]) == set(body.cameras)
    for image in obs["images"].values():
        assert image.shape == (64, 64, 3) and image.dtype == np.uint8
        assert image.std() > 5  # something was rendered, not a blank buffer
    assert obs["state"].shape == (body.num_state_channels,) and obs["state"].dtype == np.float32
    assert env.action_space.shape == (body.num_action_channels,)
    assert isinstance(obs["instruction"], str) and obs["instruction"] == info["task"]
    assert info["success"] is False


def test_actions_pack_into_the_unified_space(env):
    body = load_embodiment(env.unwrapped.embodiment_name)
    chunk = make_expert(env, chunk_size=5).act(env.reset(seed=1)[0])  # [5, c]
    assert chunk.shape == (5, body.num_action_channels)
    assert np.all(chunk >= env.action_space.low - 1e-6) and np.all(chunk <= env.action_space.high + 1e-6)
    actions, mask = pack_actions(chunk, horizon=16, action_dim=32)
    assert mask.sum() == 5 * body.num_action_channels
    np.testing.assert_array_equal(unpack_actions(actions, body.num_action_channels, steps=5), chunk)
    assert not actions[5:].any() and not actions[:, body.num_action_channels :].any()


def test_same_seed_same_episode(env):
    first = rollout(env, seed=7)
    second = rollout(env, seed=7)
    assert len(first[0]) == len(second[0])
    for a, b in zip(first[0], second[0]):
        np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(np.array(first[1]), np.array(second[1]))
    other = env.reset(seed=8)[0]["images"]
    assert any(not np.array_equal(other[v], env.reset(seed=7)[0]["images"][v]) for v in other)


def test_expert_succeeds_and_reward_is_sparse(env):
    expert = make_expert(env)
    obs, _ = env.reset(seed=3)
    rewards = []
    for _ in range(env.spec.max_episode_steps):
        obs, reward, terminated, truncated, info = env.step(expert.act(obs)[0])
        rewards.append(reward)
        if terminated or truncated:
            break
    assert terminated and info["success"]
    assert rewards[-1] == 1.0 and all(r == 0.0 for r in rewards[:-1])


def test_execute_chunk_stops_at_episode_end(env):
    obs, _ = env.reset(seed=4)
    chunk = np.zeros((env.spec.max_episode_steps + 10, env.action_space.shape[0]), np.float32)
    *_, truncated, _, steps = execute_chunk(env, chunk)
    assert truncated and steps == env.spec.max_episode_steps


@pytest.mark.parametrize("env_id", MUJOCO_ENVS)
def test_heldout_split_uses_unseen_instructions(env_id):
    train, heldout = gym.make(env_id), gym.make(env_id, split="heldout")
    train_tasks = {train.reset(seed=s)[0]["instruction"] for s in range(30)}
    heldout_tasks = {heldout.reset(seed=s)[0]["instruction"] for s in range(30)}
    assert train_tasks.isdisjoint(heldout_tasks)
    prefixes = {t.split()[0] for t in train.unwrapped.instructions.heldout_templates}
    assert all(task.split()[0] in prefixes for task in heldout_tasks)
    train.close(), heldout.close()


@pytest.mark.parametrize("resolution", [64, 224])
def test_resolution_is_configurable(resolution):
    env = gym.make("uvla/TabletopPickPlace-v0", resolution=resolution)
    obs, _ = env.reset(seed=0)
    assert obs["images"]["cam_wrist"].shape == (resolution, resolution, 3)
    env.close()


@pytest.mark.parametrize("kwargs, field", [({"resolution": 32}, "resolution"), ({"split": "test"}, "split")])
def test_bad_arguments_raise_config_error(kwargs, field):
    with pytest.raises(ConfigError) as err:
        gym.make("uvla/MobileNav-v0", **kwargs)
    assert err.value.field == field


def test_tabletop_expert_really_lifts_the_cube():
    """The grasp is physical: mid-episode the target cube is off the table, in the fingers."""
    env = gym.make("uvla/TabletopPickPlace-v0")
    expert = make_expert(env)
    obs, _ = env.reset(seed=11)
    heights = []
    for _ in range(60):
        obs, _, terminated, truncated, _ = env.step(expert.act(obs)[0])
        heights.append(env.unwrapped.cube_position("cube_a")[2])
        if terminated or truncated:
            break
    assert max(heights) > 0.07 and heights[-1] < 0.03
    env.close()


@pytest.mark.slow
@pytest.mark.parametrize("env_id", MUJOCO_ENVS)
@pytest.mark.parametrize("split", ["train", "heldout"])
def test_expert_success_rate_over_100_seeds(env_id, split):
    env = gym.make(env_id, split=split)
    successes = [rollout(env, seed=seed)[2] for seed in range(100)]
    env.close()
    assert np.mean(successes) >= 0.95, f"{env_id} {split}: {np.mean(successes):.2f}"


def test_mobile_nav_target_option_keeps_the_layout_and_changes_the_goal():
    """``reset(options={"target": k})``: the same room and start, driven to another landmark
    (paired demonstrations: one first image, several instructions, several first actions)."""
    from unified_vla.envs.mobile_nav import MobileNavEnv

    env = MobileNavEnv()
    paired = 0
    for seed in range(6):
        layouts, goals = [], set()
        for k in range(3):
            obs, _ = env.reset(seed=seed, options={"target": k})
            layouts.append(([tuple(l["xy"]) for l in env.landmarks], tuple(env.pose()), obs["images"]["ego"].copy()))
            goal = env.landmarks[env.target]
            assert env.instructions.allows("train", (goal["colour"], goal["kind"]))
            kind_words = (goal["kind"], env.instructions.format("{kind_alt}", kind=goal["kind"]))
            assert goal["colour"] in obs["instruction"] and any(w in obs["instruction"] for w in kind_words)
            goals.add(env.target)
        assert all(l[0] == layouts[0][0] and l[1] == layouts[0][1] for l in layouts)
        assert all(np.array_equal(l[2], layouts[0][2]) for l in layouts)  # the same first image
        paired += len(goals) >= 2
    assert paired >= 3  # most rooms hold two or more landmarks the train split may name
    env.close()
