"""The Euler sampler as a chain of Gaussian transitions, so a flow policy has a log-probability.

Project convention (docs/design.md, "Flow matching"): ``Y_tau = (1 - tau) Y0 + tau Y1``, noise at tau = 1,
sampling from tau = 1 to 0 in ``N`` Euler steps of size ``dt = 1 / N > 0``: the deterministic step
is ``x_{t - dt} = x_t - dt * v``. The Flow-SDE (Flow-GRPO; RLinf's ``flow_sde`` for pi0) with the
same marginals replaces it by ``x_{t - dt} ~ N(mean, std^2)`` with::

    sigma_t = a * sqrt(t / (1 - t))
    mean    = x_t - dt * [v + sigma_t^2 / (2 t) * (x_t + (1 - t) * v)]
    std     = sigma_t * sqrt(dt)

``a`` is the noise level (``a -> 0`` gives back the Euler step). At ``t = 1`` the ratio
``t / (1 - t)`` is infinite: the denominator ``1 - t`` is clamped to at least ``dt``, which is
what Flow-GRPO does (it replaces ``sigma = 1`` by the next grid point), so the first step of a
uniform grid has ``sigma = a * sqrt(1 / dt)``. Log-densities are computed in float32 whatever the
surrounding autocast: a bf16 ``(x - mean)^2 / std^2`` loses the small ratios PPO depends on.

During a rollout one uniformly chosen denoising step per sample is stochastic and the others are
deterministic (``sde_steps="one"``), as RLinf's default; ``"first"`` always makes the first step
(t = 1) the stochastic one: what the chunk's mode is (which landmark, which cube) is decided there,
by the initial noise that the log-probability does not see, so exploration injected there is
exploration the update can credit (an "SDE window" at the start, as in MixGRPO / Flow-GRPO-Fast);
``"all"`` makes every step stochastic, and the log-probability of a chunk is then the sum over its steps.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import torch

from unified_vla.errors import ConfigError

SDE_STEP_MODES = ("one", "first", "all")
LOG_SQRT_2PI = 0.5 * math.log(2 * math.pi)


def sde_step(
    x_t: torch.Tensor,  # [B, H, K]
    v: torch.Tensor,  # [B, H, K] the velocity at (x_t, t)
    t: torch.Tensor | float,  # [B] or a scalar, in (0, 1]
    dt: float,  # > 0: the sampler goes from t to t - dt
    noise_level: float,  # a >= 0
) -> tuple[torch.Tensor, torch.Tensor]:
    """``(mean [B, H, K], std [B, 1, 1])`` (a 0-d std for a scalar ``t``): the transition from ``t`` to ``t - dt``."""
    if dt <= 0:
        raise ConfigError("dt", dt, "the step size is positive (the sampler goes from t to t - dt)")
    if noise_level < 0:
        raise ConfigError("noise_level", noise_level, "must be >= 0")
    with torch.autocast("cpu", enabled=False):
        x_t, v = x_t.float(), v.float()
        t = torch.as_tensor(t, dtype=torch.float32, device=x_t.device)
        t = t.reshape(-1, *([1] * (x_t.dim() - 1))) if t.dim() else t  # [B, 1, 1]
        one_minus_t = (1 - t).clamp(min=dt)  # the guard at t -> 1 (module docstring)
        sigma = noise_level * torch.sqrt(t / one_minus_t)
        mean = x_t - dt * (v + sigma**2 / (2 * t) * (x_t + (1 - t) * v))
        std = sigma * math.sqrt(dt)
    return mean, std


def log_prob(
    x_next: torch.Tensor,  # [B, H, K]
    mean: torch.Tensor,  # [B, H, K]
    std: torch.Tensor,  # broadcastable to [B, H, K], > 0
    mask: torch.Tensor,  # [B, H, K] bool / 0-1: the entries that count
) -> torch.Tensor:
    """Gaussian log-density summed over the ``mask = 1`` entries, ``[B]``, in float32."""
    with torch.autocast("cpu", enabled=False):
        x_next, mean = x_next.float(), mean.float()
        std = torch.as_tensor(std, dtype=torch.float32, device=x_next.device).expand_as(x_next)
        per_entry = -((x_next - mean) ** 2) / (2 * std**2) - torch.log(std) - LOG_SQRT_2PI
        return (per_entry * mask.float()).flatten(1).sum(1)


@dataclass
class SDESample:
    """One rollout chunk and what the PPO update needs to recompute its log-probability.

    ``S`` is 1 (one stochastic step per sample) or the number of denoising steps (``"all"``).
    """

    chunk: torch.Tensor  # [B, H, K] the final (normalised) chunk, 0 in padded cells
    x_t: torch.Tensor  # [B, S, H, K] the state entering each stochastic step
    x_next: torch.Tensor  # [B, S, H, K] the state it drew
    t: torch.Tensor  # [B, S] the time of each stochastic step
    step_index: torch.Tensor  # [B, S] long: which denoising step it was
    log_prob: torch.Tensor  # [B] summed over stochastic steps and the given mask


VelocityFn = Callable[[torch.Tensor, torch.Tensor], torch.Tensor]  # (x [B, H, K], tau [B]) -> v [B, H, K]


def sde_sample(
    velocity: VelocityFn,
    noise: torch.Tensor,  # [B, H, K], already masked
    num_steps: int,
    noise_level: float,
    logprob_mask: torch.Tensor,  # [B, H, K]: the entries the env executes
    action_mask: torch.Tensor,  # [B, H, K]: the embodiment's valid cells (the rest stays 0)
    sde_steps: str = "one",
    generator: torch.Generator | None = None,
) -> SDESample:
    """The Euler sampler with one uniformly chosen step (or every step) stochastic."""
    if sde_steps not in SDE_STEP_MODES:
        raise ConfigError("sde_steps", sde_steps, f"allowed: {', '.join(SDE_STEP_MODES)}")
    if num_steps < 1:
        raise ConfigError("num_steps", num_steps, "sampling needs at least 1 Euler step")
    b = noise.shape[0]
    fmask = action_mask.float()
    dt = 1.0 / num_steps
    chosen = torch.randint(num_steps, (b,), generator=generator)  # [B] the stochastic step ("one")
    if sde_steps == "first":
        chosen = torch.zeros_like(chosen)
    x = noise.float() * fmask
    xs, nexts, times, indices = [], [], [], []
    total = torch.zeros(b, device=x.device)
    for i in range(num_steps):
        tau = torch.full((b,), 1.0 - i * dt, device=x.device)
        v = velocity(x * fmask, tau).float()
        mean, std = sde_step(x, v, tau, dt, noise_level)
        drawn = (mean + std * torch.randn(x.shape, generator=generator).to(x.device)) * fmask
        stochastic = torch.ones(b, dtype=torch.bool, device=x.device) if sde_steps == "all" else chosen.to(x.device) == i
        total = total + torch.where(stochastic, log_prob(drawn, mean, std, logprob_mask), 0.0)
        xs.append(x)
        nexts.append(drawn)
        times.append(tau)
        indices.append(torch.full((b,), i, dtype=torch.long))
        x = torch.where(stochastic[:, None, None], drawn, (x - dt * v) * fmask)
    x_t, x_next = torch.stack(xs, 1), torch.stack(nexts, 1)  # [B, steps, H, K]
    t_all, step_index = torch.stack(times, 1), torch.stack(indices, 1)  # [B, steps]
    if sde_steps != "all":  # keep, per sample, only the step that was stochastic for it
        rows, cols = torch.arange(b), chosen
        x_t, x_next = x_t[rows, cols][:, None], x_next[rows, cols][:, None]
        t_all, step_index = t_all[rows, cols][:, None], step_index[rows, cols][:, None]
    return SDESample(chunk=x * fmask, x_t=x_t, x_next=x_next, t=t_all, step_index=step_index, log_prob=total)


def transition_log_prob(
    velocity: VelocityFn,
    x_t: torch.Tensor,  # [B, S, H, K]
    x_next: torch.Tensor,  # [B, S, H, K]
    t: torch.Tensor,  # [B, S]
    num_steps: int,
    noise_level: float,
    logprob_mask: torch.Tensor,  # [B, H, K]
    action_mask: torch.Tensor,  # [B, H, K]
) -> torch.Tensor:
    """``[B]``: the log-probability of stored transitions under the current ``velocity`` (PPO's new log-prob).

    ``velocity`` is called once on the ``S * B`` rows (step-major), so it must accept a batch of
    ``S * B`` whose row ``s * B + i`` belongs to sample ``i``.
    """
    b, s = t.shape
    fmask = action_mask.float().repeat(s, 1, 1)  # [S * B, H, K]
    x_rows = x_t.transpose(0, 1).reshape(s * b, *x_t.shape[2:])
    next_rows = x_next.transpose(0, 1).reshape(s * b, *x_next.shape[2:])
    t_rows = t.transpose(0, 1).reshape(s * b)
    v = velocity(x_rows * fmask, t_rows).float()
    mean, std = sde_step(x_rows, v, t_rows, 1.0 / num_steps, noise_level)
    per_row = log_prob(next_rows, mean, std, logprob_mask.repeat(s, 1, 1))  # [S * B]
    return per_row.view(s, b).sum(0)
