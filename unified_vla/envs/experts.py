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


def integrate_planar_pose(pose: np.ndarray, waypoint: np.ndarray) -> np.ndarray:
    """``(x, y, heading)`` after a ground-frame waypoint ``(dx, dy, dtheta)`` taken in the robot's frame."""
    x, y, heading = pose
    c, si = np.cos(heading), np.sin(heading)
    return np.array([x + c * waypoint[0] - si * waypoint[1], y + si * waypoint[0] + c * waypoint[1], heading + waypoint[2]])


def bearing_and_distance(s: dict[str, Any]) -> tuple[float, float]:
    """The goal's bearing (rad, left positive) and distance (m) from a base's privileged ``pose`` and ``goal``."""
    x, y, yaw = s["pose"]
    gx, gy = s["goal"]
    c, si = np.cos(yaw), np.sin(yaw)
    rel = np.array([c * (gx - x) + si * (gy - y), -si * (gx - x) + c * (gy - y)])  # goal in robot frame
    return float(np.arctan2(rel[1], rel[0])), float(np.linalg.norm(rel))


class MobileNavExpert(Expert):
    """Turn toward the landmark, drive straight at it, stop inside the success radius."""

    def __init__(self, env: gym.Env, chunk_size: int = 1) -> None:
        super().__init__(env, chunk_size)
        from unified_vla.envs.mobile_nav import MAX_WAYPOINT

        self.max_waypoint = MAX_WAYPOINT * 0.95

    def rule(self, s: dict[str, Any]) -> np.ndarray:
        heading, distance = bearing_and_distance(s)
        remaining = max(distance - 0.7 * s["success_radius"], 0.0)
        forward = remaining * max(np.cos(heading), 0.0) if abs(heading) < 0.8 else 0.0
        action = np.array([forward, 0.0, heading])
        return np.clip(action, -self.max_waypoint, self.max_waypoint)

    def predict(self, s: dict[str, Any], action: np.ndarray) -> dict[str, Any]:
        return {**s, "pose": integrate_planar_pose(s["pose"], action)}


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


# ---- cars: Dubins paths ---------------------------------------------------------------------------


def _mod2pi(angle: float) -> float:
    return float(angle % (2 * np.pi))


def _dubins_poses(start: np.ndarray, word: str, lengths, radius: float, spacing: float = 1.0) -> np.ndarray:
    """Poses every ``spacing`` metres along a Dubins path, ``[n, 3]``."""
    poses, pose = [np.asarray(start, dtype=np.float64)], np.asarray(start, dtype=np.float64)
    for letter, length in zip(word, lengths):
        curvature = {"L": 1.0 / radius, "R": -1.0 / radius, "S": 0.0}[letter]
        remaining = length * radius
        while remaining > 1e-9:
            ds = min(spacing, remaining)
            dx, dy, dth = arc_waypoint(curvature, ds)
            c, si = np.cos(pose[2]), np.sin(pose[2])
            pose = np.array([pose[0] + c * dx - si * dy, pose[1] + si * dx + c * dy, pose[2] + dth])
            poses.append(pose)
            remaining -= ds
    return np.array(poses)


