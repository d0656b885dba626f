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
``"all"`` makes every step stochastic, and the log-probability of a chunk is then the *mean* over its steps
(RLinf's joint log-prob averaging): a sum would make PPO's ratio the product of ten per-step ratios, out of the
clip range after ten small moves, where the mean keeps one ratio on the scale of one step.

Only the credited cells are stochastic: the log-probability covers what the env executes (the first
``execute_steps`` rows x the embodiment's channels, ``logprob_mask``), so every other cell takes the plain Euler
step even in a stochastic step; noise drawn there would be randomness the update never credits.

The noise level is bounded (``MAX_SDE_NOISE_LEVEL``): the discretised SDE leaves the flow's marginal as ``a`` grows.
At the guarded first step the mean is ``(1 - a^2 / 2) x - dt v`` with std ``a``, so it draws with variance
``~ 1 + a^4 / 4 + a^2 dt`` where the marginal has ``~ 1``; on a Gaussian probe with 10 steps (tests/test_rl_defects.py)
that is +5% at the default 0.5, +13% at 0.7, +43% at 1 and x6 at 2, and at ``a = sqrt 2`` the mean forgets ``x``.

``kind="cps"`` is Flow-CPS (RLinf's ``flow_cps``), a coefficient-preserving step for larger noise levels ``eta`` in
(0, 1]: from the predictions ``x0 = x_t - t v`` (data) and ``x1 = x_t + (1 - t) v`` (noise), with ``s = t - dt``::

    x_s  = (1 - s) x0 + s (cos(eta pi / 2) x1 + sin(eta pi / 2) eps),   eps ~ N(0, I)
    mean = (1 - s) x0 + s cos(eta pi / 2) x1,    std = s sin(eta pi / 2)

the predicted noise re-mixed with fresh noise on the unit circle, so the noise part keeps unit variance and the step
lands on the marginal at ``s`` at any ``eta``: exactly for exact predictions; on the probe within 1% at the first
steps (``sde_steps: first``) for every ``eta``, narrower mid-way at large ``eta`` (t = 0.5, eta = 1: -29%), as the
predicted ``x0`` is a posterior mean with less spread than the data. ``eta -> 0`` gives back the Euler step.
Its last step (to ``s = 0``) has no noise left: it stays deterministic, and the stochastic step is chosen among
the others.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import torch

from unified_vla.errors import ConfigError

SDE_STEP_MODES = ("one", "first", "all")
SDE_KINDS = ("sde", "cps")
MAX_SDE_NOISE_LEVEL = 0.7  # kind "sde": past it the first steps draw off the marginal (module docstring)
LOG_SQRT_2PI = 0.5 * math.log(2 * math.pi)


def sde_step(
    x_t: torch.Tensor,  # [B, H, K]
    v: torch.Tensor,  # [B, H, K] the velocity at (x_t, t)
    t: torch.Tensor | float,  # [B] or a scalar, in (0, 1]
    dt: float,  # > 0: the sampler goes from t to t - dt
    noise_level: float,  # a >= 0 (kind "cps": eta in [0, 1])
    kind: str = "sde",
) -> tuple[torch.Tensor, torch.Tensor]:
    """``(mean [B, H, K], std [B, 1, 1])`` (a 0-d std for a scalar ``t``): the transition from ``t`` to ``t - dt``."""
    if dt <= 0:
        raise ConfigError("dt", dt, "the step size is positive (the sampler goes from t to t - dt)")
    if noise_level < 0:
        raise ConfigError("noise_level", noise_level, "must be >= 0")
    if kind not in SDE_KINDS:
        raise ConfigError("sde_kind", kind, f"allowed: {', '.join(SDE_KINDS)}")
    with torch.autocast("cpu", enabled=False):
        x_t, v = x_t.float(), v.float()
        t = torch.as_tensor(t, dtype=torch.float32, device=x_t.device)
        t = t.reshape(-1, *([1] * (x_t.dim() - 1))) if t.dim() else t  # [B, 1, 1]
        if kind == "cps":
            s = (t - dt).clamp(min=0)
            angle = noise_level * math.pi / 2
            mean = (1 - s) * (x_t - t * v) + s * math.cos(angle) * (x_t + (1 - t) * v)
            return mean, s * math.sin(angle)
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

    ``S`` is 1 (one stochastic step per sample) or the number of steps that can be stochastic (``"all"``).
    """

    chunk: torch.Tensor  # [B, H, K] the final (normalised) chunk, 0 in padded cells
    x_t: torch.Tensor  # [B, S, H, K] the state entering each stochastic step
    x_next: torch.Tensor  # [B, S, H, K] the state it drew
    t: torch.Tensor  # [B, S] the time of each stochastic step
    step_index: torch.Tensor  # [B, S] long: which denoising step it was
    log_prob: torch.Tensor  # [B] summed over the given mask, averaged over the stochastic steps


VelocityFn = Callable[[torch.Tensor, torch.Tensor], torch.Tensor]  # (x [B, H, K], tau [B]) -> v [B, H, K]


def sde_sample(
    velocity: VelocityFn,
    noise: torch.Tensor,  # [B, H, K], already masked
    num_steps: int,
    noise_level: float,
    logprob_mask: torch.Tensor,  # [B, H, K]: the entries the env executes (the only stochastic ones)
    action_mask: torch.Tensor,  # [B, H, K]: the embodiment's valid cells (the rest stays 0)
    sde_steps: str = "one",
    generator: torch.Generator | None = None,
    kind: str = "sde",
) -> SDESample:
    """The Euler sampler with one uniformly chosen step (or every step) stochastic in the credited cells."""
    if sde_steps not in SDE_STEP_MODES:
        raise ConfigError("sde_steps", sde_steps, f"allowed: {', '.join(SDE_STEP_MODES)}")
    if num_steps < 1:
        raise ConfigError("num_steps", num_steps, "sampling needs at least 1 Euler step")
    if kind == "cps" and num_steps < 2:
        raise ConfigError("num_steps", num_steps, "sde_kind cps needs at least 2 steps (its last one is deterministic)")
    b = noise.shape[0]
    fmask, credited = action_mask.float(), logprob_mask.bool()
    dt = 1.0 / num_steps
    candidates = num_steps - 1 if kind == "cps" else num_steps  # the steps that can be stochastic
    chosen = torch.randint(candidates, (b,), generator=generator)  # [B] the stochastic step ("one")
    if sde_steps == "first":
        chosen = torch.zeros_like(chosen)
    x = noise.float() * fmask
    xs, nexts, times, indices = [], [], [], []
    total = torch.zeros(b, device=x.device)
    for i in range(num_steps):
        tau = torch.full((b,), 1.0 - i * dt, device=x.device)
        v = velocity(x * fmask, tau).float()
        euler = (x - dt * v) * fmask
        if i == candidates:  # cps's last step: no noise left
            x = euler
            continue
        mean, std = sde_step(x, v, tau, dt, noise_level, kind)
        drawn = torch.where(credited, mean + std * torch.randn(x.shape, generator=generator).to(x.device), euler) * fmask
        stochastic = torch.ones(b, dtype=torch.bool, device=x.device) if sde_steps == "all" else chosen.to(x.device) == i
        total = total + torch.where(stochastic, log_prob(drawn, mean, std, logprob_mask), 0.0)
        xs.append(x)
        nexts.append(drawn)
        times.append(tau)
        indices.append(torch.full((b,), i, dtype=torch.long))
        x = torch.where(stochastic[:, None, None], drawn, euler)
    x_t, x_next = torch.stack(xs, 1), torch.stack(nexts, 1)  # [B, candidates, H, K]
    t_all, step_index = torch.stack(times, 1), torch.stack(indices, 1)  # [B, candidates]
    if sde_steps == "all":
        total = total / candidates  # the per-step scale (module docstring)
    else:  # keep, per sample, only the step that was stochastic for it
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
    kind: str = "sde",
) -> torch.Tensor:
    """``[B]``: the log-probability of stored transitions under the current ``velocity`` (PPO's new log-prob),
    averaged over the ``S`` stored steps as ``sde_sample`` does.

    ``velocity`` is called once on the ``S * B`` rows (step-major), so it must accept a batch of
    ``S * B`` whose row ``s * B + i`` belongs to sample ``i``.
    """
    b, s = t.shape
    fmask = action_mask.float().repeat(s, 1, 1)  # [S * B, H, K]
    x_rows = x_t.transpose(0, 1).reshape(s * b, *x_t.shape[2:])
    next_rows = x_next.transpose(0, 1).reshape(s * b, *x_next.shape[2:])
    t_rows = t.transpose(0, 1).reshape(s * b)
    v = velocity(x_rows * fmask, t_rows).float()
    mean, std = sde_step(x_rows, v, t_rows, 1.0 / num_steps, noise_level, kind)
    per_row = log_prob(next_rows, mean, std, logprob_mask.repeat(s, 1, 1))  # [S * B]
    return per_row.view(s, b).mean(0)
