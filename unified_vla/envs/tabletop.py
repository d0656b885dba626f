"""MuJoCo single-arm tabletop: put a coloured cube on a coloured square, with a distractor of each.

Sized for behaviour cloning of a tiny policy on CPU: two cubes and two squares in clear,
distinct colours, ~25-35 steps per episode at 10 Hz (two or three chunks of 16), actions in
the ``sim_arm`` channels (dx, dy, dz, gripper). The arm is Cartesian, so an EEF delta maps to
joint targets exactly and the scripted expert needs no IK.
"""

from __future__ import annotations

from typing import Any

from unified_vla.envs import rendering  # noqa: F401  (sets MUJOCO_GL before mujoco loads)
from unified_vla.envs.base import InstructionSet, TaskEnv, action_space, asset_path, observation_space
from unified_vla.envs.rendering import CameraRig, DEFAULT_RESOLUTION, RendersCameras, check_resolution

import mujoco
import numpy as np

CUBE_COLOURS = {
    "red": (0.9, 0.1, 0.1),
    "blue": (0.1, 0.25, 0.95),
    "yellow": (0.95, 0.85, 0.1),
    "purple": (0.6, 0.15, 0.8),
}
PAD_COLOURS = {
    "green": (0.1, 0.8, 0.2),
    "cyan": (0.1, 0.85, 0.9),
    "orange": (1.0, 0.5, 0.05),
    "white": (0.97, 0.97, 0.97),
}
INSTRUCTIONS = InstructionSet(
    train_templates=(
        "put the {cube} cube on the {pad} square",
        "place the {cube} block onto the {pad} square",
        "move the {cube} cube to the {pad} square",
    ),
    heldout_templates=(
        "pick up the {cube} block and drop it on the {pad} square",
        "the {cube} cube belongs on the {pad} square",
    ),
    heldout_pairs=frozenset({("red", "orange"), ("blue", "white"), ("yellow", "green"), ("purple", "cyan")}),
)

CONTROL_DT = 0.1  # s per env step (10 Hz, as prompts/sim_arm.yaml says)
MAX_DELTA = 0.05  # m per step on each axis
WORKSPACE_LOW = np.array([-0.2, -0.2, 0.025])  # grasp-point bounds (the slide-joint ranges)
WORKSPACE_HIGH = np.array([0.2, 0.2, 0.275])
HAND_ORIGIN = np.array([0.0, 0.0, 0.025])  # world position of the grasp point at zero joints
FINGER_TRAVEL = 0.04  # m; finger joint 0 = open
CUBE_HALF = 0.025
PAD_HALF = 0.05
LAYOUT_HALF = 0.14  # objects spawn in [-LAYOUT_HALF, LAYOUT_HALF]^2
MAX_EPISODE_STEPS = 60


class CartesianArm:
    """One gantry arm of a scene: three slide joints for the grasp point, two fingers.

    ``prefix`` names the joints and actuators (``{prefix}x``, ``{prefix}finger_left``...);
    ``origin`` is the grasp point's world position at zero joints.
    """

    def __init__(self, model: mujoco.MjModel, data: mujoco.MjData, prefix: str, origin, low, high) -> None:
        self.data = data
        self.origin = np.asarray(origin, dtype=np.float64)
        self.low, self.high = np.asarray(low, dtype=np.float64), np.asarray(high, dtype=np.float64)
        self._qpos = [model.joint(f"{prefix}{a}").qposadr[0] for a in ("x", "y", "z")]
        self._fingers = [model.joint(f"{prefix}finger_{s}").qposadr[0] for s in ("left", "right")]
        self._act = [model.actuator(f"{prefix}{a}").id for a in ("x", "y", "z")]
        self._finger_act = [model.actuator(f"{prefix}finger_{s}").id for s in ("left", "right")]

    def position(self) -> np.ndarray:
        return self.data.qpos[self._qpos] + self.origin

    def aperture(self) -> float:
        """0 closed .. 1 open, from the measured finger joints."""
        return float(1.0 - np.mean(self.data.qpos[self._fingers]) / FINGER_TRAVEL)

    def place(self, position) -> None:
        """Teleport (at reset): joints and targets at ``position``, gripper open."""
        joints = np.asarray(position) - self.origin
        self.data.qpos[self._qpos] = joints
        self.data.ctrl[self._act] = joints
        self.data.ctrl[self._finger_act] = 0.0

    def command(self, delta, gripper: float) -> None:
        """Target = measured grasp point + delta (clipped to the workspace); gripper aperture."""
        target = np.clip(self.position() + np.asarray(delta), self.low, self.high)
        self.data.ctrl[self._act] = target - self.origin
        self.data.ctrl[self._finger_act] = (1.0 - float(gripper)) * FINGER_TRAVEL


