"""The two-level masked flow-matching loss (seed 004) and the VL next-token loss."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from unified_vla.action_space import action_mask
from unified_vla.losses import IGNORE_INDEX, masked_flow_matching_loss, next_token_loss, total_loss


def naive_loss(pred: np.ndarray, target: np.ndarray, mask: np.ndarray) -> float:
    """Per sample, per channel, in plain Python: mean over valid steps, then over active channels."""
    batch = []
    for b in range(pred.shape[0]):
        channel_means = []
        for k in range(pred.shape[2]):
            errors = [(pred[b, h, k] - target[b, h, k]) ** 2 for h in range(pred.shape[1]) if mask[b, h, k]]
            if errors:
                channel_means.append(sum(errors) / len(errors))
        batch.append(sum(channel_means) / len(channel_means) if channel_means else 0.0)
    return sum(batch) / len(batch)


def random_masks(rng, batch, horizon, dim):
    return np.stack([
        action_mask(int(rng.integers(1, dim + 1)), int(rng.integers(1, horizon + 1)), horizon, dim)
        for _ in range(batch)
    ])


@pytest.mark.parametrize("seed", range(5))
def test_equals_naive_loop(seed):
    rng = np.random.default_rng(seed)
    pred, target = rng.normal(size=(2, 6, 16, 32))
    mask = random_masks(rng, 6, 16, 32)
    mask[0] = False  # a sample without action cells (a VL sample) counts as 0, as in the reference
    ours = masked_flow_matching_loss(torch.tensor(pred), torch.tensor(target), torch.tensor(mask))
    assert ours.dtype == torch.float32
    assert float(ours) == pytest.approx(naive_loss(pred, target, mask), abs=1e-6)


def test_seed_worked_example_navigation():
    """c = 3, H_task = 8 in H = 16, K = 32; per-channel errors 0.04 / 0.02 / 0.06 -> 0.04."""
    mask = torch.from_numpy(action_mask(3, 8, 16, 32))[None]  # [1, 16, 32]
    target = torch.zeros(1, 16, 32)
    pred = torch.zeros(1, 16, 32)
    pred[0, :8, 0], pred[0, :8, 1], pred[0, :8, 2] = 0.04**0.5, 0.02**0.5, 0.06**0.5
    pred[0, 8:, :] = 5.0  # padding: must not count
    pred[0, :, 3:] = -7.0
    assert float(masked_flow_matching_loss(pred, target, mask)) == pytest.approx(0.04, abs=1e-7)


def test_each_channel_counts_equally_whatever_its_steps():
    """Level 1 divides by each channel's own valid steps (not the sample's total cells)."""
    mask = torch.zeros(1, 4, 2, dtype=torch.bool)
    mask[0, :4, 0] = True
    mask[0, :1, 1] = True
    pred = torch.zeros(1, 4, 2)
    pred[0, :, 0] = 1.0  # error 1 on 4 steps
    pred[0, 0, 1] = 3.0  # error 9 on 1 step
    assert float(masked_flow_matching_loss(pred, torch.zeros(1, 4, 2), mask)) == pytest.approx((1 + 9) / 2)


def test_padding_changes_neither_loss_nor_gradient():
    rng = np.random.default_rng(3)
    mask = torch.from_numpy(random_masks(rng, 4, 16, 32))
    pred = torch.randn(4, 16, 32, requires_grad=True)
    target = torch.randn(4, 16, 32)
    loss = masked_flow_matching_loss(pred, target, mask)
    (grad,) = torch.autograd.grad(loss, pred)
    pred2 = torch.where(mask, pred.detach(), torch.full_like(pred, float("nan"))).requires_grad_(True)
    target2 = torch.where(mask, target, torch.full_like(target, 1e6))
    loss2 = masked_flow_matching_loss(pred2, target2, mask)
    (grad2,) = torch.autograd.grad(loss2, pred2)
    assert torch.equal(loss, loss2)
    assert torch.equal(grad, grad2)
    assert torch.all(grad[~mask] == 0)


def test_bf16_inputs_give_a_float32_loss():
    mask = torch.ones(2, 4, 3, dtype=torch.bool)
    pred = torch.randn(2, 4, 3).bfloat16()
    loss = masked_flow_matching_loss(pred, torch.zeros(2, 4, 3), mask)
    assert loss.dtype == torch.float32
    assert float(loss) == pytest.approx(float(pred.float().pow(2).mean()), rel=1e-6)


def test_shape_mismatch_is_refused():
    with pytest.raises(ValueError, match=r"\[B, H, K\]"):
        masked_flow_matching_loss(torch.zeros(2, 4, 3), torch.zeros(2, 4, 3), torch.ones(2, 4, 2))


def test_next_token_loss_shifts_and_ignores_unlabelled_positions():
    torch.manual_seed(0)
    logits = torch.randn(2, 5, 11)
    labels = torch.full((2, 5), IGNORE_INDEX)
    labels[0, 3], labels[0, 4], labels[1, 2] = 4, 7, 1
    expected = torch.stack([
        F.cross_entropy(logits[0, 2][None], torch.tensor([4])),
        F.cross_entropy(logits[0, 3][None], torch.tensor([7])),
        F.cross_entropy(logits[1, 1][None], torch.tensor([1])),
    ]).mean()
    assert float(next_token_loss(logits, labels)) == pytest.approx(float(expected), rel=1e-6)
    empty = next_token_loss(logits.requires_grad_(True), torch.full((2, 5), IGNORE_INDEX))
    assert float(empty.detach()) == 0.0 and empty.requires_grad


def test_total_loss_weights():
    act, vl = torch.tensor(2.0), torch.tensor(3.0)
    assert float(total_loss(act, vl, 1.0, 0.1)) == pytest.approx(2.3)
    assert float(total_loss(act, vl, 0.5, 0.0)) == pytest.approx(1.0)
    assert float(total_loss(act, None, 1.0, 0.1)) == pytest.approx(2.0)
