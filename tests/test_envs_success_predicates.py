"""Each env's success predicate, case by case: the scene is set by hand (joint positions written
directly), so every negative case -- the wrong object in place, the right one held above its goal,
the gripper still closed, the wrong landmark reached -- is checked beside its positive control.
The expert-success tests only ever show the predicate firing; these show it refusing."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import unified_vla.envs  # noqa: F401  (registers the ids)
from unified_vla.envs import rendering  # noqa: F401, I001  (sets MUJOCO_GL before mujoco loads)
import mujoco  # noqa: E402, I001
from unified_vla.envs.tabletop import CUBE_HALF, FINGER_TRAVEL


def make(env_id: str, seed: int = 0):
    env = gym.make(env_id).unwrapped
    env.reset(seed=seed)
    return env


def set_free_body(env, joint: str, xyz) -> None:
    adr = env.model.joint(joint).qposadr[0]
    env.data.qpos[adr : adr + 7] = [*xyz, 1, 0, 0, 0]


def set_aperture(env, prefix: str, aperture: float) -> None:
    """0 closed .. 1 open: each finger joint at (1 - aperture) x its travel."""
    for side in ("left", "right"):
        env.data.qpos[env.model.joint(f"{prefix}finger_{side}").qposadr[0]] = (1.0 - aperture) * FINGER_TRAVEL


@pytest.fixture
def tabletop():
    env = make("uvla/TabletopPickPlace-v0", seed=4)
    yield env
    env.close()


def tabletop_scene(env, cube_on: str | None, other_on: str | None = None, height: float = 0.0, aperture: float = 1.0):
    """cube_a (the named cube) centred on ``cube_on`` (a pad) at ``height`` above resting, or parked."""
    pads = {name: env.model.body(name).pos[:2].copy() for name in ("pad_a", "pad_b")}
    park = {"cube_a": (0.17, 0.17), "cube_b": (-0.17, -0.17)}
    for cube, where, lift in (("cube_a", cube_on, height), ("cube_b", other_on, 0.0)):
        xy = pads[where] if where else park[cube]
        set_free_body(env, cube, (xy[0], xy[1], CUBE_HALF + lift))
    set_aperture(env, "arm_", aperture)
    mujoco.mj_forward(env.model, env.data)
    assert env.aperture() == pytest.approx(aperture)
    return bool(env.is_success())


def test_tabletop_success_needs_the_named_cube_resting_on_the_named_pad_released(tabletop):
    assert tabletop_scene(tabletop, cube_on="pad_a") is True  # positive control
    assert tabletop_scene(tabletop, cube_on=None, other_on="pad_a") is False  # the wrong cube on the pad
    assert tabletop_scene(tabletop, cube_on="pad_b") is False  # the named cube on the wrong pad
    assert tabletop_scene(tabletop, cube_on="pad_a", height=0.04) is False  # held above the pad
    assert tabletop_scene(tabletop, cube_on="pad_a", aperture=0.3) is False  # gripper still closed on it
    assert tabletop_scene(tabletop, cube_on="pad_a", aperture=0.85) is False  # not fully released (> 0.9)


def test_tabletop_success_reaches_the_info_and_reward(tabletop):
    tabletop_scene(tabletop, cube_on="pad_a", other_on="pad_b")
    _, reward, terminated, _, info = tabletop.step(np.array([0.0, 0.0, 0.0, 1.0]))  # hold still, open
    assert (reward, terminated, info["success"]) == (1.0, True, True)
    tabletop_scene(tabletop, cube_on=None, other_on="pad_a")
    _, reward, terminated, _, info = tabletop.step(np.array([0.0, 0.0, 0.0, 1.0]))
    assert (reward, terminated, info["success"]) == (0.0, False, False)


def nav_step_at(env, xy) -> tuple[float, bool, dict]:
    """Teleport the base to ``xy`` (held there by its PD targets) and take one zero-waypoint step."""
    adr = [env.model.joint(n).qposadr[0] for n in ("base_x", "base_y", "base_yaw")]
    act = [env.model.actuator(n).id for n in ("base_x", "base_y", "base_yaw")]
    pose = np.array([xy[0], xy[1], 0.0])
    env.data.qpos[adr] = pose
    env.data.qvel[:] = 0.0
    env.data.ctrl[act] = pose
    mujoco.mj_forward(env.model, env.data)
    _, reward, terminated, _, info = env.step(np.zeros(3, np.float32))
    return reward, terminated, info


def test_mobile_nav_success_is_the_named_landmark_not_any_landmark():
    env = make("uvla/MobileNav-v0", seed=2)
    near = np.array([-0.3, 0.0])  # 0.3 m in front of a landmark (the success radius is 0.6 m)
    for i, landmark in enumerate(env.landmarks):
        reward, terminated, info = nav_step_at(env, landmark["xy"] + near)
        expected = i == env.target
        assert (reward, terminated, info["success"]) == (float(expected), expected, expected), (i, env.target)
    reward, _, info = nav_step_at(env, env.landmarks[env.target]["xy"] + np.array([-1.0, 0.0]))  # 1 m short
    assert reward == 0.0 and info["success"] is False
    env.close()


def liftbar_scene(env, bar: str = "bar_a", height: float = 0.12, apertures=(0.7, 0.7), at_bar: str | None = None):
    """``bar`` lifted to ``height`` (its centre), both hands at the grasp points of ``at_bar``."""
    from unified_vla.envs.bimanual import HALF_WIDTH

    other = "bar_b" if bar == "bar_a" else "bar_a"
    set_free_body(env, bar, (0.0, 0.05, height))
    set_free_body(env, other, (0.0, -0.12, HALF_WIDTH))
    centre = env.object_position(at_bar or bar)
    for arm, sign, aperture in (("left", -1.0, apertures[0]), ("right", 1.0, apertures[1])):
        env.arms[arm].place(centre + [sign * env.GRASP_OFFSET, 0.0, 0.0])
        set_aperture(env, f"{arm}_", aperture)
    mujoco.mj_forward(env.model, env.data)
    return bool(env.is_success())


def test_bimanual_lift_needs_the_named_bar_up_and_held_by_both_hands():
    env = make("uvla/BimanualLiftBar-v0", seed=1)
    assert liftbar_scene(env) is True  # positive control: bar_a at 12 cm, both fingers around its ends
    assert liftbar_scene(env, bar="bar_b") is False  # the wrong bar lifted and held
    assert liftbar_scene(env, height=0.06) is False  # held but below the lift height (0.09)
    assert liftbar_scene(env, apertures=(0.7, 1.0)) is False  # the right hand open
    assert liftbar_scene(env, apertures=(0.2, 0.7)) is False  # the left hand clenched past the bar
    env.close()
