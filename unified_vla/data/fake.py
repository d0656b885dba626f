"""Fake LeRobot datasets for any embodiment: for tests, benchmarks and ``uvla data show`` demos.

Like openpi's fake observations per config: the right features and widths for the embodiment
(cameras from its YAML, ``c`` action and ``c_s`` state channels), with values that make
mistakes visible. Action channel ``k`` of frame ``t`` in episode ``e`` is
``1000 e + 10 t + k / 100`` plus a small seeded noise, so a decoded chunk tells which episode,
frame and channel it came from.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from unified_vla.embodiment import load_embodiment

FAKE_TASKS = ("pick up the red block", "put the blue cube in the yellow bowl", "go to the green door")


def fake_action_value(episode: int, frame: int, channel: int) -> float:
    return 1000.0 * episode + 10.0 * frame + channel / 100.0


def fake_episodes(embodiment: str, lengths: Sequence[int], image_size: int = 32, seed: int = 0, noise: float = 0.0):
    body = load_embodiment(embodiment)
    rng = np.random.default_rng(seed)
    for e, frames in enumerate(lengths):
        t = np.arange(frames)[:, None]
        k = np.arange(body.num_action_channels)[None]
        action = fake_action_value(e, t, k) + noise * rng.normal(size=(frames, body.num_action_channels))
        state = rng.normal(size=(frames, body.num_state_channels)) if body.num_state_channels else None
        images = {v: rng.integers(0, 256, size=(frames, image_size, image_size, 3), dtype=np.uint8) for v in body.cameras}
        yield {"action": action, "state": state, "task": FAKE_TASKS[e % len(FAKE_TASKS)], "images": images}


def write_fake_dataset(
    root: str | os.PathLike, embodiment: str, lengths: Sequence[int], image_size: int = 32, seed: int = 0,
    noise: float = 0.0, fps: int | None = None,
) -> Path:
    from unified_vla.data.writer import write_lerobot_dataset

    body = load_embodiment(embodiment)
    return write_lerobot_dataset(
        root, embodiment, fake_episodes(embodiment, lengths, image_size, seed, noise),
        fps=int(fps or body.control_frequency_hz), image_shape=(image_size, image_size),
        with_state=body.num_state_channels > 0, extra_info={"uvla_fake": True},
    )
