"""Fake observations per preset (openpi style): a fixed, mixed-embodiment batch for tests,
benchmarks and smoke runs, so every consumer exercises the same shapes the data pipeline makes.
"""

from __future__ import annotations

import numpy as np

from unified_vla.action_space import pack_actions, pack_state
from unified_vla.embodiment import load_embodiment
from unified_vla.models.processing import VLASample
from unified_vla.presets import Preset

# (embodiment, instruction, views fed): single arm with 2 views, navigation with 1, dual arm
# with 3, human hands (32 channels, all of K) with 1, and a text-only sample.
MIXED_BODIES = (
    ("widowx", "put the spoon on the towel", ("third_person", "cam_wrist")),
    ("ground_robot", "go to the kitchen and stop at the fridge", ("ego",)),
    ("aloha", "fold the towel", ("ego", "cam_left_wrist", "cam_right_wrist")),
    ("human_hands", "pick up the red cup", ("ego",)),
    ("franka", "open the drawer", ()),
)


def smooth_chunk(rng: np.random.Generator, steps: int, channels: int) -> np.ndarray:
    """``float32[steps, channels]`` in [-0.9, 0.9]: one slow sinusoid per channel, like real motion."""
    t = np.linspace(0.0, 1.0, steps)[:, None]  # [steps, 1]
    amplitude = rng.uniform(0.3, 0.9, channels)
    frequency = rng.uniform(0.25, 1.0, channels)
    phase = rng.uniform(0, 2 * np.pi, channels)
    return (amplitude * np.sin(2 * np.pi * frequency * t + phase)).astype(np.float32)


def fake_samples(preset: Preset, batch_size: int = 8, seed: int = 0, images: bool = True,
                 image_shape: tuple[int, int] = (48, 64)) -> list[VLASample]:
    """``batch_size`` samples cycling through ``MIXED_BODIES`` with smooth normalised chunks in [-0.9, 0.9]."""
    rng = np.random.default_rng(seed)
    h, k = preset.action.horizon, preset.action.action_dim
    samples = []
    for i in range(batch_size):
        name, instruction, views = MIXED_BODIES[i % len(MIXED_BODIES)]
        body = load_embodiment(name)
        steps = min(body.chunk_size, h)
        actions, mask = pack_actions(smooth_chunk(rng, steps, body.num_action_channels), h, k)
        state, state_mask = pack_state(rng.uniform(-1, 1, body.num_state_channels or 1).astype(np.float32), k)
        fed = [(view, rng.integers(0, 256, (*image_shape, 3), dtype=np.uint8)) for view in views] if images else []
        samples.append(VLASample(body, instruction, fed, actions, mask, state=state, state_mask=state_mask))
    return samples
