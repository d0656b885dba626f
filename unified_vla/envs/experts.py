"""Scripted experts: demonstrations for behaviour cloning and a ceiling for evaluation.

An expert reads the simulator's ground truth (``env.unwrapped.privileged()``), never the
images, and returns an action chunk ``[n, c]`` in the embodiment's native channels. Each
rule is *stateless*: the next action is a function of the current state alone, so the
demonstrations are consistent (the same state always gets the same label), which is what
makes them learnable by a small policy. Chunks longer than one step are planned by rolling
the rule forward on the expert's own kinematic prediction; collection uses the first action
of every chunk (closed loop).
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from unified_vla.errors import ConfigError, unknown_name_error


class Expert:
    """``act(obs) -> float32[n, c]``: the next ``chunk_size`` actions from the current state."""

    def __init__(self, env: gym.Env, chunk_size: int = 1) -> None:
        if chunk_size < 1:
            raise ConfigError("chunk_size", chunk_size, "an expert chunk has at least one step")
        self.env = env.unwrapped
        self.chunk_size = chunk_size

    def act(self, obs: dict[str, Any] | None = None) -> np.ndarray:
        state = self.env.privileged()
        chunk = []
        for _ in range(self.chunk_size):
            action = self.rule(state)
            chunk.append(action)
            state = self.predict(state, action)
        return np.asarray(chunk, dtype=np.float32)

    def rule(self, state: dict[str, Any]) -> np.ndarray:
        raise NotImplementedError

    def predict(self, state: dict[str, Any], action: np.ndarray) -> dict[str, Any]:
        """The state after ``action`` under ideal tracking (for chunks of more than one step)."""
        raise NotImplementedError


def _toward(current: np.ndarray, target: np.ndarray, max_step: float) -> np.ndarray:
    return np.clip(np.asarray(target) - np.asarray(current), -max_step, max_step)


# ---- single-arm tabletop ------------------------------------------------------------------------


class TabletopExpert(Expert):
    """Hover over the cube, descend, close, lift, carry over the square, lower, open."""

    HOVER_Z = 0.09  # grasp-point height for travel: fingers clear a resting cube
    GRASP_Z = 0.025
    PLACE_Z = 0.032
    STEP = 0.04  # m per step, inside the env's 0.05 bound
    XY_TOL = 0.008

    def rule(self, s: dict[str, Any]) -> np.ndarray:
        hand, cube, pad, aperture = s["hand"], s["cube"], s["pad"], s["aperture"]
        near_cube = np.all(np.abs(cube - hand) < np.array([0.02, 0.02, 0.03]))
        grasped = near_cube and 0.5 < aperture < 0.85 and s.get("closing", True)
        if grasped:
            goal_xy = hand[:2] + (pad[:2] - cube[:2])  # carry the cube, not the hand, over the pad
            if np.linalg.norm(pad[:2] - cube[:2]) > self.XY_TOL:
                if hand[2] < self.HOVER_Z - 0.01 and np.linalg.norm(pad[:2] - cube[:2]) > 0.03:
                    return np.array([0.0, 0.0, *_toward(hand[2:], [self.HOVER_Z], self.STEP), 0.0])
                return np.array([*_toward(hand, [*goal_xy, self.HOVER_Z], self.STEP), 0.0])
            if hand[2] > self.PLACE_Z + 0.006:
                return np.array([*_toward(hand, [*goal_xy, self.PLACE_Z], self.STEP), 0.0])
            return np.array([0.0, 0.0, 0.0, 1.0])  # release
        on_pad = np.all(np.abs(cube[:2] - pad[:2]) < 0.03) and cube[2] < 0.04
        if on_pad:  # released: back off upwards with the gripper open
            return np.array([0.0, 0.0, *_toward(hand[2:], [self.HOVER_Z], self.STEP), 1.0])
        xy_error = np.linalg.norm(cube[:2] - hand[:2])
        if xy_error > self.XY_TOL:
            if hand[2] < self.HOVER_Z - 0.01 and xy_error > 0.02:  # never drag sideways low
                return np.array([0.0, 0.0, *_toward(hand[2:], [self.HOVER_Z], self.STEP), 1.0])
            return np.array([*_toward(hand, [*cube[:2], self.HOVER_Z], self.STEP), 1.0])
        if hand[2] > self.GRASP_Z + 0.008:
            return np.array([*_toward(hand, [*cube[:2], self.GRASP_Z], self.STEP), 1.0])
        if aperture < 0.5:  # closed on nothing: open and try again
            return np.array([0.0, 0.0, 0.0, 1.0])
        return np.array([0.0, 0.0, 0.0, 0.0])  # close on the cube

    def predict(self, s: dict[str, Any], action: np.ndarray) -> dict[str, Any]:
        out = dict(s)
        grasped_before = np.all(np.abs(s["cube"] - s["hand"]) < 0.03) and s["aperture"] < 0.85
        out["hand"] = s["hand"] + action[:3]
        out["aperture"] = 0.62 if (action[3] < 0.5 and np.all(np.abs(s["cube"] - s["hand"]) < 0.03)) else (
            1.0 if action[3] >= 0.5 else 0.15
        )
        if grasped_before and action[3] < 0.5:
            out["cube"] = s["cube"] + action[:3]
        elif grasped_before:
            out["cube"] = np.array([*s["cube"][:2], 0.025])
        return out


# ---- registry -----------------------------------------------------------------------------------

EXPERTS: dict[str, type[Expert]] = {
    "TabletopPickPlaceEnv": TabletopExpert,
}


def make_expert(env: gym.Env, chunk_size: int = 1) -> Expert:
    """The scripted expert of an env (made with ``gym.make`` or directly)."""
    name = type(env.unwrapped).__name__
    if name not in EXPERTS:
        raise unknown_name_error("expert", name, EXPERTS)
    return EXPERTS[name](env, chunk_size=chunk_size)


# ---- mobile-base navigation ---------------------------------------------------------------------


class MobileNavExpert(Expert):
    """Turn toward the landmark, drive straight at it, stop inside the success radius."""

    def __init__(self, env: gym.Env, chunk_size: int = 1) -> None:
        super().__init__(env, chunk_size)
        from unified_vla.envs.mobile_nav import MAX_WAYPOINT

        self.max_waypoint = MAX_WAYPOINT * 0.95

    def rule(self, s: dict[str, Any]) -> np.ndarray:
        x, y, yaw = s["pose"]
        gx, gy = s["goal"]
        c, si = np.cos(yaw), np.sin(yaw)
        rel = np.array([c * (gx - x) + si * (gy - y), -si * (gx - x) + c * (gy - y)])  # goal in robot frame
        heading = float(np.arctan2(rel[1], rel[0]))
        distance = float(np.linalg.norm(rel))
        remaining = max(distance - 0.7 * s["success_radius"], 0.0)
        forward = remaining * max(np.cos(heading), 0.0) if abs(heading) < 0.8 else 0.0
        action = np.array([forward, 0.0, heading])
        return np.clip(action, -self.max_waypoint, self.max_waypoint)

    def predict(self, s: dict[str, Any], action: np.ndarray) -> dict[str, Any]:
        x, y, yaw = s["pose"]
        c, si = np.cos(yaw), np.sin(yaw)
        pose = np.array([x + c * action[0] - si * action[1], y + si * action[0] + c * action[1], yaw + action[2]])
        return {**s, "pose": pose}


EXPERTS["MobileNavEnv"] = MobileNavExpert


# ---- dual-arm tabletop --------------------------------------------------------------------------

ARM_STEP = 0.04  # m per step for the dual-arm experts, inside the env's 0.05 bound


def approach_and_grasp(hand: np.ndarray, aperture: float, point: np.ndarray, hover: float = 0.06) -> np.ndarray:
    """One arm's (dx, dy, dz, gripper) toward grasping ``point``: over it, down, close."""
    xy_error = np.linalg.norm(point[:2] - hand[:2])
    hover_z = point[2] + hover
    if xy_error > 0.008:
        if hand[2] < hover_z - 0.01 and xy_error > 0.02:  # lift before travelling sideways
            return np.array([0.0, 0.0, *_toward(hand[2:], [hover_z], ARM_STEP), 1.0])
        return np.array([*_toward(hand, [*point[:2], hover_z], ARM_STEP), 1.0])
    if hand[2] > point[2] + 0.008:
        return np.array([*_toward(hand, point, ARM_STEP), 1.0])
    if aperture < 0.5:  # closed on nothing: open and retry
        return np.array([0.0, 0.0, 0.0, 1.0])
    return np.array([0.0, 0.0, 0.0, 0.0])


