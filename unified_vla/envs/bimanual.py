"""MuJoCo dual-arm tabletop (ALOHA-like): hand a block from one arm to the other; lift a bar.

Two Cartesian arms share one table (``envs/mujoco/bimanual.xml``), the left one homed at
x < 0 and the right one at x > 0 as the ego camera sees them, plus a wrist camera each. Both
tasks come with a same-shaped distractor in another colour, so the instruction decides which
object to use. Actions: ``sim_dual_arm`` (dx, dy, dz, gripper) per arm.
"""

from __future__ import annotations

from typing import Any

from unified_vla.envs import rendering  # noqa: F401  (sets MUJOCO_GL before mujoco loads)
from unified_vla.envs.base import InstructionSet, TaskEnv, action_space, asset_path, observation_space
from unified_vla.envs.rendering import CameraRig, DEFAULT_RESOLUTION, RendersCameras, check_resolution
from unified_vla.envs.tabletop import CONTROL_DT, MAX_DELTA, CartesianArm

import mujoco
import numpy as np

COLOURS = {
    "red": (0.9, 0.1, 0.1),
    "blue": (0.1, 0.25, 0.95),
    "yellow": (0.95, 0.85, 0.1),
    "green": (0.1, 0.75, 0.2),
}
ARMS = ("left", "right")
ORIGINS = {"left": np.array([-0.2, 0.0, 0.025]), "right": np.array([0.2, 0.0, 0.025])}
WORKSPACES = {
    "left": (np.array([-0.32, -0.2, 0.025]), np.array([0.12, 0.2, 0.275])),
    "right": (np.array([-0.12, -0.2, 0.025]), np.array([0.32, 0.2, 0.275])),
}
HOME = {"left": np.array([-0.2, 0.0, 0.15]), "right": np.array([0.2, 0.0, 0.15])}
HALF_WIDTH = 0.025  # blocks and bars are 5 cm square in section
PARKING = {"block_a": (0.0, 3.0), "block_b": (0.5, 3.0), "bar_a": (0.0, 3.5), "bar_b": (0.8, 3.5)}

HANDOVER_INSTRUCTIONS = InstructionSet(
    train_templates=(
        "hand the {colour} block from the {giver} arm to the {receiver} arm",
        "pass the {colour} block to the {receiver} arm",
        "transfer the {colour} block from the {giver} gripper to the {receiver} gripper",
    ),
    heldout_templates=("give the {colour} block to the {receiver} hand using the {giver} hand",),
    heldout_pairs=frozenset({("red", "right"), ("yellow", "left"), ("green", "right")}),
)
LIFT_INSTRUCTIONS = InstructionSet(
    train_templates=(
        "lift the {colour} bar with both arms",
        "pick up the {colour} bar using both grippers",
        "raise the {colour} bar off the table with two hands",
    ),
    heldout_templates=("hold the {colour} bar up with both arms",),
    heldout_pairs=frozenset({("red", "blue"), ("yellow", "green"), ("green", "red")}),
)


