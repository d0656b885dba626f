"""Flow-matching time sampling and the Euler ODE sampler, shared by both presets.

Convention (docs/design.md, "Flow matching", both presets): ``Y_tau = (1 - tau) Y0 + tau Y1`` with ``Y0``
the data and ``Y1 ~ N(0, I)`` the noise; the network predicts ``v = Y1 - Y0``. Sampling starts
at ``tau = 1`` from noise and takes ``num_steps`` Euler steps of ``dt = -1 / num_steps`` to
``tau = 0``: ``Y_{tau + dt} = Y_tau + dt * v(Y_tau, tau)``.

(pi0's paper writes the reverse, ``A^tau = tau A + (1 - tau) eps`` with ``tau = 1`` the data;
openpi's code uses our convention. Only the time *density* differs between the presets.)
"""

from __future__ import annotations

from collections.abc import Callable

import torch

from unified_vla.presets import FlowConfig


def sample_time(flow: FlowConfig, batch_size: int, device=None, generator: torch.Generator | None = None) -> torch.Tensor:
    """Training times ``tau [B]`` in ``[time_min, time_max)``.

    ``beta`` (pi0): ``tau = s * Beta(alpha, beta) + time_min`` with ``s = time_max - time_min``
    (openpi: ``Beta(1.5, 1) * 0.999 + 0.001``); mass leans towards tau = 1, the noisy end,
    where predicting the action from the observation is hardest. ``uniform``: ``U[time_min, time_max)``.
    """
    span = flow.time_max - flow.time_min
    if flow.time_distribution == "beta":
        # torch.distributions.Beta has no generator argument: draw it from two Gammas instead.
        alpha = torch.full((batch_size,), flow.beta_alpha)
        beta = torch.full((batch_size,), flow.beta_beta)
        x = torch._standard_gamma(alpha, generator=generator)
        y = torch._standard_gamma(beta, generator=generator)
        unit = x / (x + y)
    else:
        unit = torch.rand(batch_size, generator=generator)
    return (unit * span + flow.time_min).to(device)


def interpolate(actions: torch.Tensor, noise: torch.Tensor, tau: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """``(Y_tau, target velocity)`` for data ``[B, H, K]``, noise ``[B, H, K]``, times ``[B]``."""
    t = tau.to(actions.dtype)[:, None, None]
    return (1 - t) * actions + t * noise, noise - actions


VelocityFn = Callable[[torch.Tensor, torch.Tensor], torch.Tensor]  # (x_tau [B, H, K], tau [B]) -> v


def euler_sample(velocity: VelocityFn, noise: torch.Tensor, num_steps: int) -> torch.Tensor:
    """Integrate ``dY/dtau = v`` from tau = 1 (``noise``) to tau = 0 with ``num_steps`` Euler steps."""
    if num_steps < 1:
        from unified_vla.errors import ConfigError

        raise ConfigError("num_steps", num_steps, "sampling needs at least 1 Euler step")
    x = noise.float()
    dt = -1.0 / num_steps
    for i in range(num_steps):
        tau = torch.full((x.shape[0],), 1.0 + i * dt, device=x.device)
        x = x + dt * velocity(x, tau).float()
    return x
