"""Vision-language auxiliary data for ``L_vl``: rendered scenes with questions and answers.

Why: heavy action co-training can make the backbone forget how to see and reason, so CPT and
SFT keep a next-token loss on VL data. Until the simulation suite's envs can be rendered here,
the generator draws scenes of its own: a tabletop seen from above with coloured cubes and balls
on a 3 x 3 grid of cells (so "top left" and "in the middle" are unambiguous). Questions are
about colours, positions, counts and which object an instruction refers to; answers are short
text. Captions of what the arm did show two images, before and after one object was moved
("it moved the red cube from the top left to the middle"). It is clearly synthetic
(``uvla_vl.json`` says so) and small on purpose.

Format (a folder): ``uvla_vl.json`` (metadata) and ``data/`` (a Hugging Face ``datasets``
Arrow table with columns ``images`` (list), ``views`` (list), ``kind``, ``question``, ``answer``).
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from unified_vla.action_space import DEFAULT_ACTION_DIM, DEFAULT_HORIZON
from unified_vla.errors import ConfigError

VL_FORMAT = "uvla-vl-v1"
VL_INFO_FILE = "uvla_vl.json"
VL_KINDS = ("colour", "position", "count", "referring", "caption")
VL_VIEW = "third_person"

COLOURS = {
    "red": (220, 40, 40),
    "green": (40, 180, 60),
    "blue": (40, 80, 220),
    "yellow": (230, 210, 40),
    "purple": (150, 60, 190),
    "orange": (240, 140, 30),
}
SHAPES = ("cube", "ball")
ROWS = ("top", "middle", "bottom")
COLUMNS = ("left", "centre", "right")
NUMBER_WORDS = ("zero", "one", "two", "three", "four", "five", "six", "seven", "eight", "nine")
TABLE_COLOUR = (150, 120, 90)


def cell_name(row: int, column: int) -> str:
    if row == 1 and column == 1:
        return "in the middle"
    if row == 1:
        return f"on the {COLUMNS[column]}"
    if column == 1:
        return f"at the {ROWS[row]}"
    return f"at the {ROWS[row]} {COLUMNS[column]}"


def random_scene(rng: np.random.Generator, max_objects: int = 5) -> list[dict]:
    """2..max_objects objects, each ``{colour, shape, row, column}``, one per grid cell."""
    count = int(rng.integers(2, max_objects + 1))
    cells = rng.choice(9, size=count, replace=False)
    return [
        {"colour": str(rng.choice(list(COLOURS))), "shape": str(rng.choice(SHAPES)),
         "row": int(c // 3), "column": int(c % 3)}
        for c in cells
    ]


def render_scene(objects: list[dict], size: int = 64) -> np.ndarray:
    """uint8 ``[size, size, 3]`` top-down view: a table with squares (cubes) and discs (balls)."""
    image = np.empty((size, size, 3), dtype=np.uint8)
    image[:] = TABLE_COLOUR
    cell = size / 3.0
    yy, xx = np.mgrid[0:size, 0:size]
    for obj in objects:
        cy, cx = (obj["row"] + 0.5) * cell, (obj["column"] + 0.5) * cell
        radius = 0.3 * cell
        if obj["shape"] == "cube":
            inside = (np.abs(yy - cy) <= radius) & (np.abs(xx - cx) <= radius)
        else:
            inside = (yy - cy) ** 2 + (xx - cx) ** 2 <= radius**2
        image[inside] = COLOURS[obj["colour"]]
    return image


def _describe(obj: dict) -> str:
    return f"the {obj['colour']} {obj['shape']}"


def move_one_object(objects: list[dict], rng: np.random.Generator) -> tuple[list[dict], str]:
    """The scene after the arm moved one object to an empty cell, and the caption saying so."""
    index = int(rng.integers(len(objects)))
    free = sorted(set(range(9)) - {o["row"] * 3 + o["column"] for o in objects})
    cell = int(rng.choice(free))
    moved = dict(objects[index], row=cell // 3, column=cell % 3)
    after = [moved if i == index else o for i, o in enumerate(objects)]
    before_at = cell_name(objects[index]["row"], objects[index]["column"]).split(" ", 1)[1]  # "the top left"
    after_at = cell_name(moved["row"], moved["column"]).split(" ", 1)[1]
    return after, f"it moved {_describe(moved)} from {before_at} to {after_at}"


def make_question(objects: list[dict], kind: str, rng: np.random.Generator) -> tuple[str, str]:
    """One (question, answer) pair of the given kind whose answer the scene makes unambiguous.

    (``caption`` needs two images: see ``make_sample``.)
    """
    if kind == "colour":
        obj = objects[int(rng.integers(len(objects)))]
        return f"What colour is the {obj['shape']} {cell_name(obj['row'], obj['column'])}?", obj["colour"]
    if kind == "count":
        colour = str(rng.choice(list(COLOURS)))
        n = sum(o["colour"] == colour for o in objects)
        return f"How many {colour} objects are on the table?", NUMBER_WORDS[n]
    unique = [o for o in objects if sum(p["colour"] == o["colour"] and p["shape"] == o["shape"] for p in objects) == 1]
    if not unique:  # every object has a twin: fall back to a count question
        return make_question(objects, "count", rng)
    obj = unique[int(rng.integers(len(unique)))]
    where = cell_name(obj["row"], obj["column"])
    if kind == "position":
        return f"Where is {_describe(obj)}?", where
    if kind == "referring":
        verb = str(rng.choice(["pick up", "push", "touch"]))
        return (f"Which object does the instruction '{verb} {_describe(obj)}' refer to?",
                f"{_describe(obj)} {where}")
    raise ConfigError("kind", kind, f"allowed: {', '.join(VL_KINDS)}")


def make_sample(kind: str, rng: np.random.Generator, image_size: int) -> dict:
    """One VL sample: ``images`` (list of uint8 arrays), ``views``, ``kind``, ``question``, ``answer``."""
    objects = random_scene(rng)
    if kind == "caption":
        after, answer = move_one_object(objects, rng)
        return {"images": [render_scene(objects, image_size), render_scene(after, image_size)],
                "views": [VL_VIEW, VL_VIEW], "kind": kind,
                "question": "The first image is before, the second after the arm acted. What did the arm do?",
                "answer": answer}
    question, answer = make_question(objects, kind, rng)
    return {"images": [render_scene(objects, image_size)], "views": [VL_VIEW], "kind": kind,
            "question": question, "answer": answer}


VL_SCENES = ("shapes", "mobile_nav", "tabletop")


def shape_samples(samples: int, image_size: int = 64, seed: int = 0):
    """The rendered-shapes scenes above, one question each (kinds in turn)."""
    rng = np.random.default_rng(seed)
    for i in range(samples):
        yield make_sample(VL_KINDS[i % len(VL_KINDS)], rng, image_size)


def generate_vl_dataset(out: str | os.PathLike, samples: int = 512, image_size: int = 64, seed: int = 0,
                        scenes: str = "shapes") -> Path:
    """Write ``samples`` (images, question, answer) rows of one scene family.

    ``shapes``: the top-down scenes drawn here. ``mobile_nav`` / ``tabletop``: views rendered by
    the simulation suite's ``uvla/MobileNav-v0`` / ``uvla/TabletopPickPlace-v0`` with questions
    about their landmarks / cubes and squares (needs MuJoCo; see ``unified_vla.envs.vl_scenes``).
    """
    import datasets

    out = Path(out)
    if scenes not in VL_SCENES:
        raise ConfigError("scenes", scenes, f"allowed: {', '.join(VL_SCENES)}")
    if out.exists():
        raise ConfigError("--out", str(out), "the folder exists already; choose a new path")
    if samples < 1:
        raise ConfigError("--samples", samples, "must be >= 1")
    from PIL import Image

    if scenes == "shapes":
        rows_of, generator, views, kinds = shape_samples, "unified_vla.data.vl_data (rendered shapes)", [VL_VIEW], VL_KINDS
    elif scenes == "mobile_nav":
        from unified_vla.envs.vl_scenes import NAV_VIEW, NAV_VL_KINDS, mobile_nav_samples

        rows_of, generator, views, kinds = (mobile_nav_samples, "unified_vla.envs.vl_scenes (uvla/MobileNav-v0 ego views)",
                                            [NAV_VIEW], NAV_VL_KINDS)
    else:
        from unified_vla.envs.vl_scenes import TABLETOP_VIEWS, TABLETOP_VL_KINDS, tabletop_samples

        rows_of, generator, views, kinds = (tabletop_samples, "unified_vla.envs.vl_scenes (uvla/TabletopPickPlace-v0 views)",
                                            list(TABLETOP_VIEWS), TABLETOP_VL_KINDS)
    rows: dict[str, list] = {"images": [], "views": [], "kind": [], "question": [], "answer": []}
    for sample in rows_of(samples, image_size=image_size, seed=seed):
        sample["images"] = [Image.fromarray(image) for image in sample["images"]]
        for key, value in sample.items():
            rows[key].append(value)
    features = datasets.Features({
        "images": datasets.Sequence(datasets.Image()), "views": datasets.Sequence(datasets.Value("string")),
        "kind": datasets.Value("string"),
        "question": datasets.Value("string"), "answer": datasets.Value("string"),
    })
    datasets.Dataset.from_dict(rows, features=features).save_to_disk(str(out / "data"))
    info = {"format": VL_FORMAT, "synthetic": True, "generator": generator, "scenes": scenes,
            "samples": samples, "image_size": image_size, "seed": seed, "views": views, "kinds": list(kinds)}
    (out / VL_INFO_FILE).write_text(json.dumps(info, indent=2))
    return out


def is_vl_dataset(path: str | os.PathLike) -> bool:
    return (Path(path) / VL_INFO_FILE).is_file()


class VLSource:
    """Unified samples from a VL dataset: images + question/answer, no actions (mask all zero)."""

    loss = "vl"

    def __init__(
        self,
        path: str | os.PathLike,
        *,
        name: str | None = None,
        horizon: int = DEFAULT_HORIZON,
        action_dim: int = DEFAULT_ACTION_DIM,
        image_size: int | None = None,
        source: str | None = None,
        field_prefix: str = "",
    ) -> None:
        import datasets

        self.path = Path(path)
        self.name = name or self.path.name
        field = f"{field_prefix}.path" if field_prefix else "path"
        if not is_vl_dataset(self.path):
            raise ConfigError(field, str(path),
                              f"no VL dataset there ({VL_INFO_FILE} missing); create it with `uvla data vl --out PATH`",
                              source=source)
        self.info = json.loads((self.path / VL_INFO_FILE).read_text())
        if self.info.get("format") != VL_FORMAT:
            raise ConfigError(field, str(path), f"expected format '{VL_FORMAT}', found {self.info.get('format')!r}", source=source)
        self.table = datasets.load_from_disk(str(self.path / "data"))
        self.horizon, self.action_dim = int(horizon), int(action_dim)
        self.image_size = image_size
        self.embodiment = None
        self.stats = None
        self.synthetic = bool(self.info.get("synthetic", False))

    def __len__(self) -> int:
        return len(self.table)

    @property
    def num_episodes(self) -> int:
        return len(self.table)

    def sample(self, index: int, draw: int = -1) -> dict:
        from unified_vla.data.dataset import to_uint8_image

        row = self.table[int(index)]
        images = [(view, to_uint8_image(np.asarray(image.convert("RGB")), self.image_size))
                  for view, image in zip(row["views"], row["images"], strict=True)]
        return {
            "prompt": "",
            "images": images,
            "state": np.zeros(self.action_dim, np.float32),
            "state_mask": np.zeros(self.action_dim, bool),
            "actions": np.zeros((self.horizon, self.action_dim), np.float32),
            "action_mask": np.zeros((self.horizon, self.action_dim), bool),
            "embodiment": None,
            "dataset": self.name,
            "task": None,
            "loss": "vl",
            "vl_question": row["question"],
            "vl_answer": row["answer"],
            "draw": int(draw),
        }

    def __getitem__(self, index: int) -> dict:
        return self.sample(index)
