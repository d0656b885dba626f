"""Write LeRobot (v3) datasets in the layout every uvla reader expects.

The layout, agreed with ``uvla collect``:

* ``observation.images.<view>``: uint8 ``[h, w, 3]`` images (LeRobot dtype ``image``), one
  feature per camera view of the embodiment, named by the view (``ego``, ``cam_wrist``...);
* ``observation.state``: float32 ``[c_s]`` proprio (optional);
* ``action``: float32 ``[c]`` native actions in the embodiment's channel order;
* the frame's ``task`` string (the instruction);
* ``meta/info.json`` key ``uvla_embodiment``: the embodiment name (``prompts/NAME.yaml``),
  plus any other ``uvla_*`` keys a generator wants to record (e.g. ``uvla_synthetic``).
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterable, Mapping
from contextlib import AbstractContextManager
from pathlib import Path

import numpy as np

from unified_vla.embodiment import load_embodiment
from unified_vla.errors import ConfigError

IMAGE_KEY_PREFIX = "observation.images."
STATE_KEY = "observation.state"
ACTION_KEY = "action"
# The scripted expert's chunk planned from each frame's state, [chunk_size, c] (``uvla collect``):
# the chunk label when present, so DART noise never leaks into a label (see unified_vla.data.dataset).
ACTION_PLAN_KEY = "action_plan"
EMBODIMENT_INFO_KEY = "uvla_embodiment"


def image_key(view: str) -> str:
    return f"{IMAGE_KEY_PREFIX}{view}"


def dataset_write_lock(root: str | os.PathLike, field: str = "--out") -> AbstractContextManager[None]:
    """One writer per dataset folder, for the whole write (``unified_vla.folder_lock``): two writers of one
    folder both exited 0 and one's episodes were lost. A second writer is refused in one line naming the folder
    (as ``field``) and the holder's PID; a killed holder's lock goes with it."""
    from unified_vla.folder_lock import folder_lock

    return folder_lock(root, field, "writing this dataset")


def write_lerobot_dataset(
    root: str | os.PathLike,
    embodiment: str,
    episodes: Iterable[Mapping],
    fps: int,
    image_shape: tuple[int, int] = (64, 64),
    with_state: bool = True,
    extra_info: Mapping | None = None,
    repo_id: str | None = None,
) -> Path:
    """Write episodes to a new LeRobot dataset at ``root`` and return the path.

    Each episode is a mapping with ``action [T, c]``, ``task`` (str), ``images`` (view ->
    uint8 ``[T, h, w, 3]``) and, if ``with_state``, ``state [T, c_s]``. Widths are checked
    against the embodiment YAML before anything is written.
    """
    body = load_embodiment(embodiment)
    root = Path(root)
    with dataset_write_lock(root, "root"):  # checked and written by one writer at a time
        if root.exists():
            raise ConfigError("root", str(root), "the dataset folder exists already; choose a new path")
        _write_new(root, body, episodes, fps, image_shape, with_state, extra_info, repo_id)
    return root


def _write_new(root: Path, body, episodes: Iterable[Mapping], fps: int, image_shape: tuple[int, int], with_state: bool,
               extra_info: Mapping | None, repo_id: str | None) -> None:
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    h, w = image_shape
    features: dict = {
        image_key(view): {"dtype": "image", "shape": (h, w, 3), "names": ["height", "width", "channel"]}
        for view in body.cameras
    }
    if with_state:
        if body.num_state_channels == 0:
            raise ConfigError("with_state", True, f"embodiment {body.name} declares no state_channels")
        features[STATE_KEY] = {"dtype": "float32", "shape": (body.num_state_channels,),
                               "names": [c.name for c in body.state_channels]}
    features[ACTION_KEY] = {"dtype": "float32", "shape": (body.num_action_channels,), "names": list(body.action_names)}

    dataset = LeRobotDataset.create(
        repo_id or f"uvla/{root.name}", fps=int(fps), root=root, features=features,
        robot_type=body.name, use_videos=False, video_backend="pyav",  # no video: skip the codec probe
    )
    for number, episode in enumerate(episodes):
        actions = np.asarray(episode["action"], dtype=np.float32)  # [T, c]
        if actions.ndim != 2 or actions.shape[1] != body.num_action_channels:
            raise ConfigError(f"episodes[{number}].action.shape", actions.shape,
                              f"expected [T, {body.num_action_channels}] for {body.name}")
        states = np.asarray(episode["state"], dtype=np.float32) if with_state else None  # [T, c_s]
        for t in range(actions.shape[0]):
            frame = {ACTION_KEY: actions[t], "task": str(episode["task"])}
            if states is not None:
                frame[STATE_KEY] = states[t]
            for view in body.cameras:
                frame[image_key(view)] = np.asarray(episode["images"][view][t], dtype=np.uint8)
            dataset.add_frame(frame)
        dataset.save_episode()
    dataset.finalize()
    update_info(root, {EMBODIMENT_INFO_KEY: body.name, **dict(extra_info or {})})


def update_info(root: str | os.PathLike, entries: Mapping) -> None:
    """Add keys to ``meta/info.json`` (atomically: temporary file + rename)."""
    path = Path(root) / "meta" / "info.json"
    info = json.loads(path.read_text())
    info.update(entries)
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(info, indent=4))
    tmp.replace(path)