class BimanualEnv(RendersCameras, TaskEnv):
    """Shared scene, arms, cameras and spaces of the two bimanual tasks."""

    embodiment_name = "sim_dual_arm"
    metadata = {"render_modes": ["rgb_array"], "render_fps": int(1 / CONTROL_DT)}
    objects: tuple[str, str] = ("block_a", "block_b")

    def __init__(self, resolution: int | tuple[int, int] = DEFAULT_RESOLUTION, split: str = "train", render_mode: str | None = None) -> None:
        super().__init__(split=split, render_mode=render_mode)
        self.resolution = check_resolution(resolution)
        self.model = mujoco.MjModel.from_xml_path(str(asset_path("mujoco", "bimanual.xml")))
        self.data = mujoco.MjData(self.model)
        self._substeps = int(round(CONTROL_DT / self.model.opt.timestep))
        self.cameras = CameraRig(self.model, {v: v for v in self.embodiment.cameras}, self.resolution)
        self.arms = {
            arm: CartesianArm(self.model, self.data, f"{arm}_", ORIGINS[arm], *WORKSPACES[arm]) for arm in ARMS
        }
        low = [*WORKSPACES["left"][0], 0.0, *WORKSPACES["right"][0], 0.0]
        high = [*WORKSPACES["left"][1], 1.0, *WORKSPACES["right"][1], 1.0]
        self.observation_space = observation_space(self.embodiment, self.resolution, low, high)
        self.action_space = action_space(self.embodiment, [-MAX_DELTA] * 3 + [0.0] + [-MAX_DELTA] * 3 + [0.0], [MAX_DELTA] * 3 + [1.0] + [MAX_DELTA] * 3 + [1.0])
        self._object_qpos = {n: self.model.joint(n).qposadr[0] for n in PARKING}

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        mujoco.mj_resetData(self.model, self.data)
        for name, xy in PARKING.items():
            self._place(name, xy)
        self._setup_task()
        for arm in ARMS:
            self.arms[arm].place(HOME[arm] + np.array([0.0, *self.np_random.uniform(-0.03, 0.03, size=2)]))
        mujoco.mj_forward(self.model, self.data)
        return self._observation(), self._info(False)

    def step(self, action):
        action = np.clip(np.asarray(action, dtype=np.float64), self.action_space.low, self.action_space.high)
        self.arms["left"].command(action[0:3], action[3])
        self.arms["right"].command(action[4:7], action[7])
        mujoco.mj_step(self.model, self.data, nstep=self._substeps)
        success = self.is_success()
        return self._observation(), float(success), success, False, self._info(success)

    # ---- task helpers ---------------------------------------------------------------------
    def _setup_task(self) -> None:
        raise NotImplementedError

    def is_success(self) -> bool:
        raise NotImplementedError

    def object_position(self, name: str) -> np.ndarray:
        adr = self._object_qpos[name]
        return self.data.qpos[adr : adr + 3].copy()

    def holds(self, arm: str, point: np.ndarray) -> bool:
        """The arm's closed fingers are around ``point`` (a grasp point on an object)."""
        near = np.all(np.abs(self.arms[arm].position() - point) < np.array([0.025, 0.02, 0.03]))
        return bool(near and 0.5 < self.arms[arm].aperture() < 0.85)

    def _place(self, name: str, xy, colour: str | None = None) -> None:
        adr = self._object_qpos[name]
        self.data.qpos[adr : adr + 7] = [xy[0], xy[1], HALF_WIDTH, 1, 0, 0, 0]
        if colour is not None:
            self.model.geom(name).rgba[:3] = COLOURS[colour]

    def _pick_colours(self, second: list[str] | None = None) -> tuple[str, str]:
        """(target colour, second attribute) drawn from the pairs the split admits."""
        second = second if second is not None else list(COLOURS)
        pairs = [(c, o) for c in COLOURS for o in second if c != o and self.instructions.allows(self.split, (c, o))]
        return pairs[int(self.np_random.integers(len(pairs)))]

    def _observation(self) -> dict[str, Any]:
        state = np.array([*self.arms["left"].position(), self.arms["left"].aperture(),
                          *self.arms["right"].position(), self.arms["right"].aperture()], dtype=np.float32)
        state = np.clip(state, self.observation_space["state"].low, self.observation_space["state"].high)
        return {"images": self.cameras.render(self.data), "state": state, "instruction": self.instruction}

    def _info(self, success: bool) -> dict[str, Any]:
        return {"success": bool(success), "task": self.instruction}


