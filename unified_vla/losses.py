"""Training losses: the two-level masked flow-matching loss and the VL next-token loss.

``L = lambda_act * L_act + lambda_vl * L_vl`` (both weights live in the preset's ``loss``).

``L_act`` follows the Qwen-VLA reference (seed 004) exactly: squared velocity error, averaged
over the *valid steps of each channel*, then *uniformly over the active channels* of each
sample, then over the batch. The two levels make every control dimension of every body count
the same, whatever its chunk length or channel count: a 3-channel navigation sample weighs as
much as a 32-channel human-hands sample, and padding (mask = 0) contributes nothing, not even
through the gradient (the error is multiplied by the mask, so d loss / d pred = 0 there).

A sample with no active cell (e.g. a pure vision-language sample in a mixed batch) contributes
0 to the batch mean, as in the reference.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

IGNORE_INDEX = -100  # label value ignored by the VL loss (prompt, image and padding positions)


def masked_flow_matching_loss(pred_v: torch.Tensor, target_v: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Two-level masked MSE between predicted and target velocities; a float32 scalar.

    ``pred_v, target_v: [B, H, K]``; ``mask: [B, H, K]`` (bool or 0/1). Computed in float32
    whatever the input dtype (bf16 autocast must not round the loss).
    """
    if pred_v.shape != target_v.shape or pred_v.shape != mask.shape or pred_v.ndim != 3:
        raise ValueError(
            f"expected pred_v, target_v, mask of one shape [B, H, K]; got "
            f"{tuple(pred_v.shape)}, {tuple(target_v.shape)}, {tuple(mask.shape)}"
        )
    mask = mask.to(torch.float32)  # [B, H, K]
    # torch.where (not a product) so a NaN/inf in a padded cell cannot leak into the loss.
    diff = torch.where(mask > 0, pred_v.float() - target_v.float(), torch.zeros((), device=pred_v.device))
    squared = diff.pow(2) * mask  # [B, H, K]
    steps_per_channel = mask.sum(dim=1)  # [B, K]
    per_channel = squared.sum(dim=1) / steps_per_channel.clamp(min=1)  # [B, K]  level 1
    active = (steps_per_channel > 0).float()  # [B, K]
    per_sample = per_channel.sum(dim=1) / active.sum(dim=1).clamp(min=1)  # [B]  level 2
    return per_sample.mean()


def next_token_loss(logits: torch.Tensor, labels: torch.Tensor) -> torch.Tensor:
    """``L_vl``: mean next-token cross-entropy over positions whose label is not ``-100``.

    ``logits: [B, T, V]`` predict token ``t + 1`` at position ``t`` (causal LM convention), so
    labels are shifted here, as in transformers' ``ForCausalLMLoss``. Returns 0 (with a
    gradient path) when no position is labelled, so a batch without VL samples is harmless.
    """
    shift_logits = logits[:, :-1].float()  # [B, T-1, V]
    shift_labels = labels[:, 1:]  # [B, T-1]
    valid = shift_labels != IGNORE_INDEX
    if not bool(valid.any()):
        return shift_logits.sum() * 0.0
    return F.cross_entropy(
        shift_logits.reshape(-1, shift_logits.shape[-1]), shift_labels.reshape(-1), ignore_index=IGNORE_INDEX
    )


def total_loss(l_act: torch.Tensor, l_vl: torch.Tensor | None, lambda_act: float, lambda_vl: float) -> torch.Tensor:
    """``L = lambda_act * L_act + lambda_vl * L_vl`` (``L_vl`` term dropped when absent or weight 0)."""
    loss = lambda_act * l_act
    if l_vl is not None and lambda_vl > 0:
        loss = loss + lambda_vl * l_vl
    return loss
