"""The MobileNav room driven by a differential-drive base: the held-out robot of ``uvla transfer``.

Same room, landmarks, instructions, ego camera, odometry state and success radius as ``uvla/MobileNav-v0``
(``mobile_nav.MobileNavEnv`` runs inside, unchanged), but another body: a base that cannot move sideways. Its action
is one arc per step, ``(forward, turn)`` (metres along the heading, radians of heading change), at 2 Hz, where
``sim_base`` takes holonomic ``(dx, dy, dtheta)`` waypoints at 4 Hz. So its prompt (``prompts/sim_diff_drive.yaml``)
differs from every pretraining embodiment's in its channels (two, not three; the second is a rotation where
sim_base's is a lateral shift), its control frequency and its waypoint convention: what ``uvla transfer`` adapts to
from a few demonstrations. No pretraining mixture lists its data (``recipes.transfer.check_held_out``).

Composition, not a subclass: the room's own env keeps its spaces (sim_base's three channels), this one declares
the embodiment's. One 0.5 s step runs the arc as two 0.25 s chords of it through the room's PD controller
(``MobileNavEnv.step``), the second skipped once the first reached the goal; two chords of one arc end on it, so the
base follows the arc to within their sagitta (< 4 cm at the bounds below).
"""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np

from unified_vla.envs.base import TaskEnv, action_space, observation_space
from unified_vla.envs.mobile_nav import (
    CONTROL_DT,
    INSTRUCTIONS,
    ODOMETRY_BOUND,
    MobileNavEnv,
)
from unified_vla.envs.rendering import DEFAULT_RESOLUTION, RendersCameras
from unified_vla.errors import ConfigError

CHORDS = 2  # room steps (CONTROL_DT each) per arc
STEP_DT = CHORDS * CONTROL_DT  # 0.5 s: 2 Hz, as prompts/sim_diff_drive.yaml says
# |forward| in m and |turn| in rad per step: ~1 m/s and ~1.4 rad/s, inside the room's waypoint bounds per chord
MAX_ARC = np.array([0.5, 0.7])
MAX_EPISODE_STEPS = 20  # 10 s, as MobileNav's 40 steps of 0.25 s


def arc_waypoint(forward: float, turn: float) -> np.ndarray:
    """``(dx, dy, dtheta)`` in the robot frame at the end of an arc of length ``forward`` turning by ``turn``."""
    if abs(turn) < 1e-9:
        return np.array([forward, 0.0, turn])
    radius = forward / turn  # signed; 0 for a turn on the spot
    return np.array([radius * np.sin(turn), radius * (1.0 - np.cos(turn)), turn])


def integrate_arc(pose: np.ndarray, arc: np.ndarray) -> np.ndarray:
    """World ``(x, y, yaw)`` after the arc ``(forward, turn)`` from ``pose``."""
    dx, dy, dtheta = arc_waypoint(float(arc[0]), float(arc[1]))
    x, y, yaw = pose
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([x + c * dx - s * dy, y + s * dx + c * dy, yaw + dtheta])




class MobileNavDiffDriveEnv(RendersCameras, TaskEnv):
    """``uvla/MobileNavDiffDrive-v0``: MobileNav's landmark navigation with (forward, turn) arcs at 2 Hz."""

    embodiment_name = "sim_diff_drive"
    instructions = INSTRUCTIONS
    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["rgb_array"], "render_fps": int(1 / STEP_DT)}

    def __init__(self, resolution: int | tuple[int, int] = DEFAULT_RESOLUTION, split: str = "train",
                 render_mode: str | None = None) -> None:
        super().__init__(split=split, render_mode=render_mode)
        self.room = MobileNavEnv(resolution=resolution, split=split)
        self.resolution = self.room.resolution
        self.cameras, self.data = self.room.cameras, self.room.data  # RendersCameras renders the room's views
        if set(self.embodiment.cameras) != set(self.room.cameras.views):
            raise ConfigError("cameras", list(self.embodiment.cameras), f"the MobileNav room renders {list(self.room.cameras.views)}")
        self.observation_space = observation_space(
            self.embodiment, self.resolution,
            state_low=[-ODOMETRY_BOUND, -ODOMETRY_BOUND, -np.pi], state_high=[ODOMETRY_BOUND, ODOMETRY_BOUND, np.pi],
        )
        self.action_space = action_space(self.embodiment, low=-MAX_ARC, high=MAX_ARC)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        # the room draws everything (layout, start, target, template) from the seed: options as MobileNav's
        obs, info = self.room.reset(seed=seed, options=options)
        self.instruction = self.room.instruction
        return obs, info

    def step(self, action):
        arc = np.clip(np.asarray(action, dtype=np.float64), self.action_space.low, self.action_space.high)
        chord = arc_waypoint(arc[0] / CHORDS, arc[1] / CHORDS)  # [3] the room's (dx, dy, dtheta)
        for _ in range(CHORDS):
            obs, reward, terminated, truncated, info = self.room.step(chord)
            if terminated:
                break
        return obs, reward, terminated, truncated, info

    # ---- the room's task, as MobileNav's -----------------------------------------------------
    def privileged(self) -> dict[str, Any]:
        return self.room.privileged()

    def pose(self) -> np.ndarray:
        return self.room.pose()

    def odometry(self) -> np.ndarray:
        return self.room.odometry()

    def distance_to_goal(self) -> float:
        return self.room.distance_to_goal()

    @property
    def landmarks(self) -> list[dict[str, Any]]:
        return self.room.landmarks

    @property
    def target(self) -> int:
        return self.room.target

    @property
    def targets(self) -> list[int]:
        return self.room.targets