def dubins_curvature_at(
    start: np.ndarray, goal: np.ndarray, radius: float, distance: float, inside=None
) -> tuple[float, float]:
    """Shortest Dubins path from pose ``start`` (x, y, heading) to pose ``goal``.

    Returns (curvature of the path ``distance`` metres ahead, total length); curvature > 0 is a
    left turn. Sampling ahead (half a step) instead of at 0 keeps a car on a straight segment
    from chattering between left and right slivers. ``inside(poses) -> bool`` (optional) rejects
    paths that leave the drivable area, unless none stays inside.
    The six words (LSL, RSR, LSR, RSL, RLR, LRL) follow Shkel & Lumelsky's closed forms.
    """
    dx, dy = goal[0] - start[0], goal[1] - start[1]
    d = np.hypot(dx, dy) / radius
    theta = np.arctan2(dy, dx)
    a, b = _mod2pi(start[2] - theta), _mod2pi(goal[2] - theta)
    sa, sb, ca, cb, cab = np.sin(a), np.sin(b), np.cos(a), np.cos(b), np.cos(a - b)
    candidates = []
    p2 = 2 + d * d - 2 * cab + 2 * d * (sa - sb)
    if p2 >= 0:  # LSL
        tmp = np.arctan2(cb - ca, d + sa - sb)
        candidates.append(("LSL", _mod2pi(-a + tmp), np.sqrt(p2), _mod2pi(b - tmp)))
    p2 = 2 + d * d - 2 * cab + 2 * d * (sb - sa)
    if p2 >= 0:  # RSR
        tmp = np.arctan2(ca - cb, d - sa + sb)
        candidates.append(("RSR", _mod2pi(a - tmp), np.sqrt(p2), _mod2pi(-b + tmp)))
    p2 = -2 + d * d + 2 * cab + 2 * d * (sa + sb)
    if p2 >= 0:  # LSR
        p = np.sqrt(p2)
        tmp = np.arctan2(-ca - cb, d + sa + sb) - np.arctan2(-2.0, p)
        candidates.append(("LSR", _mod2pi(-a + tmp), p, _mod2pi(-b + tmp)))
    p2 = -2 + d * d + 2 * cab - 2 * d * (sa + sb)
    if p2 >= 0:  # RSL
        p = np.sqrt(p2)
        tmp = np.arctan2(ca + cb, d - sa - sb) - np.arctan2(2.0, p)
        candidates.append(("RSL", _mod2pi(a - tmp), p, _mod2pi(b - tmp)))
    tmp = (6 - d * d + 2 * cab + 2 * d * (sa - sb)) / 8
    if abs(tmp) <= 1:  # RLR
        p = _mod2pi(2 * np.pi - np.arccos(tmp))
        t = _mod2pi(a - np.arctan2(ca - cb, d - sa + sb) + p / 2)
        candidates.append(("RLR", t, p, _mod2pi(a - b - t + p)))
    tmp = (6 - d * d + 2 * cab + 2 * d * (sb - sa)) / 8
    if abs(tmp) <= 1:  # LRL
        p = _mod2pi(2 * np.pi - np.arccos(tmp))
        t = _mod2pi(-a - np.arctan2(ca - cb, d + sa - sb) + p / 2)
        candidates.append(("LRL", t, p, _mod2pi(b - a - t + p)))
    candidates.sort(key=lambda c: c[1] + c[2] + c[3])
    word, *lengths = candidates[0]
    if inside is not None:
        for candidate in candidates:
            if inside(_dubins_poses(start, candidate[0], candidate[1:], radius)):
                word, *lengths = candidate
                break
    total = sum(lengths) * radius
    travelled = 0.0
    for letter, length in zip(word, lengths):
        travelled += length * radius
        if travelled >= distance:
            return {"L": 1.0 / radius, "R": -1.0 / radius, "S": 0.0}[letter], total
    return 0.0, total


def arc_waypoint(curvature: float, length: float) -> np.ndarray:
    """(dx, dy, dtheta) of driving ``length`` metres (negative: backwards) at ``curvature``."""
    angle = curvature * length
    if abs(curvature) < 1e-9:
        return np.array([length, 0.0, 0.0])
    return np.array([np.sin(angle) / curvature, (1 - np.cos(angle)) / curvature, angle])


class HighwayParkingExpert(Expert):
    """Dubins path (radius 6 m) to a pose 8 m in front of the spot, then straight in and brake."""

    RADIUS = 6.0
    APPROACH = 8.0
    CRUISE = 5.0  # m/s

    def rule(self, s: dict[str, Any]) -> np.ndarray:
        x, y, heading = s["pose"]
        gx, gy, gheading = s["goal"]
        axis = np.array([np.cos(gheading), np.sin(gheading)])  # into the spot, from the aisle
        dt = s["dt"]
        to_goal = np.array([gx - x, gy - y])
        along = float(axis @ to_goal)  # metres still to go along the spot axis
        lateral = float(axis[0] * to_goal[1] - axis[1] * to_goal[0])
        heading_error = float(np.angle(np.exp(1j * (gheading - heading))))
        if abs(lateral) < 2.0 and abs(heading_error) < 1.0 and -0.5 < along < self.APPROACH + 6.0:
            # brake so as to stop on the spot: v = sqrt(2 a d) with a = 2 m/s^2, well inside 5 m/s^2
            step = float(min(self.CRUISE, np.sqrt(2.0 * 2.0 * max(along, 0.0))) * dt)
            # pure pursuit on the spot axis, 4 m ahead: tolerant of the Dubins leg's tracking error
            target = np.array([gx, gy]) - axis * (along - 4.0)  # may lie past the spot: aligns the car
            c, si = np.cos(heading), np.sin(heading)
            rel = np.array([c * (target[0] - x) + si * (target[1] - y), -si * (target[0] - x) + c * (target[1] - y)])
            curvature = 2 * rel[1] / max(rel @ rel, 1e-6)
            return arc_waypoint(curvature, step)
        approach = np.array([gx, gy, gheading]) - np.array([*axis * self.APPROACH, 0.0])
        step = self.CRUISE * dt
        curvature, _ = dubins_curvature_at(np.array([x, y, heading]), approach, self.RADIUS, step / 2, self._inside)
        return arc_waypoint(curvature, step)

    @staticmethod
    def _inside(poses: np.ndarray) -> bool:
        """Rear axle and front bumper (5 m ahead) stay 2 m clear of the lot's walls (|x| 35, |y| 21)."""
        front = poses[:, :2] + 5.0 * np.stack([np.cos(poses[:, 2]), np.sin(poses[:, 2])], axis=1)
        points = np.concatenate([poses[:, :2], front])
        return bool(np.all(np.abs(points[:, 0]) < 33.0) and np.all(np.abs(points[:, 1]) < 19.0))

    def predict(self, s: dict[str, Any], action: np.ndarray) -> dict[str, Any]:
        return {**s, "pose": integrate_planar_pose(s["pose"], action)}


