"""The critic: an MLP on the frozen VLM's mean state, behind a stop-gradient (docs/design.md, "RL").

The value loss must never move the VLM (nor, through it, the actor's input): the head reads
``pooled_context`` detached. Its learning rate is ``critic_lr_mult`` x the actor's (seed 004:
the critic starts from scratch while the actor is already trained, so it needs the larger steps).
"""

from __future__ import annotations

import torch
from torch import nn


class ValueHead(nn.Module):
    """``[B, d_vlm]`` mean VLM state -> ``[B]`` value, reading its input through ``detach``."""

    def __init__(self, input_width: int, hidden_width: int = 256) -> None:
        super().__init__()
        self.net = nn.Sequential(
            nn.LayerNorm(input_width), nn.Linear(input_width, hidden_width), nn.SiLU(),
            nn.Linear(hidden_width, hidden_width), nn.SiLU(), nn.Linear(hidden_width, 1),
        )
        nn.init.zeros_(self.net[-1].weight)  # V = bias = 0 at the start: no made-up advantages
        nn.init.zeros_(self.net[-1].bias)

    def forward(self, pooled: torch.Tensor) -> torch.Tensor:
        with torch.autocast("cpu", enabled=False):
            return self.net(pooled.detach().float()).squeeze(-1)


def build_rl_optimizer(actor_params: list[nn.Parameter], value_head: ValueHead, lr: float, critic_lr_mult: float,
                       weight_decay: float = 0.0) -> torch.optim.Optimizer:
    """AdamW with two groups: ``actor`` at ``lr``, ``critic`` at ``critic_lr_mult * lr``."""
    return torch.optim.AdamW([
        {"params": actor_params, "lr": lr, "name": "actor"},
        {"params": list(value_head.parameters()), "lr": lr * critic_lr_mult, "name": "critic"},
    ], lr=lr, weight_decay=weight_decay, eps=1e-5)
