"""MuJoCo single-arm tabletop: put a coloured cube on a coloured square, with a distractor of each.

Sized for behaviour cloning of a tiny policy on CPU: two cubes and two squares in clear,
distinct colours, ~25-35 steps per episode at 10 Hz (two or three chunks of 16), actions in
the ``sim_arm`` channels (dx, dy, dz, gripper). The arm is Cartesian, so an EEF delta maps to
joint targets exactly and the scripted expert needs no IK.

A plain reset names ``cube_a`` and ``pad_a`` (the drawn pair). ``reset(options={"target": k})`` names
the k-th (cube, square) combination of the same room instead -- ``(a, a), (a, b), (b, a), (b, b)`` in
that order, keeping those whose colour pair the split admits (``"scope": "all"``: all four) -- so
one room can be asked for each of its tasks (counterfactual evaluation, paired demos).
"""

from __future__ import annotations

from typing import Any

from unified_vla.envs import rendering  # noqa: F401  (sets MUJOCO_GL before mujoco loads)
from unified_vla.envs.base import (AT_NAMED, AT_NOWHERE, AT_OTHER, InstructionSet, TaskEnv, action_space, asset_path,
                                   compose_templates, observation_space, target_options)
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
# The train split's wordings: verb and preposition x the cube as "cube" or "block" x the square as "square" or
# "tile" x polite wrappers (280 templates; the three of before 2026-12-18 among them). The held-out templates'
# "pick up", "drop it" and "belongs" occur in none of them (tests/test_instruction_sets.py).
_TABLETOP_MOVES = ("put {cube} on {pad}", "place {cube} onto {pad}", "move {cube} to {pad}", "set {cube} on {pad}",
                   "put {cube} on top of {pad}", "bring {cube} to {pad}", "carry {cube} over to {pad}",
                   "take {cube} to {pad}", "lay {cube} on {pad}", "get {cube} onto {pad}")
