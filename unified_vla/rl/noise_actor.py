"""The latent-noise actor (``actor: noise``): RL that steers the frozen flow policy through its initial noise.

DSRL (Wagenmaker et al. 2025, "Steering Your Diffusion Policy with Latent Space Reinforcement Learning") keeps the
whole diffusion / flow policy frozen and learns a small policy over the noise it starts from. Why here: which mode a
chunk takes (which landmark the base drives to, which cube it reaches for) is decided by that initial noise, which
the Flow-SDE log-probability of ``actor: flow`` never sees (``flow_sde``'s docstring, docs/results.md "RL"); in noise
space the decision is the action, its log-probability is an exact Gaussian, and the PPO update never runs the
expert (only this MLP), so an update costs next to nothing beside the rollout.

The actor reads the frozen VLM's mean state (``pooled_context``, the critic's input too) behind a stop-gradient and
gives a Gaussian over the ``[H, K]`` noise: a mean from an MLP whose last layer starts at zero, and one learnt
log-std per cell starting at ``log(init_std)``. With ``init_std = 1`` the actor starts as exactly the SFT policy's
``N(0, I)``: RL's iteration 0 is the SFT policy, in distribution. The chunk is then the deterministic Euler ODE from
that noise (the model's own sampler); evaluation samples the noise from the actor the same way.
"""

from __future__ import annotations

import math

import torch
from torch import nn


class NoiseActor(nn.Module):
    """``[B, d_vlm]`` mean VLM state -> Gaussian ``(mean [B, H, K], std [H, K])`` over a chunk's initial flow noise."""

    def __init__(self, input_width: int, horizon: int, action_dim: int, hidden_width: int = 256,
                 init_std: float = 1.0) -> None:
        super().__init__()
        self.horizon, self.action_dim = horizon, action_dim
        self.net = nn.Sequential(
            nn.LayerNorm(input_width), nn.Linear(input_width, hidden_width), nn.SiLU(),
            nn.Linear(hidden_width, hidden_width), nn.SiLU(), nn.Linear(hidden_width, horizon * action_dim),
        )
        nn.init.zeros_(self.net[-1].weight)  # mean 0 at the start: the SFT policy's own noise distribution
        nn.init.zeros_(self.net[-1].bias)
        self.log_std = nn.Parameter(torch.full((horizon, action_dim), math.log(init_std)))

    def forward(self, pooled: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        with torch.autocast("cpu", enabled=False):
            mean = self.net(pooled.detach().float()).view(-1, self.horizon, self.action_dim)  # [B, H, K]
            return mean, self.log_std.exp()  # std [H, K]

    def sample(self, pooled: torch.Tensor, generator: torch.Generator | None = None) -> torch.Tensor:
        """``[B, H, K]`` noise drawn from the actor (global RNG without a generator, as the Euler sampler's noise)."""
        mean, std = self(pooled)
        return mean + std * torch.randn(mean.shape, generator=generator).to(mean.device)


def noise_actor_for(model, hidden_width: int, init_std: float) -> NoiseActor:
    """A fresh actor sized for ``model`` (its VLM width, action horizon and padded action width)."""
    action = model.preset.action
    return NoiseActor(model.vlm.config.text_config.hidden_size, action.horizon, action.action_dim, hidden_width, init_std)
