"""AdamW with decoupled weight decay on matrices only, and a warmup + cosine schedule."""

from __future__ import annotations

import math

import torch
from torch import nn

from unified_vla.errors import ConfigError


def build_optimizer(
    model: nn.Module,
    lr: float,
    weight_decay: float = 0.01,
    betas: tuple[float, float] = (0.9, 0.95),
    eps: float = 1e-8,
    param_groups: list[dict] | None = None,
) -> torch.optim.AdamW:
    """AdamW over the trainable parameters; biases, norms and embeddings-of-1-D get no decay.

    ``param_groups`` (optional) lets a stage give groups their own learning rate, e.g. the RL
    critic at ~20x the actor's: each entry is ``{"params": [...], "lr": ...}``.
    """
    if not lr > 0:
        raise ConfigError("lr", lr, "the learning rate must be > 0")
    if param_groups is None:
        trainable = [p for p in model.parameters() if p.requires_grad]
        if not trainable:
            raise ConfigError("trainable parameters", 0, "the freeze rules left nothing to train")
        decay = [p for p in trainable if p.ndim >= 2]
        no_decay = [p for p in trainable if p.ndim < 2]
        param_groups = [
            {"params": decay, "weight_decay": weight_decay},
            {"params": no_decay, "weight_decay": 0.0},
        ]
    return torch.optim.AdamW(param_groups, lr=lr, betas=betas, eps=eps, weight_decay=weight_decay)


def warmup_cosine(step: int, warmup_steps: int, total_steps: int, min_lr_ratio: float = 0.1) -> float:
    """Multiplier of the base learning rate at ``step`` (0-based: the step about to be taken).

    Linear warmup from ``1 / warmup_steps`` to 1 over ``warmup_steps``, then cosine decay to
    ``min_lr_ratio`` at ``total_steps``; constant ``min_lr_ratio`` afterwards.
    """
    if step < warmup_steps:
        return (step + 1) / warmup_steps
    if total_steps <= warmup_steps:
        return 1.0
    progress = min(1.0, (step - warmup_steps) / max(1, total_steps - warmup_steps))
    return min_lr_ratio + (1.0 - min_lr_ratio) * 0.5 * (1.0 + math.cos(math.pi * progress))


def build_scheduler(
    optimizer: torch.optim.Optimizer, warmup_steps: int, total_steps: int, min_lr_ratio: float = 0.1
) -> torch.optim.lr_scheduler.LambdaLR:
    if warmup_steps < 0:
        raise ConfigError("warmup_steps", warmup_steps, "must be >= 0")
    if total_steps < 1:
        raise ConfigError("steps", total_steps, "must be >= 1")
    if not 0.0 <= min_lr_ratio <= 1.0:
        raise ConfigError("min_lr_ratio", min_lr_ratio, "must be within [0, 1]")
    return torch.optim.lr_scheduler.LambdaLR(
        optimizer, lambda step: warmup_cosine(step, warmup_steps, total_steps, min_lr_ratio)
    )