_TABLETOP_CUBES = ("the {cube} cube", "the {cube} block")
_TABLETOP_PADS = ("the {pad} square", "the {pad} tile")
INSTRUCTIONS = InstructionSet(
    train_templates=compose_templates(*(
        move.format(cube=cube, pad=pad) for cube in _TABLETOP_CUBES for pad in _TABLETOP_PADS for move in _TABLETOP_MOVES
    )),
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
CUBES, PADS = ("cube_a", "cube_b"), ("pad_a", "pad_b")
COMBINATIONS = tuple((cube, pad) for cube in CUBES for pad in PADS)  # the room's tasks; (cube_a, pad_a) first
MOVED = 0.02  # m a cube must leave its start by to count as touched (info["at"])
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
        self.target_cube, self.target_pad = "cube_a", "pad_a"  # what the instruction names (a plain reset's)
        self.targets: list[tuple[str, str]] = [COMBINATIONS[0]]  # what a ``target`` option may name (its scope's)
        self.colours: dict[str, str] = {}
        self._cube_start: dict[str, np.ndarray] = {}

    # ---- gymnasium API ------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        target, scope = target_options(options)
        rng = self.np_random
        pair = self._sample_colour_pair()
        # A held-out pair never stands in a train room, not even as a (cube, square) combination nobody names (as
        # CLEVR-CoGenT keeps its held-out combinations out of every training image): were the red cube and the
        # orange square there and never asked together, the image alone would teach "never put red on orange",
        # and a held-out pair would be scored against that learnt aversion rather than on composition.
        def fits(cube: str, pad: str) -> bool:
            return self.split != "train" or (cube, pad) not in INSTRUCTIONS.heldout_pairs
        other_cube = str(rng.choice([c for c in CUBE_COLOURS if c != pair[0] and fits(c, pair[1])]))
        other_pad = str(rng.choice([p for p in PAD_COLOURS
                                    if p != pair[1] and fits(pair[0], p) and fits(other_cube, p)]))
        self.colours = {"cube_a": pair[0], "cube_b": other_cube, "pad_a": pair[1], "pad_b": other_pad}
        # The target only changes the names the instruction uses: every draw below happens as in a plain reset,
        # so the template, the layout and the start are the room's whatever is named.
        self.targets = [(c, p) for c, p in COMBINATIONS
                        if scope == "all" or INSTRUCTIONS.allows(self.split, (self.colours[c], self.colours[p]))]
        self.target_cube, self.target_pad = COMBINATIONS[0] if target is None else self.targets[target % len(self.targets)]
        self.instruction = self._pick_instruction(cube=self.colours[self.target_cube], pad=self.colours[self.target_pad])

        mujoco.mj_resetData(self.model, self.data)
        pads, cubes = self._sample_layout()
        for name, xy in zip(("pad_a", "pad_b"), pads):
            self.model.body(name).pos[:2] = xy
            self.model.geom(name).rgba[:3] = PAD_COLOURS[self.colours[name]]
        for name, xy in zip(("cube_a", "cube_b"), cubes):
            adr = self._cube_qpos[name]
            self.data.qpos[adr : adr + 7] = [xy[0], xy[1], CUBE_HALF, 1, 0, 0, 0]
            self.model.geom(name).rgba[:3] = CUBE_COLOURS[self.colours[name]]
            self._cube_start[name] = np.array([xy[0], xy[1], CUBE_HALF])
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
        return self.placed(self.target_cube, self.target_pad)

    def over(self, cube: str, pad: str) -> bool:
        """The cube's centre over the square (inside it by 1 cm), at any height."""
        return bool(np.all(np.abs(self.cube_position(cube)[:2] - self.pad_position(pad)[:2]) < PAD_HALF - 0.01))

    def placed(self, cube: str, pad: str) -> bool:
        """The task's predicate for one (cube, square): over it, resting on the table, the gripper open."""
        resting = self.cube_position(cube)[2] < CUBE_HALF + 0.006
        return self.over(cube, pad) and resting and self.aperture() > 0.9

    def held(self, cube: str) -> bool:
        """The gripper closed on this cube (the expert's grasp test)."""
        near = np.all(np.abs(self.cube_position(cube) - self.hand_position()) < np.array([0.02, 0.02, 0.03]))
        return bool(near and self.aperture() < 0.85)

    def ending(self, success: bool) -> tuple[str, str]:
        """``(reached, at)`` of the current state: the (cube, square) whose predicate holds ("" none), and where the
        episode is (``AT_*``). Checked in order: a cube over a square (the named pair: at the named target, any
        other: at another object), else a cube in the gripper, else a cube moved off its start by ``MOVED`` (the
        one moved most); else nowhere. What tells "picked the wrong cube" from "fumbled the right one"."""
        named = (self.target_cube, self.target_pad)
        if success:
            return _task_name(self.colours, *named), AT_NAMED
        order = [named] + [c for c in COMBINATIONS if c != named]
        reached = next((_task_name(self.colours, *c) for c in order if self.placed(*c)), "")
        over = [c for c in order if self.over(*c)]
        if over:
            return reached, AT_NAMED if over[0] == named else AT_OTHER
        held = [cube for cube in CUBES if self.held(cube)]
        if held:
            return reached, AT_NAMED if self.target_cube in held else AT_OTHER
        moved = {cube: float(np.linalg.norm(self.cube_position(cube) - self._cube_start[cube])) for cube in CUBES}
        cube = max(moved, key=moved.get)
        if moved[cube] > MOVED:
            return reached, AT_NAMED if cube == self.target_cube else AT_OTHER
        return reached, AT_NOWHERE

    def privileged(self) -> dict[str, Any]:
        return {
            "hand": self.hand_position().copy(),
            "aperture": self.aperture(),
            "cube": self.cube_position(self.target_cube),
            "pad": self.pad_position(self.target_pad),
            "distractor_cube": self.cube_position(self._other_cube()),
        }

    def _other_cube(self) -> str:
        return CUBES[1 - CUBES.index(self.target_cube)]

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
        cube = self.cube_position(self.target_cube)
        reached, at = self.ending(success)
        pair = (self.colours[self.target_cube], self.colours[self.target_pad])
        return {"success": bool(success), "task": self.instruction,
                "cube_to_pad": float(np.linalg.norm(cube[:2] - self.pad_position(self.target_pad)[:2])),
                "hand_to_cube": float(np.linalg.norm(self.hand_position() - cube)),
                "cube_height": float(cube[2] - CUBE_HALF),
                "goal": _task_name(self.colours, self.target_cube, self.target_pad), "targets": len(self.targets),
                "heldout_pair": pair in INSTRUCTIONS.heldout_pairs, "reached": reached, "at": at}


def _task_name(colours: dict[str, str], cube: str, pad: str) -> str:
    return f"{colours[cube]} cube on the {colours[pad]} square"
