"""One PPO update over a rollout buffer: epochs x shuffled minibatches (CleanRL's inner loop).

The actor's new log-probability is recomputed from the stored transitions under the current
weights: the trainable share of each context is rebuilt from the stored frozen one
(``context_from_frozen``: the DiT's adapter and context stream for Qwen-VLA; nothing for pi0,
whose cached prefix is all backbone), then one velocity call per stored stochastic step.
"""

from __future__ import annotations

import torch

from unified_vla.models.flow_vla import repeat_rows
from unified_vla.rl.flow_sde import log_prob as gaussian_log_prob
from unified_vla.rl.flow_sde import transition_log_prob
from unified_vla.rl.ppo import explained_variance, normalize_advantages, policy_loss, value_loss
from unified_vla.rl.rollout import select_rows


def new_log_prob_and_value(model, value_head, rows: dict, index: torch.Tensor, num_steps: int, noise_level: float,
                           noise_actor=None, sde_kind: str = "sde") -> tuple[torch.Tensor, torch.Tensor]:
    """``(log_prob [M], value [M])`` of buffer rows ``index`` under the current weights.

    ``noise_actor`` (``actor: noise``): the stored noise under the actor's Gaussian; the expert is not run."""
    time = rows["time"][index]
    state = rows["critic_state"][index] if "critic_state" in rows else None
    if noise_actor is not None:
        pooled = rows["pooled"][index]  # [M, d_vlm]
        mean, std = noise_actor(pooled)
        return (gaussian_log_prob(rows["noise"][index], mean, std, rows["logprob_mask"][index]),
                value_head(pooled, time, state))
    context = model.context_from_frozen(select_rows(rows["frozen"], index))
    stochastic_steps = rows["x_t"].shape[1]
    step_context = repeat_rows(context, stochastic_steps) if stochastic_steps > 1 else context  # step-major rows
    log_prob = transition_log_prob(
        lambda x, tau: model.velocity(step_context, x, tau), rows["x_t"][index], rows["x_next"][index],
        rows["t"][index], num_steps, noise_level, rows["logprob_mask"][index], rows["action_mask"][index], sde_kind)
    return log_prob, value_head(model.pooled_context(context), time, state)


def ppo_update(model, value_head, optimizer, rows: dict, advantages: torch.Tensor, returns: torch.Tensor, *,
               config, num_steps: int, generator: torch.Generator, train_actor: bool = True,
               noise_actor=None) -> dict[str, float]:
    """``config.epochs`` passes of shuffled minibatches; returns the means of the diagnostics.

    ``rows``: ``RolloutBuffer.flatten``; ``advantages`` / ``returns``: ``[T * N]`` step-major.
    ``train_actor=False`` (value warm-up) fits the critic alone. ``noise_actor``: ``actor: noise``'s actor.
    """
    total = advantages.shape[0]
    actor_params = [p for group in optimizer.param_groups if group.get("name") == "actor" for p in group["params"]]
    sums: dict[str, float] = {}
    updates = 0
    first_epoch_stats: dict[str, float] = {}
    for epoch in range(config.epochs):
        epoch_kl, epoch_batches = 0.0, 0
        order = torch.randperm(total, generator=generator)
        for index in order.split(config.minibatch_size):
            sde_kind = getattr(config, "sde_kind", "sde")  # a bench's namespace config may lack it
            new_log_prob, new_value = new_log_prob_and_value(model, value_head, rows, index, num_steps, config.noise_level,
                                                              noise_actor, sde_kind)
            adv = advantages[index]
            if config.normalize_advantages:
                adv = normalize_advantages(adv)
            loss_pi, diag = policy_loss(new_log_prob, rows["log_prob"][index], adv, config.clip_eps)
            loss_v = value_loss(new_value, rows["values"][index], returns[index], config.value_clip_eps)
            loss = (loss_pi if train_actor else 0.0) + config.value_coef * loss_v
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            actor_norm = torch.nn.utils.clip_grad_norm_(actor_params, config.grad_clip) if train_actor else torch.tensor(0.0)
            critic_norm = torch.nn.utils.clip_grad_norm_(list(value_head.parameters()), config.grad_clip)
            if not train_actor:
                for p in actor_params:
                    p.grad = None
            optimizer.step()
            row = {"policy_loss": float(loss_pi.detach()), "value_loss": float(loss_v.detach()),
                   "actor_grad_norm": float(actor_norm), "critic_grad_norm": float(critic_norm), **diag}
            if epoch == 0 and not first_epoch_stats:  # the first minibatch: ratio 1 before any step
                first_epoch_stats = {"first_ratio_mean": diag["ratio_mean"], "first_clip_fraction": diag["clip_fraction"]}
            for key, value in row.items():
                sums[key] = sums.get(key, 0.0) + value
            updates += 1
            epoch_kl += diag["approx_kl"]
            epoch_batches += 1
        if config.target_kl is not None and epoch_kl / max(epoch_batches, 1) > config.target_kl:
            break
    with torch.no_grad():
        values = rows["values"]
        out = {key: value / max(updates, 1) for key, value in sums.items()}
        out.update(first_epoch_stats, explained_variance=explained_variance(values, returns), updates=updates,
                   epochs_run=epoch + 1)
    return out
