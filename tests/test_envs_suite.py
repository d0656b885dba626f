"""The suite as a whole: registration, shipped YAML and MJCF assets, GL backend choice,
vector helper and chunk wrapper, lazy CLI imports."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import yaml

import unified_vla.envs  # noqa: F401
from unified_vla.embodiment import load_embodiment_file
from unified_vla.envs import SUITE, available_envs, suite_spec
from unified_vla.envs.base import ASSETS_DIR
from unified_vla.envs.vector import ChunkedActions, ProgressReward, make_vector_env, reset_envs
from unified_vla.errors import ConfigError

ROOT = Path(__file__).resolve().parents[1]
ENV_PROMPTS = ["sim_arm", "sim_base", "sim_dual_arm", "sim_car", "sumo_car", "sim_diff_drive"]


@pytest.mark.parametrize("name", ENV_PROMPTS)
def test_env_prompt_yamls_validate(name):
    body = load_embodiment_file(ROOT / "prompts" / f"{name}.yaml")
    assert body.name == name and set(body.cameras) <= {"third_person", "cam_wrist", "ego", "cam_left_wrist", "cam_right_wrist", "bev"}


def test_every_suite_id_is_registered_and_implemented():
    assert set(available_envs()) == set(SUITE)
    for env_id, spec in SUITE.items():
        assert gym.spec(env_id).max_episode_steps == spec.max_episode_steps
        assert (ROOT / "prompts" / f"{spec.embodiment}.yaml").is_file()
    with pytest.raises(ConfigError) as err:
        suite_spec("uvla/TabletopPickPlace-v9")
    assert "uvla/TabletopPickPlace-v0" in err.value.suggestions


@pytest.mark.parametrize("env_id", [i for i in SUITE if "Sumo" not in i])
def test_spaces_match_the_embodiment(env_id):
    env = gym.make(env_id)
    body = load_embodiment_file(ROOT / "prompts" / f"{SUITE[env_id].embodiment}.yaml")
    assert env.action_space.shape == (body.num_action_channels,)
    assert env.observation_space["state"].shape == (body.num_state_channels,)
    assert set(env.observation_space["images"].spaces) == set(body.cameras)  # gymnasium sorts Dict keys
    assert env.metadata["render_fps"] == body.control_frequency_hz
    env.close()


def test_shipped_assets_load():
    import mujoco

    scenes = sorted((ASSETS_DIR / "mujoco").glob("*.xml"))
    assert {p.stem for p in scenes} == {"tabletop", "bimanual", "mobile_nav"}
    for scene in scenes:
        model = mujoco.MjModel.from_xml_path(str(scene))
        assert model.vis.quality.shadowsize == 0 and model.vis.global_.offwidth >= 224
    settings = yaml.safe_load((ASSETS_DIR / "highway" / "parking.yaml").read_text())
    assert settings["config"]["offscreen_rendering"] is True and settings["view_metres"] > 0
    import sumolib

    net = sumolib.net.readNet(str(ASSETS_DIR / "sumo" / "grid.net.xml"))
    assert len([e for e in net.getEdges() if not e.getID().startswith(":")]) == 48


@pytest.mark.parametrize("user_choice, expected", [(None, "egl"), ("osmesa", "osmesa")])
def test_gl_backend_defaults_to_egl_and_respects_the_user(user_choice, expected):
    env = {k: v for k, v in os.environ.items() if k != "MUJOCO_GL"}
    if user_choice:
        env["MUJOCO_GL"] = user_choice
    code = "import os, unified_vla.envs.rendering; print(os.environ['MUJOCO_GL'])"
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=60)
    assert out.stdout.strip() == expected, out.stderr


def test_cli_import_stays_light():
    code = "import sys, unified_vla.cli.main; print(sorted(m for m in ('mujoco', 'torch', 'lerobot', 'highway_env', 'libsumo', 'rerun') if m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.stdout.strip() == "[]", out.stdout + out.stderr


def test_chunked_actions_run_a_chunk_per_step():
    env = ChunkedActions(gym.make("uvla/MobileNav-v0"), chunk_size=4)
    assert env.action_space.shape == (4, 3)
    env.reset(seed=0)
    chunk = np.tile(np.array([[0.1, 0.0, 0.0]], np.float32), (4, 1))
    _, reward, terminated, truncated, info = env.step(chunk)
    assert info["chunk_steps"] == 4 and env.unwrapped.odometry()[0] == pytest.approx(0.4, abs=0.02)
    with pytest.raises(ConfigError):
        ChunkedActions(gym.make("uvla/MobileNav-v0"), chunk_size=0)
    env.close()


def test_progress_reward_adds_the_distance_decrease_and_keeps_success():
    """Each chunk's reward is the sparse one plus coef x (distance before - after), summed over the
    chunk's steps (so it telescopes); info["success"] is the env's own, and the same actions give the
    same trajectory with or without the term."""
    coef = 0.5
    shaped = ChunkedActions(ProgressReward(gym.make("uvla/MobileNav-v0"), coef), chunk_size=4)
    sparse = ChunkedActions(gym.make("uvla/MobileNav-v0"), chunk_size=4)
    _, info = shaped.reset(seed=5)
    _, sparse_info = sparse.reset(seed=5)
    before, total, sparse_total = info["distance"], 0.0, 0.0
    rng = np.random.default_rng(0)
    moved = False
    for _ in range(6):
        chunk = rng.uniform(-0.1, 0.2, size=(4, 3)).astype(np.float32)
        _, reward, terminated, truncated, info = shaped.step(chunk)
        _, sparse_reward, *_, sparse_info = sparse.step(chunk)
        assert info["success"] == sparse_info["success"] and info["distance"] == pytest.approx(sparse_info["distance"])
        assert reward == pytest.approx(sparse_reward + coef * (before - info["distance"]), abs=1e-9)
        moved |= abs(before - info["distance"]) > 1e-3
        total, sparse_total, before = total + reward, sparse_total + sparse_reward, info["distance"]
        if terminated or truncated:
            break
    assert moved  # the term was not zero all along
    start = shaped.unwrapped.reset(seed=5)[1]["distance"]
    assert total == pytest.approx(sparse_total + coef * (start - before), abs=1e-9)
    shaped.close(), sparse.close()


@pytest.mark.parametrize("env_id", sorted(SUITE))
def test_an_env_reports_a_goal_distance_exactly_when_its_spec_says_so(env_id):
    """``EnvSpec.goal_distance`` is what lets the progress term be refused before env processes start."""
    env = gym.make(env_id)
    try:
        _, info = env.reset(seed=0)
        _, _, _, _, stepped = env.step(env.action_space.sample())
        assert ("distance" in info, "distance" in stepped) == (suite_spec(env_id).goal_distance,) * 2
    finally:
        env.close()


def test_progress_reward_refuses_an_env_without_a_distance_and_a_bad_coefficient():
    with pytest.raises(ConfigError, match="progress_reward.*distance"):
        ProgressReward(gym.make("uvla/HighwayParking-v0"), 0.5).reset(seed=0)
    with pytest.raises(ConfigError, match="progress_reward"):
        ProgressReward(gym.make("uvla/MobileNav-v0"), 0.0)
    with pytest.raises(ConfigError) as err:
        make_vector_env("uvla/MobileNav-v0", 1, mode="sync", progress_reward=-1.0)
    assert (err.value.field, err.value.value) == ("progress_reward", -1.0)
    with pytest.raises(ConfigError) as err:  # refused before any env process starts
        make_vector_env("uvla/TabletopPickPlace-v0", 2, mode="async", progress_reward=0.5)
    assert err.value.field == "progress_reward" and "uvla/MobileNav-v0" in str(err.value)


def test_vector_env_resets_by_seed_and_carries_expert_actions():
    envs = make_vector_env("uvla/MobileNav-v0", 2, mode="sync", expert=True)
    obs, info = envs.reset(seed=[3, 4])
    single = gym.make("uvla/MobileNav-v0")
    assert obs["instruction"][1] == single.reset(seed=4)[0]["instruction"]
    assert info["expert_action"].shape == (2, 3) and info["expert_plan"].shape == (2, 8, 3)  # sim_base chunk 8
    np.testing.assert_array_equal(info["expert_plan"][:, 0], info["expert_action"])
    stepped, *_ = envs.step(np.full((2, 3), 0.1, np.float32))
    obs, info = reset_envs(envs, np.array([False, True]), [9])
    assert obs["instruction"][1] == single.reset(seed=9)[0]["instruction"]
    np.testing.assert_array_equal(obs["images"]["ego"][0], stepped["images"]["ego"][0])  # env 0 keeps its episode
    envs.close(), single.close()
    with pytest.raises(ConfigError):
        make_vector_env("uvla/MobileNav-v0", 0)
    with pytest.raises(ConfigError):
        make_vector_env("uvla/MobileNav-v0", 2, mode="threads")


def test_mixing_simulators_and_torch_in_one_process():
    """Regression: pygame's quit terminated MuJoCo's EGL display, and importing triton after an
    EGL context existed segfaulted; a process may hold MuJoCo, highway-env and torch together."""
    code = (
        "import gymnasium as gym, unified_vla.envs\n"
        "a = gym.make('uvla/MobileNav-v0'); a.reset(seed=0)\n"
        "h = gym.make('uvla/HighwayParking-v0'); h.reset(seed=0); h.close()\n"
        "b = gym.make('uvla/TabletopPickPlace-v0'); b.reset(seed=0)\n"
        "import torch._dynamo\n"
        "print(a.step(a.action_space.sample())[0]['images']['ego'].std() > 5, b.reset(seed=1)[0]['images']['cam_wrist'].std() > 5)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0 and out.stdout.strip() == "True True", out.stderr[-2000:]


def test_bench_prints_clean_json():
    """stdout is JSON only (libsumo's import notice used to land there)."""
    import json

    out = subprocess.run(
        [sys.executable, str(ROOT / "bench" / "envs.py"), "--envs", "uvla/SumoDrive-v0", "--steps", "6", "--resolutions", "64"],
        capture_output=True, text=True, timeout=180,
    )
    report = json.loads(out.stdout)
    modes = {(r["mode"], r["num_envs"]) for r in report["results"]}
    assert modes == {("single", 1), ("vector", 2)} and all(r["steps_per_s"] > 0 for r in report["results"])


def test_the_eval_replan_interval_is_the_envs_own_or_half_the_chunk():
    """``uvla eval`` and the demo execute this many actions of each chunk before re-planning."""
    tabletop, nav, handover = (suite_spec(f"uvla/{n}-v0") for n in ("TabletopPickPlace", "MobileNav", "BimanualHandover"))
    assert (tabletop.execute_steps(16), nav.execute_steps(8)) == (2, 4)
    assert handover.replan_every is None and handover.execute_steps(16) == 8
    assert tabletop.execute_steps(1) == 1 and handover.execute_steps(1) == 1  # never 0, never past the chunk
