"""MuJoCo mobile-base navigation: drive to the landmark the instruction names.

A 5 m room, three landmarks (door / pillar / crate) in distinct colours on the far side, the
robot on the near side facing them, so the target is in the ego view from the first frame and
colour alone identifies it. One step executes one (dx, dy, dtheta) waypoint in the robot frame
through a PD controller on the planar joints over 0.25 s. ~15-20 steps an episode (2-3 chunks of 8).
"""

from __future__ import annotations

from typing import Any

from unified_vla.envs import rendering  # noqa: F401  (sets MUJOCO_GL before mujoco loads)
from unified_vla.envs.base import (AT_NAMED, AT_NOWHERE, AT_OTHER, InstructionSet, TaskEnv, action_space, asset_path,
                                   compose_templates, observation_space, target_options)
from unified_vla.envs.rendering import CameraRig, DEFAULT_RESOLUTION, RendersCameras, check_resolution

import mujoco
import numpy as np

COLOURS = {
    "red": (0.9, 0.1, 0.1),
    "green": (0.1, 0.75, 0.2),
    "blue": (0.1, 0.25, 0.95),
    "yellow": (0.95, 0.85, 0.1),
}
KINDS = ("door", "pillar", "crate")
# The train split's wordings: verbs x the landmark named plainly or by its other word x polite wrappers, and
# three goal-first sentences (213 templates). The held-out templates' verbs ("head over", "navigate", "reach") and their "and stop there" occur
# in none of them (tests/test_instruction_sets.py), so a held-out wording is a paraphrase never trained on.
_NAV_VERBS = ("go to", "drive to", "stop next to", "move to", "roll over to", "get to", "make your way to",
              "park next to", "go up to", "drive up to", "stop by", "pull up at", "approach", "find", "go and find")
_NAV_TARGETS = ("the {colour} {kind}", "the {colour} {kind_alt}")
INSTRUCTIONS = InstructionSet(
    train_templates=compose_templates(*(f"{verb} {target}" for target in _NAV_TARGETS for verb in _NAV_VERBS))
    + compose_templates("the {colour} {kind} is your goal", "your goal is the {colour} {kind_alt}",
                        "the {colour} {kind_alt}, go there", wrappers=("{}",)),
    heldout_templates=(
        "head over to the {colour} {kind} and stop there",
        "navigate until you reach the {colour} {kind}",
    ),
    heldout_pairs=frozenset({("red", "crate"), ("green", "door"), ("blue", "pillar"), ("yellow", "crate")}),
    synonyms=(("kind", (("door", "doorway"), ("pillar", "column"), ("crate", "box"))),),
)

CONTROL_DT = 0.25  # s per waypoint (4 Hz, as prompts/sim_base.yaml says)
MAX_WAYPOINT = np.array([0.3, 0.15, 0.4])  # |dx|, |dy| in m, |dtheta| in rad per step
SUCCESS_RADIUS = 0.6  # m between the base centre and the landmark centre
# A failed episode "ended at" the nearest landmark within this (info["at"]): twice the success radius, still well
# short of the >= 2.6 m from any start to any landmark, so a base that never drove ends "nowhere".
NEAR_RADIUS = 2 * SUCCESS_RADIUS
DOOR_X = 2.46  # doors stand against the far (east) wall
NUM_LANDMARKS = 3
ODOMETRY_BOUND = 6.0
MAX_EPISODE_STEPS = 40


def wrap_angle(angle: float) -> float:
    return float((angle + np.pi) % (2 * np.pi) - np.pi)