def move_to(hand: np.ndarray, target: np.ndarray, gripper: float) -> np.ndarray:
    return np.array([*_toward(hand, target, ARM_STEP), gripper])


def _both(left: np.ndarray, right: np.ndarray) -> np.ndarray:
    return np.concatenate([left, right])


class _BimanualExpert(Expert):
    def predict(self, s: dict[str, Any], action: np.ndarray) -> dict[str, Any]:
        """Ideal tracking of both hands; held objects are not re-predicted (replan each call)."""
        hands = {"left": s["hands"]["left"] + action[0:3], "right": s["hands"]["right"] + action[4:7]}
        return {**s, "hands": hands}


class BimanualHandoverExpert(_BimanualExpert):
    """Giver grasps its end and brings the block to the middle; receiver waits above, then
    grasps the other end; the giver opens."""

    def rule(self, s: dict[str, Any]) -> np.ndarray:
        giver, receiver = s["giver"], s["receiver"]
        hands, apertures, points, holds = s["hands"], s["apertures"], s["grasp_points"], s["holds"]
        handover = s["handover_point"]
        side = -1.0 if giver == "left" else 1.0  # giver's side of the block along x
        offset = np.array([side * 0.045, 0.0, 0.0])
        receiver_wait = handover - offset + [0.0, 0.0, 0.08]
        act: dict[str, np.ndarray] = {}
        if holds[receiver] and holds[giver]:
            act[giver] = np.array([0.0, 0.0, 0.0, 1.0])  # let go
            act[receiver] = np.array([0.0, 0.0, 0.0, 0.0])
        elif holds[receiver]:
            act[giver] = np.array([0.0, 0.0, *_toward(hands[giver][2:], [0.2], ARM_STEP), 1.0])
            act[receiver] = np.array([0.0, 0.0, 0.0, 0.0])
        elif holds[giver]:
            block = s["block"]
            if np.all(np.abs(block - handover) < 0.012):
                act[giver] = np.array([0.0, 0.0, 0.0, 0.0])
                act[receiver] = approach_and_grasp(hands[receiver], apertures[receiver], points[receiver])
            else:
                if hands[giver][2] < handover[2] - 0.01 and np.linalg.norm(block[:2] - handover[:2]) > 0.03:
                    act[giver] = np.array([0.0, 0.0, *_toward(hands[giver][2:], [handover[2]], ARM_STEP), 0.0])
                else:
                    act[giver] = move_to(hands[giver], hands[giver] + (handover - block), 0.0)
                act[receiver] = move_to(hands[receiver], receiver_wait, 1.0)
        else:
            act[giver] = approach_and_grasp(hands[giver], apertures[giver], points[giver])
            act[receiver] = move_to(hands[receiver], receiver_wait, 1.0)
        return _both(act["left"], act["right"])


class BimanualLiftBarExpert(_BimanualExpert):
    """Each arm grasps its end of the bar; once both hold it, both rise together."""

    LIFT_Z = 0.13

    def rule(self, s: dict[str, Any]) -> np.ndarray:
        hands, apertures, points, holds = s["hands"], s["apertures"], s["grasp_points"], s["holds"]
        if holds["left"] and holds["right"]:
            rise = {arm: np.array([0.0, 0.0, *_toward(hands[arm][2:], [self.LIFT_Z], ARM_STEP / 2), 0.0]) for arm in hands}
            return _both(rise["left"], rise["right"])
        act = {}
        for arm in ("left", "right"):
            if holds[arm]:
                act[arm] = np.array([0.0, 0.0, 0.0, 0.0])  # hold and wait for the other arm
            else:
                act[arm] = approach_and_grasp(hands[arm], apertures[arm], points[arm])
        return _both(act["left"], act["right"])


EXPERTS["BimanualHandoverEnv"] = BimanualHandoverExpert
EXPERTS["BimanualLiftBarEnv"] = BimanualLiftBarExpert
