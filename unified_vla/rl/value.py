"""The critic: an MLP on the frozen VLM's mean state, the episode's time and the proprio state, behind a
stop-gradient (docs/design.md, "RL").

The value loss must never move the VLM (nor, through it, the actor's input): the head reads
``pooled_context`` detached. Its learning rate is ``critic_lr_mult`` x the actor's (seed 004:
the critic starts from scratch while the actor is already trained, so it needs the larger steps).

Episodes end at a time limit, and the mean VLM state of one view is the same at the first chunk and at the last:
without the time (``chunk index / the episode's chunks``) and the proprio state (the base's odometry, the arm's
joints) V is not a function of the state it is asked about, so the head reads both beside the VLM state.
"""

from __future__ import annotations

import torch
from torch import nn


class ValueHead(nn.Module):
    """``([B, d_vlm] mean VLM state, [B] time in [0, 1], [B, state_width] proprio)`` -> ``[B]`` value, all detached.

    ``state_width`` 0: no proprio input (``value_head_for`` gives the stage's head, which reads it)."""

    def __init__(self, input_width: int, hidden_width: int = 256, state_width: int = 0) -> None:
        super().__init__()
        self.state_width = state_width
        self.norm = nn.LayerNorm(input_width)  # the VLM state's scale; time and the normalised state are O(1) already
        self.net = nn.Sequential(
            nn.Linear(input_width + 1 + state_width, hidden_width), nn.SiLU(),
            nn.Linear(hidden_width, hidden_width), nn.SiLU(), nn.Linear(hidden_width, 1),
        )
        nn.init.zeros_(self.net[-1].weight)  # V = bias = 0 at the start: no made-up advantages
        nn.init.zeros_(self.net[-1].bias)

    def forward(self, pooled: torch.Tensor, time: torch.Tensor, state: torch.Tensor | None = None) -> torch.Tensor:
        with torch.autocast("cpu", enabled=False):
            parts = [self.norm(pooled.detach().float()), time.detach().float().reshape(-1, 1)]
            if self.state_width:
                parts.append(state.detach().float())
            return self.net(torch.cat(parts, -1)).squeeze(-1)


def value_head_for(model, hidden_width: int = 256) -> ValueHead:
    """The stage's critic for ``model``: its VLM width, and the proprio state packed to its padded action width."""
    return ValueHead(model.vlm.config.text_config.hidden_size, hidden_width, model.preset.action.action_dim)


def build_rl_optimizer(actor_params: list[nn.Parameter], value_head: ValueHead, lr: float, critic_lr_mult: float,
                       weight_decay: float = 0.0) -> torch.optim.Optimizer:
    """AdamW with two groups: ``actor`` at ``lr``, ``critic`` at ``critic_lr_mult * lr``."""
    return torch.optim.AdamW([
        {"params": actor_params, "lr": lr, "name": "actor"},
        {"params": list(value_head.parameters()), "lr": lr * critic_lr_mult, "name": "critic"},
    ], lr=lr, weight_decay=weight_decay, eps=1e-5)