class BimanualHandoverEnv(BimanualEnv):
    """``uvla/BimanualHandover-v0``: the giver lifts a block by one end, brings it to the middle,
    the receiver grasps the other end, the giver lets go."""

    instructions = HANDOVER_INSTRUCTIONS
    GRASP_OFFSET = 0.045  # m from the block centre along x to each arm's grasp point
    HANDOVER_POINT = np.array([0.0, 0.0, 0.11])  # block centre during the exchange

    def _setup_task(self) -> None:
        rng = self.np_random
        colour, giver = self._pick_colours(second=list(ARMS))
        distractor = str(rng.choice([c for c in COLOURS if c != colour]))
        self.giver, self.receiver = giver, ("right" if giver == "left" else "left")
        side = -1.0 if giver == "left" else 1.0
        x = side * rng.uniform(0.12, 0.2, size=2)
        while True:
            ys = rng.uniform(-0.13, 0.13, size=2)
            if abs(ys[0] - ys[1]) > 0.11:
                break
        self._place("block_a", (x[0], ys[0]), colour)
        self._place("block_b", (x[1], ys[1]), distractor)
        self.instruction = self._pick_instruction(colour=colour, giver=self.giver, receiver=self.receiver)

    def grasp_points(self) -> dict[str, np.ndarray]:
        """Each arm's grasp point on the block: the giver takes its own side's end."""
        block = self.object_position("block_a")
        toward_giver = -1.0 if self.giver == "left" else 1.0
        return {
            self.giver: block + [toward_giver * self.GRASP_OFFSET, 0, 0],
            self.receiver: block - [toward_giver * self.GRASP_OFFSET, 0, 0],
        }

    def is_success(self) -> bool:
        points = self.grasp_points()
        lifted = self.object_position("block_a")[2] > HALF_WIDTH + 0.03
        return bool(lifted and self.holds(self.receiver, points[self.receiver]) and self.arms[self.giver].aperture() > 0.9)

    def privileged(self) -> dict[str, Any]:
        return {
            "hands": {arm: self.arms[arm].position() for arm in ARMS},
            "apertures": {arm: self.arms[arm].aperture() for arm in ARMS},
            "block": self.object_position("block_a"),
            "grasp_points": self.grasp_points(),
            "holds": {arm: self.holds(arm, p) for arm, p in self.grasp_points().items()},
            "giver": self.giver,
            "receiver": self.receiver,
            "handover_point": self.HANDOVER_POINT.copy(),
        }


class BimanualLiftBarEnv(BimanualEnv):
    """``uvla/BimanualLiftBar-v0``: both arms grasp the named bar near its ends and lift it level."""

    instructions = LIFT_INSTRUCTIONS
    GRASP_OFFSET = 0.13
    LIFT_HEIGHT = 0.09  # bar centre above the table for success

    def _setup_task(self) -> None:
        rng = self.np_random
        colour, distractor = self._pick_colours()
        while True:
            ys = rng.uniform(-0.13, 0.13, size=2)
            if abs(ys[0] - ys[1]) > 0.12:
                break
        xs = rng.uniform(-0.04, 0.04, size=2)
        self._place("bar_a", (xs[0], ys[0]), colour)
        self._place("bar_b", (xs[1], ys[1]), distractor)
        self.instruction = self._pick_instruction(colour=colour)

    def grasp_points(self) -> dict[str, np.ndarray]:
        bar = self.object_position("bar_a")
        return {"left": bar - [self.GRASP_OFFSET, 0, 0], "right": bar + [self.GRASP_OFFSET, 0, 0]}

    def is_success(self) -> bool:
        points = self.grasp_points()
        lifted = self.object_position("bar_a")[2] > self.LIFT_HEIGHT
        return bool(lifted and all(self.holds(arm, points[arm]) for arm in ARMS))

    def privileged(self) -> dict[str, Any]:
        points = self.grasp_points()
        return {
            "hands": {arm: self.arms[arm].position() for arm in ARMS},
            "apertures": {arm: self.arms[arm].aperture() for arm in ARMS},
            "bar": self.object_position("bar_a"),
            "grasp_points": points,
            "holds": {arm: self.holds(arm, points[arm]) for arm in ARMS},
        }
