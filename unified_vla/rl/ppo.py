"""PPO at chunk level (docs/design.md, "RL"): one executed chunk is one PPO step.

Pure functions over tensors, in the order CleanRL's ``ppo_continuous_action.py`` uses them:
``gae`` after the rollout, then per minibatch ``policy_loss`` (clipped ratio), ``value_loss``
(clipped), and the diagnostics (approximate KL, clip fraction, explained variance).

Rewards are sparse: 1 on the chunk whose execution succeeded (which ends the episode), else 0;
``progress_reward`` > 0 adds that many times ``d - gamma d'``, the distance to the goal before and after the chunk
(``envs.vector.ProgressReward``, potential-based with the discount GAE uses), a dense term GAE credits chunk by chunk.
A time-limit truncation is a failure of the task and ends the episode without a bootstrap, as
in CleanRL: the episode's return is what the task scored.
"""

from __future__ import annotations

import torch


def gae(
    rewards: torch.Tensor,  # [T, N]
    values: torch.Tensor,  # [T, N] V(s_t)
    dones: torch.Tensor,  # [T, N] 1: the chunk at step t ended its episode (no bootstrap from t + 1)
    last_value: torch.Tensor,  # [N] V(s_T) of the observation after the last step
    gamma: float,
    lam: float,
) -> tuple[torch.Tensor, torch.Tensor]:
    """``(advantages [T, N], returns [T, N])`` by generalised advantage estimation, vectorised over envs."""
    steps = rewards.shape[0]
    not_done = 1.0 - dones.float()
    advantages = torch.zeros_like(rewards, dtype=torch.float32)
    running = torch.zeros_like(last_value, dtype=torch.float32)
    next_value = last_value.float()
    for t in reversed(range(steps)):
        delta = rewards[t] + gamma * next_value * not_done[t] - values[t]
        running = delta + gamma * lam * not_done[t] * running
        advantages[t] = running
        next_value = values[t]
    return advantages, advantages + values


def group_advantages(episode_returns: torch.Tensor, group_size: int) -> torch.Tensor:
    """``[N]``: each episode's return minus the mean of its group (envs ``G k .. G k + G - 1``, one layout).

    GRPO's baseline (Flow-GRPO): the same layout tried G times says which tries beat the others,
    without a critic; a group that all succeeded or all failed teaches nothing (advantage 0).
    """
    n = episode_returns.shape[0]
    if group_size < 1 or n % group_size:
        from unified_vla.errors import ConfigError

        raise ConfigError("group_size", group_size, f"must divide the {n} envs")
    grouped = episode_returns.float().view(n // group_size, group_size)
    return (grouped - grouped.mean(1, keepdim=True)).view(n)


def normalize_advantages(advantages: torch.Tensor, eps: float = 1e-8) -> torch.Tensor:
    """Zero mean, unit std over the minibatch (one element: centred only)."""
    if advantages.numel() < 2:
        return advantages - advantages.mean()
    return (advantages - advantages.mean()) / (advantages.std() + eps)


def _mean(values: torch.Tensor, count: int | None) -> torch.Tensor:
    """The mean over ``count`` rows of which ``values`` holds this process's share (None: ``values`` are all)."""
    return values.mean() if count is None else values.sum() / count


def policy_loss(new_log_prob: torch.Tensor, old_log_prob: torch.Tensor, advantages: torch.Tensor,
                clip_eps: float, count: int | None = None) -> tuple[torch.Tensor, dict[str, float]]:
    """The clipped surrogate ``-E[min(r A, clip(r, 1 - eps, 1 + eps) A)]`` and its diagnostics.

    ``count``: the minibatch's rows over all processes, of which these are one process's (``--nproc``): the loss and
    diagnostics are then this share's sums over ``count``, so summed over processes they are the global means."""
    log_ratio = new_log_prob - old_log_prob
    ratio = log_ratio.exp()
    unclipped = -advantages * ratio
    clipped = -advantages * ratio.clamp(1 - clip_eps, 1 + clip_eps)
    loss = _mean(torch.max(unclipped, clipped), count)
    with torch.no_grad():
        approx_kl = _mean((ratio - 1) - log_ratio, count)  # the k3 estimator (CleanRL, Schulman's blog)
        clip_fraction = _mean(((ratio - 1).abs() > clip_eps).float(), count)
    return loss, {"approx_kl": float(approx_kl), "clip_fraction": float(clip_fraction),
                  "ratio_mean": float(_mean(ratio.detach(), count))}


def value_loss(new_values: torch.Tensor, old_values: torch.Tensor, returns: torch.Tensor,
               clip_eps: float | None, count: int | None = None) -> torch.Tensor:
    """``0.5 E[max((V - R)^2, (V_clipped - R)^2)]``; ``clip_eps`` None: the plain squared error.
    ``count``: as ``policy_loss``'s."""
    unclipped = (new_values - returns) ** 2
    if clip_eps is None:
        return 0.5 * _mean(unclipped, count)
    clipped = old_values + (new_values - old_values).clamp(-clip_eps, clip_eps)
    return 0.5 * _mean(torch.max(unclipped, (clipped - returns) ** 2), count)


def explained_variance(predicted: torch.Tensor, target: torch.Tensor) -> float:
    """``1 - Var[target - predicted] / Var[target]`` (nan when the targets do not vary)."""
    variance = target.var()
    if float(variance) == 0:
        return float("nan")
    return float(1 - (target - predicted).var() / variance)