class MobileNavEnv(RendersCameras, TaskEnv):
    """``uvla/MobileNav-v0``: language-specified landmark navigation from an ego camera."""

    embodiment_name = "sim_base"
    instructions = INSTRUCTIONS
    metadata = {"render_modes": ["rgb_array"], "render_fps": int(1 / CONTROL_DT)}

    def __init__(self, resolution: int | tuple[int, int] = DEFAULT_RESOLUTION, split: str = "train", render_mode: str | None = None) -> None:
        super().__init__(split=split, render_mode=render_mode)
        self.resolution = check_resolution(resolution)
        self.model = mujoco.MjModel.from_xml_path(str(asset_path("mujoco", "mobile_nav.xml")))
        self.data = mujoco.MjData(self.model)
        self._substeps = int(round(CONTROL_DT / self.model.opt.timestep))
        self.cameras = CameraRig(self.model, {"ego": "ego"}, self.resolution)
        self.observation_space = observation_space(
            self.embodiment, self.resolution,
            state_low=[-ODOMETRY_BOUND, -ODOMETRY_BOUND, -np.pi], state_high=[ODOMETRY_BOUND, ODOMETRY_BOUND, np.pi],
        )
        self.action_space = action_space(self.embodiment, low=-MAX_WAYPOINT, high=MAX_WAYPOINT)
        self._qpos = [self.model.joint(n).qposadr[0] for n in ("base_x", "base_y", "base_yaw")]
        self._act = [self.model.actuator(n).id for n in ("base_x", "base_y", "base_yaw")]
        self._geom_rest = {}  # each landmark geom's local position as authored
        for i in range(NUM_LANDMARKS):
            for kind in KINDS:
                name = f"landmark_{i}_{kind}"
                self._geom_rest[name] = self.model.geom(name).pos.copy()
        self.landmarks: list[dict[str, Any]] = []
        self.target = 0
        self.targets: list[int] = [0]  # the landmarks a ``target`` option may name this episode (its scope's)
        self._start = np.zeros(3)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        target, scope = target_options(options)
        rng = self.np_random
        colours = [str(c) for c in rng.permutation(list(COLOURS))[:NUM_LANDMARKS]]
        kinds = [str(KINDS[int(k)]) for k in rng.integers(len(KINDS), size=NUM_LANDMARKS)]
        # A held-out pair never stands in a train room, not even as a distractor (as CLEVR-CoGenT keeps its held-out
        # combinations out of every training image). Were it there and never the target, the image alone would teach
        # "never drive to the blue pillar", and a held-out pair would be scored against that learnt aversion rather
        # than on composition (docs/results.md: 41% on held-out pairs beside 76% on train pairs, same wordings).
        if self.split == "train":
            for i in range(NUM_LANDMARKS):
                while (colours[i], kinds[i]) in INSTRUCTIONS.heldout_pairs:
                    kinds[i] = str(KINDS[int(rng.integers(len(KINDS)))])
        allowed = [i for i in range(NUM_LANDMARKS) if INSTRUCTIONS.allows(self.split, (colours[i], kinds[i]))]
        while not allowed:  # resample the target's kind until the split admits the pair
            kinds[0] = str(KINDS[int(rng.integers(len(KINDS)))])
            allowed = [i for i in range(NUM_LANDMARKS) if INSTRUCTIONS.allows(self.split, (colours[i], kinds[i]))]
        self.target = int(allowed[int(rng.integers(len(allowed)))])
        # Paired demos and counterfactual evaluation: the same room, another landmark. The draw above still
        # happens, so the rest of the room (positions, start pose, template) comes out of the generator unchanged.
        self.targets = allowed if scope == "split" else list(range(NUM_LANDMARKS))
        if target is not None:
            self.target = int(self.targets[target % len(self.targets)])
        ys = self._sample_landmark_ys()
        self.landmarks = []
        for i in range(NUM_LANDMARKS):
            x = DOOR_X if kinds[i] == "door" else float(rng.uniform(1.2, 1.9))
            self.model.body(f"landmark_{i}").pos[:2] = (x, ys[i])
            for kind in KINDS:
                name = f"landmark_{i}_{kind}"
                self.model.geom(name).pos[:] = self._geom_rest[name] if kind == kinds[i] else (0, 0, -5)
                self.model.geom(name).rgba[:3] = COLOURS[colours[i]]
            self.landmarks.append({"colour": colours[i], "kind": kinds[i], "xy": np.array([x, ys[i]])})
        goal = self.landmarks[self.target]
        self.instruction = self._pick_instruction(colour=goal["colour"], kind=goal["kind"])

        mujoco.mj_resetData(self.model, self.data)
        self._start = np.array([rng.uniform(-1.9, -1.4), rng.uniform(-0.8, 0.8), rng.uniform(-0.25, 0.25)])
        self.data.qpos[self._qpos] = self._start
        self.data.ctrl[self._act] = self._start
        mujoco.mj_forward(self.model, self.data)
        return self._observation(), self._info(False)

    def step(self, action):
        waypoint = np.clip(np.asarray(action, dtype=np.float64), self.action_space.low, self.action_space.high)
        x, y, yaw = self.pose()
        c, s = np.cos(yaw), np.sin(yaw)
        target = np.array([x + c * waypoint[0] - s * waypoint[1], y + s * waypoint[0] + c * waypoint[1], yaw + waypoint[2]])
        self.data.ctrl[self._act] = target
        mujoco.mj_step(self.model, self.data, nstep=self._substeps)
        success = self.distance_to_goal() < SUCCESS_RADIUS
        return self._observation(), float(success), bool(success), False, self._info(success)

    # ---- task ---------------------------------------------------------------------------------
    def pose(self) -> np.ndarray:
        """World (x, y, yaw) of the base."""
        return self.data.qpos[self._qpos].copy()

    def goal_xy(self) -> np.ndarray:
        return self.landmarks[self.target]["xy"].copy()

    def distance_to_goal(self) -> float:
        return float(np.linalg.norm(self.pose()[:2] - self.goal_xy()))

    def odometry(self) -> np.ndarray:
        """(x, y, yaw) relative to the start pose, in the start frame."""
        x, y, yaw = self.pose()
        sx, sy, syaw = self._start
        c, s = np.cos(-syaw), np.sin(-syaw)
        dx, dy = x - sx, y - sy
        return np.array([c * dx - s * dy, s * dx + c * dy, wrap_angle(yaw - syaw)])

    def privileged(self) -> dict[str, Any]:
        return {"pose": self.pose(), "goal": self.goal_xy(), "success_radius": SUCCESS_RADIUS}

    def _sample_landmark_ys(self) -> list[float]:
        rng = self.np_random
        while True:
            ys = sorted(rng.uniform(-1.6, 1.6, size=NUM_LANDMARKS))
            if np.min(np.diff(ys)) > 1.1:
                return [float(y) for y in rng.permutation(ys)]

    def _observation(self) -> dict[str, Any]:
        state = np.clip(self.odometry(), self.observation_space["state"].low, self.observation_space["state"].high)
        return {"images": self.cameras.render(self.data), "state": state.astype(np.float32), "instruction": self.instruction}

    def ending(self, success: bool) -> tuple[str, str]:
        """``(reached, at)`` of the current state: the landmark inside the success radius ("" none; the named one
        on success), and where the base is (``AT_*``): at the named landmark, at another (the nearest one within
        ``NEAR_RADIUS``), or nowhere. What tells a failure that went elsewhere from one that stopped short."""
        distances = [float(np.linalg.norm(self.pose()[:2] - lm["xy"])) for lm in self.landmarks]
        nearest = self.target if success else int(np.argmin(distances))
        reached = _name(self.landmarks[nearest]) if distances[nearest] < SUCCESS_RADIUS else ""
        if distances[nearest] >= NEAR_RADIUS:
            return reached, AT_NOWHERE
        return reached, AT_NAMED if nearest == self.target else AT_OTHER

    def _info(self, success: bool) -> dict[str, Any]:
        goal = self.landmarks[self.target]
        reached, at = self.ending(success)
        return {"success": bool(success), "task": self.instruction, "distance": self.distance_to_goal(),
                "goal": _name(goal), "targets": len(self.targets),
                "heldout_pair": (goal["colour"], goal["kind"]) in INSTRUCTIONS.heldout_pairs, "reached": reached, "at": at}


def _name(landmark: dict[str, Any]) -> str:
    return f"{landmark['colour']} {landmark['kind']}"
