"""Vision-language questions about the suite's own rendered views, for ``L_vl`` co-training.

Why: a navigation policy trained on demonstrations alone learns to drive but not *which*
landmark a word names (README, Results): only the first steps of a demonstration depend on that
binding, later ones are "drive at what is ahead". A question about every rendered view — "Where
is the blue door?" -> "to the left" — gives the backbone a dense, clean signal for exactly the
word -> place binding the action expert reads. Views are the env's real ego camera frames, taken
at the start of an episode and after a few noisy expert steps, so they look like what a policy sees.

Only landmarks whose (colour, kind) pair the *train* split may name are asked about, so held-out
instructions stay held out. Each sample is the dict ``unified_vla.data.vl_data`` writes.
"""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np

NAV_VL_KINDS = ("position", "referring", "colour")
NAV_VIEW = "ego"
AHEAD = 0.1  # rad: |bearing| under this is "straight ahead"
IN_VIEW = 0.75  # rad: |bearing| under this is inside the 95-degree ego view (with a margin)


def bearing_word(bearing: float) -> str:
    """``to the left`` / ``straight ahead`` / ``to the right`` (positive bearing = left, robot frame)."""
    if bearing > AHEAD:
        return "to the left"
    if bearing < -AHEAD:
        return "to the right"
    return "straight ahead"


def rank_words(count: int) -> tuple[str, ...]:
    """Names of the left-to-right ranks among ``count`` landmarks in view."""
    return {1: ("the only one in view",), 2: ("the left one", "the right one"),
            3: ("the leftmost one", "the middle one", "the rightmost one")}[count]


def landmark_bearings(pose: np.ndarray, landmarks: list[dict]) -> list[float]:
    """Each landmark's bearing from the base in the robot frame (rad, left positive)."""
    x, y, yaw = pose
    out = []
    for landmark in landmarks:
        dx, dy = landmark["xy"][0] - x, landmark["xy"][1] - y
        out.append(float(np.arctan2(-np.sin(yaw) * dx + np.cos(yaw) * dy, np.cos(yaw) * dx + np.sin(yaw) * dy)))
    return out


def nav_question(landmarks: list[dict], bearings: list[float], kind: str, allowed, rng: np.random.Generator,
                 templates: tuple[str, ...]) -> tuple[str, str] | None:
    """One (question, answer) about the landmarks in view, or None if this view cannot ask ``kind``."""
    from unified_vla.errors import ConfigError

    visible = sorted((i for i, b in enumerate(bearings) if abs(b) < IN_VIEW), key=lambda i: -bearings[i])  # left first
    askable = [i for i in visible if allowed((landmarks[i]["colour"], landmarks[i]["kind"]))]
    if not askable:
        return None
    if kind == "position":
        i = int(rng.choice(askable))
        return f"Where is the {landmarks[i]['colour']} {landmarks[i]['kind']}?", bearing_word(bearings[i])
    if kind == "referring":
        i = int(rng.choice(askable))
        from unified_vla.envs.mobile_nav import INSTRUCTIONS

        instruction = INSTRUCTIONS.format(str(rng.choice(templates)), colour=landmarks[i]["colour"], kind=landmarks[i]["kind"])
        rank = rank_words(len(visible))[visible.index(i)]
        return (f"Which landmark does '{instruction}' refer to?",
                f"the {landmarks[i]['colour']} {landmarks[i]['kind']}, {rank}")
    if kind == "colour":
        if len(visible) < 2:
            return None
        side = int(rng.integers(2))
        i = visible[0] if side == 0 else visible[-1]
        return f"What colour is the {('leftmost', 'rightmost')[side]} landmark?", landmarks[i]["colour"]
    raise ConfigError("kind", kind, f"allowed: {', '.join(NAV_VL_KINDS)}")


def mobile_nav_samples(samples: int, image_size: int = 64, seed: int = 0, max_steps: int = 8,
                       heading_noise: float = 0.3) -> Iterator[dict]:
    """``samples`` VL samples over ``uvla/MobileNav-v0`` ego views, the kinds in turn.

    A view is taken after 0..``max_steps`` expert steps toward the episode's target with Gaussian
    heading noise of ``heading_noise`` rad per step, so the named landmark is seen ahead, beside
    and off-centre, near and far.
    """
    from unified_vla.envs.experts import MobileNavExpert
    from unified_vla.envs.mobile_nav import INSTRUCTIONS, MobileNavEnv

    env = MobileNavEnv(resolution=image_size, split="train")
    expert = MobileNavExpert(env)
    rng = np.random.default_rng([seed, 7])
    made = 0
    while made < samples:
        env.reset(seed=int(rng.integers(2**31 - 1)))
        for _ in range(int(rng.integers(0, max_steps + 1))):
            action = expert.act()[0] + np.array([0.0, 0.0, heading_noise * rng.standard_normal()])
            env.step(action)
        kind = NAV_VL_KINDS[made % len(NAV_VL_KINDS)]
        qa = nav_question(env.landmarks, landmark_bearings(env.pose(), env.landmarks), kind,
                          lambda pair: INSTRUCTIONS.allows("train", pair), rng, INSTRUCTIONS.train_templates)
        if qa is None:
            continue
        image = env.cameras.render(env.data)[NAV_VIEW]
        yield {"images": [image], "views": [NAV_VIEW], "kind": kind, "question": qa[0], "answer": qa[1]}
        made += 1
    env.close()


