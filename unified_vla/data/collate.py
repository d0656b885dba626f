"""Collate unified samples of mixed embodiments into one batch.

Tensors are stacked (every sample already has the preset's ``[H, K]`` / ``[K]`` shapes, with
masks saying what is real); text and images stay Python lists, because the number of views and
the prompt length differ per embodiment and only the model-side processor knows how to turn
them into tokens.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from unified_vla.errors import ConfigError

TENSOR_KEYS = ("actions", "action_mask", "state", "state_mask")
LIST_KEYS = ("prompt", "images", "embodiment", "dataset", "task", "loss", "vl_question", "vl_answer")


def collate_samples(samples: Sequence[dict]) -> dict:
    """``B`` samples -> ``actions [B, H, K]``, ``action_mask [B, H, K]``, ``state [B, K]``,
    ``state_mask [B, K]``, ``is_vl [B]``, ``draw [B]`` (torch) + lists for text and images."""
    import torch

    if not samples:
        raise ConfigError("batch", 0, "a batch needs at least one sample")
    shapes = {tuple(s["actions"].shape) for s in samples}
    if len(shapes) != 1:
        raise ConfigError("actions.shape", sorted(shapes), "every sample of a batch must use the same preset [H, K]")
    batch = {key: torch.from_numpy(np.stack([s[key] for s in samples])) for key in TENSOR_KEYS}
    batch["is_vl"] = torch.tensor([s["loss"] == "vl" for s in samples], dtype=torch.bool)  # [B]
    batch["draw"] = torch.tensor([s["draw"] for s in samples], dtype=torch.int64)  # [B]
    for key in LIST_KEYS:
        batch[key] = [s[key] for s in samples]
    return batch