EXPERTS["HighwayParkingEnv"] = HighwayParkingExpert


class SumoDriveExpert(Expert):
    """Pure pursuit along the route's lane centre lines; brake to stop in the goal street's end
    zone and for any car in the corridor ahead."""

    CRUISE = 8.0  # m/s
    LOOKAHEAD = 7.0  # m
    DECELERATION = 3.0  # m/s^2 for the stopping profile

    def rule(self, s: dict[str, Any]) -> np.ndarray:
        x, y, heading = s["pose"]
        path, dt = s["path"], s["dt"]
        position = np.array([x, y])
        segments = np.diff(path, axis=0)
        lengths = np.linalg.norm(segments, axis=1)
        cumulative = np.concatenate([[0.0], np.cumsum(lengths)])
        # closest point on the path, then the point LOOKAHEAD metres further along it
        t = np.clip(np.einsum("ij,ij->i", position - path[:-1], segments) / np.maximum(lengths**2, 1e-9), 0, 1)
        distances = np.linalg.norm(path[:-1] + t[:, None] * segments - position, axis=1)
        i = int(np.argmin(distances))
        along = cumulative[i] + t[i] * lengths[i]
        target_along = min(along + self.LOOKAHEAD, cumulative[-1])
        j = int(np.clip(np.searchsorted(cumulative, target_along) - 1, 0, len(segments) - 1))
        target = path[j] + segments[j] * ((target_along - cumulative[j]) / max(lengths[j], 1e-9))
        c, si = np.cos(heading), np.sin(heading)
        forward, left = np.array([c, si]), np.array([-si, c])
        rel = np.array([(target - position) @ forward, (target - position) @ left])
        curvature = 2 * rel[1] / max(rel @ rel, 1e-6)
        # speed: cruise, brake for the stop point and for traffic ahead
        to_stop = float((s["stop_point"] - position) @ forward) if np.linalg.norm(s["stop_point"] - position) < 30 else np.inf
        speed = min(self.CRUISE, np.sqrt(2 * self.DECELERATION * max(to_stop, 0.0)))
        for other in s["others"]:
            offset = other[:2] - position
            ahead, side = float(offset @ forward), float(offset @ left)
            same_direction = np.cos(other[2] - heading) > 0.5
            if same_direction and -1.0 < ahead < 20.0 and abs(side) < 2.0:
                gap = max(ahead - 8.0, 0.0)  # follow ~8 m behind (front bumper to front bumper)
                speed = min(speed, np.sqrt(2 * self.DECELERATION * gap))
            elif 0.0 < ahead < 9.0 and abs(side) < 2.5:  # anything about to cross our path
                speed = 0.0
        step = speed * dt
        if step < 0.05:
            return np.zeros(3)
        return arc_waypoint(curvature, step)

    def predict(self, s: dict[str, Any], action: np.ndarray) -> dict[str, Any]:
        x, y, heading = s["pose"]
        c, si = np.cos(heading), np.sin(heading)
        return {**s, "pose": np.array([x + c * action[0] - si * action[1], y + si * action[0] + c * action[1], heading + action[2]])}


EXPERTS["SumoDriveEnv"] = SumoDriveExpert


# ---- differential-drive base in the MobileNav room --------------------------------------------------


class DiffDriveNavExpert(Expert):
    """Turn on the spot toward the landmark while it is well off the heading, else drive the arc through it (pure
    pursuit: curvature 2 sin(bearing) / distance), stopping inside the success radius."""

    TURN_IN_PLACE = 0.6  # rad of bearing above which the base only turns

    def __init__(self, env: gym.Env, chunk_size: int = 1) -> None:
        super().__init__(env, chunk_size)
        from unified_vla.envs.mobile_nav_diff_drive import MAX_ARC

        self.max_arc = MAX_ARC * 0.95

    def rule(self, s: dict[str, Any]) -> np.ndarray:
        bearing, distance = bearing_and_distance(s)
        max_forward, max_turn = self.max_arc
        if abs(bearing) > self.TURN_IN_PLACE:
            return np.array([0.0, float(np.clip(bearing, -max_turn, max_turn))])
        forward = min(max(distance - 0.7 * s["success_radius"], 0.0), max_forward)
        curvature = 2.0 * np.sin(bearing) / max(distance, 1e-6)
        if abs(curvature * forward) > max_turn:  # too tight at this length: a shorter arc of the same curvature
            forward = max_turn / abs(curvature)
        return np.array([forward, curvature * forward])

    def predict(self, s: dict[str, Any], action: np.ndarray) -> dict[str, Any]:
        from unified_vla.envs.mobile_nav_diff_drive import integrate_arc

        return {**s, "pose": integrate_arc(s["pose"], action)}


EXPERTS["MobileNavDiffDriveEnv"] = DiffDriveNavExpert