class TabletopPickPlaceEnv(RendersCameras, TaskEnv):
    """``uvla/TabletopPickPlace-v0``: instruction-conditioned pick and place with distractors."""

    embodiment_name = "sim_arm"
    instructions = INSTRUCTIONS
    metadata = {"render_modes": ["rgb_array"], "render_fps": int(1 / CONTROL_DT)}

    def __init__(self, resolution: int | tuple[int, int] = DEFAULT_RESOLUTION, split: str = "train", render_mode: str | None = None) -> None:
        super().__init__(split=split, render_mode=render_mode)
        self.resolution = check_resolution(resolution)
        self.model = mujoco.MjModel.from_xml_path(str(asset_path("mujoco", "tabletop.xml")))
        self.data = mujoco.MjData(self.model)
        self._substeps = int(round(CONTROL_DT / self.model.opt.timestep))
        self.cameras = CameraRig(self.model, {v: v for v in self.embodiment.cameras}, self.resolution)
        self.observation_space = observation_space(
            self.embodiment, self.resolution,
            state_low=[*WORKSPACE_LOW, 0.0], state_high=[*WORKSPACE_HIGH, 1.0],
        )
        self.action_space = action_space(self.embodiment, low=[-MAX_DELTA] * 3 + [0.0], high=[MAX_DELTA] * 3 + [1.0])
        self.arm = CartesianArm(self.model, self.data, "arm_", HAND_ORIGIN, WORKSPACE_LOW, WORKSPACE_HIGH)
        self._cube_qpos = {n: self.model.joint(n).qposadr[0] for n in ("cube_a", "cube_b")}
        self.target_cube = "cube_a"  # the env always names cube_a / pad_a as the target
        self.colours: dict[str, str] = {}

    # ---- gymnasium API ------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        rng = self.np_random
        pair = self._sample_colour_pair()
        other_cube = str(rng.choice([c for c in CUBE_COLOURS if c != pair[0]]))
        other_pad = str(rng.choice([p for p in PAD_COLOURS if p != pair[1]]))
        self.colours = {"cube_a": pair[0], "cube_b": other_cube, "pad_a": pair[1], "pad_b": other_pad}
        self.instruction = self._pick_instruction(cube=pair[0], pad=pair[1])

        mujoco.mj_resetData(self.model, self.data)
        pads, cubes = self._sample_layout()
        for name, xy in zip(("pad_a", "pad_b"), pads):
            self.model.body(name).pos[:2] = xy
            self.model.geom(name).rgba[:3] = PAD_COLOURS[self.colours[name]]
        for name, xy in zip(("cube_a", "cube_b"), cubes):
            adr = self._cube_qpos[name]
            self.data.qpos[adr : adr + 7] = [xy[0], xy[1], CUBE_HALF, 1, 0, 0, 0]
            self.model.geom(name).rgba[:3] = CUBE_COLOURS[self.colours[name]]
        start = np.array([*rng.uniform(-0.05, 0.05, size=2), rng.uniform(0.1, 0.14)])
        self.arm.place(start)
        mujoco.mj_forward(self.model, self.data)
        return self._observation(), self._info(success=False)

    def step(self, action):
        action = np.clip(np.asarray(action, dtype=np.float64), self.action_space.low, self.action_space.high)
        self.arm.command(action[:3], action[3])
        mujoco.mj_step(self.model, self.data, nstep=self._substeps)
        success = self.is_success()
        return self._observation(), float(success), success, False, self._info(success)

    # ---- task ---------------------------------------------------------------------------------
    def hand_position(self) -> np.ndarray:
        return self.arm.position()

    def aperture(self) -> float:
        return self.arm.aperture()

    def cube_position(self, name: str) -> np.ndarray:
        adr = self._cube_qpos[name]
        return self.data.qpos[adr : adr + 3].copy()

    def pad_position(self, name: str) -> np.ndarray:
        return np.array([*self.model.body(name).pos[:2], 0.0])

    def is_success(self) -> bool:
        cube, pad = self.cube_position("cube_a"), self.pad_position("pad_a")
        on_pad = bool(np.all(np.abs(cube[:2] - pad[:2]) < PAD_HALF - 0.01))
        resting = cube[2] < CUBE_HALF + 0.006
        released = self.aperture() > 0.9
        return on_pad and resting and released

    def privileged(self) -> dict[str, Any]:
        return {
            "hand": self.hand_position().copy(),
            "aperture": self.aperture(),
            "cube": self.cube_position("cube_a"),
            "pad": self.pad_position("pad_a"),
            "distractor_cube": self.cube_position("cube_b"),
        }

    def _sample_colour_pair(self) -> tuple[str, str]:
        pairs = [(c, p) for c in CUBE_COLOURS for p in PAD_COLOURS if INSTRUCTIONS.allows(self.split, (c, p))]
        return pairs[int(self.np_random.integers(len(pairs)))]

    def _sample_layout(self) -> tuple[list[np.ndarray], list[np.ndarray]]:
        """Two pads apart, then two cubes off the pads and apart, all by rejection sampling."""
        rng = self.np_random
        while True:
            pads = [rng.uniform(-LAYOUT_HALF, LAYOUT_HALF, size=2) for _ in range(2)]
            if np.max(np.abs(pads[0] - pads[1])) < 2 * PAD_HALF + 0.02:
                continue
            cubes = [rng.uniform(-LAYOUT_HALF, LAYOUT_HALF, size=2) for _ in range(2)]
            if np.linalg.norm(cubes[0] - cubes[1]) < 0.12:
                continue
            if any(np.max(np.abs(c - p)) < PAD_HALF + CUBE_HALF + 0.02 for c in cubes for p in pads):
                continue
            return pads, cubes

    # ---- observation --------------------------------------------------------------------------
    def _observation(self) -> dict[str, Any]:
        state = np.array([*self.hand_position(), self.aperture()], dtype=np.float32)
        state = np.clip(state, self.observation_space["state"].low, self.observation_space["state"].high)
        return {"images": self.cameras.render(self.data), "state": state, "instruction": self.instruction}

    def _info(self, success: bool) -> dict[str, Any]:
        cube = self.cube_position("cube_a")
        return {"success": bool(success), "task": self.instruction,
                "cube_to_pad": float(np.linalg.norm(cube[:2] - self.pad_position("pad_a")[:2])),
                "hand_to_cube": float(np.linalg.norm(self.hand_position() - cube)),
                "cube_height": float(cube[2] - CUBE_HALF)}