# ---- single-arm tabletop -------------------------------------------------------------------------

TABLETOP_VL_KINDS = ("position", "reach", "place", "holding")
TABLETOP_VIEWS = ("third_person", "cam_wrist")
NEAR = 0.02  # m: closer than this in x and y counts as "right under the gripper" / "on it"


def _grid_word(xy: np.ndarray, half: float = 0.14) -> str:
    """3 x 3 cells of the table as the third-person camera sees it (image right = +x, far = +y)."""
    column = ("left", "centre", "right")[int(np.clip((xy[0] + half) / (2 * half) * 3, 0, 2))]
    row = ("near", "middle", "far")[int(np.clip((xy[1] + half) / (2 * half) * 3, 0, 2))]
    return "in the middle" if (row, column) == ("middle", "centre") else f"at the {row} {column}"


def direction_word(offset: np.ndarray) -> str:
    """The dominant horizontal direction of ``offset`` (m) in the camera's words."""
    if np.all(np.abs(offset[:2]) < NEAR):
        return "right there"
    if abs(offset[0]) >= abs(offset[1]):
        return "to the right" if offset[0] > 0 else "to the left"
    return "further away" if offset[1] > 0 else "closer"


def tabletop_question(env, kind: str, rng: np.random.Generator) -> tuple[str, str]:
    """One (question, answer) about the arm's current scene (``env`` a ``TabletopPickPlaceEnv``)."""
    from unified_vla.errors import ConfigError

    colours, hand = env.colours, env.hand_position()
    cube_name = str(rng.choice(["cube_a", "cube_b"]))
    cube, colour = env.cube_position(cube_name), colours[cube_name]
    if kind == "position":
        if rng.integers(2):
            pad_name = str(rng.choice(["pad_a", "pad_b"]))
            return f"Where is the {colours[pad_name]} square?", _grid_word(env.pad_position(pad_name)[:2])
        return f"Where is the {colour} cube?", _grid_word(cube[:2])
    if kind == "reach":
        return f"Which way is the {colour} cube from the gripper?", direction_word(cube - hand)
    if kind == "place":  # only (cube, square) pairs the train split may name: held-out pairs stay unseen
        from unified_vla.envs.tabletop import INSTRUCTIONS

        pairs = [(c, p) for c in ("cube_a", "cube_b") for p in ("pad_a", "pad_b")
                 if INSTRUCTIONS.allows("train", (colours[c], colours[p]))]
        cube_name, pad_name = pairs[int(rng.integers(len(pairs)))]  # (cube_a, pad_a) always qualifies
        return (f"Which way is the {colours[pad_name]} square from the {colours[cube_name]} cube?",
                direction_word(env.pad_position(pad_name) - env.cube_position(cube_name)))
    if kind == "holding":  # mostly the target cube, the one the expert picks up, so "yes" is not rare
        cube_name = "cube_a" if rng.random() < 0.75 else "cube_b"
        cube, colour = env.cube_position(cube_name), colours[cube_name]
        held = bool(np.all(np.abs(cube - hand) < np.array([0.02, 0.02, 0.03])) and env.aperture() < 0.85)
        return f"Is the gripper holding the {colour} cube?", "yes" if held else "no"
    raise ConfigError("kind", kind, f"allowed: {', '.join(TABLETOP_VL_KINDS)}")


def tabletop_samples(samples: int, image_size: int = 64, seed: int = 0, max_steps: int = 16,
                     noise: float = 0.01) -> Iterator[dict]:
    """``samples`` VL samples over ``uvla/TabletopPickPlace-v0`` (both camera views), the kinds in turn.

    A scene is taken after 0..``max_steps`` expert steps with Gaussian position noise of ``noise``
    m per step, so the gripper is seen far from, over, holding and releasing the cube.
    """
    from unified_vla.envs.experts import TabletopExpert
    from unified_vla.envs.tabletop import TabletopPickPlaceEnv

    env = TabletopPickPlaceEnv(resolution=image_size, split="train")
    expert = TabletopExpert(env)
    rng = np.random.default_rng([seed, 11])
    for made in range(samples):
        env.reset(seed=int(rng.integers(2**31 - 1)))
        for _ in range(int(rng.integers(0, max_steps + 1))):
            action = expert.act()[0]
            action[:3] += noise * rng.standard_normal(3)
            _, _, terminated, _, _ = env.step(action)
            if terminated:
                break
        kind = TABLETOP_VL_KINDS[made % len(TABLETOP_VL_KINDS)]
        question, answer = tabletop_question(env, kind, rng)
        images = env.cameras.render(env.data)
        yield {"images": [images[v] for v in TABLETOP_VIEWS], "views": list(TABLETOP_VIEWS), "kind": kind,
               "question": question, "answer": answer}
    env.close()
