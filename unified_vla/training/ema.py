"""Exponential moving average of weights, kept in fp32 beside the trained model."""

from __future__ import annotations

import torch
from torch import nn


class EMA:
    """``shadow = decay * shadow + (1 - decay) * param`` after each optimiser step.

    Only trainable parameters are tracked (frozen ones equal the model's anyway); ``copy_to``
    writes the averages into a model for evaluation or export. Under FSDP2 each average is a DTensor
    sharded as its parameter is (the copy is made after ``fully_shard``), so it costs each rank its
    shard only; a checkpoint gathers them whole (``checkpoint.gather_full_state``) and a resume hands
    ``load_state_dict`` shards again (``checkpoint.load_sharded_checkpoint``).
    """

    def __init__(self, model: nn.Module, decay: float = 0.999) -> None:
        if not 0.0 < decay < 1.0:
            from unified_vla.errors import ConfigError

            raise ConfigError("ema_decay", decay, "must be within (0, 1)")
        self.decay = decay
        self.shadow = {
            name: p.detach().float().clone() for name, p in model.named_parameters() if p.requires_grad
        }

    @torch.no_grad()
    def update(self, model: nn.Module) -> None:
        for name, param in model.named_parameters():
            if name in self.shadow:
                self.shadow[name].lerp_(param.detach().float(), 1.0 - self.decay)

    @torch.no_grad()
    def copy_to(self, model: nn.Module) -> None:
        for name, param in model.named_parameters():
            if name in self.shadow:
                param.copy_(self.shadow[name].to(param.dtype))

    def state_dict(self) -> dict[str, torch.Tensor]:
        return dict(self.shadow)

    def load_state_dict(self, state: dict[str, torch.Tensor]) -> None:
        missing = set(self.shadow) - set(state)
        if missing:
            from unified_vla.errors import ConfigError

            raise ConfigError("ema", sorted(missing)[:3], "the checkpoint's EMA lacks these parameters")
        self.shadow = {name: state[name].float().clone() for name in self.shadow}
