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
from unified_vla.training.distributed import DistContext, all_gather_rows, all_reduce, all_reduce_gradients, broadcast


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
               noise_actor=None, ctx: DistContext | None = None) -> dict[str, float]:
    """``config.epochs`` passes of shuffled minibatches; returns the means of the diagnostics.

    ``rows``: ``RolloutBuffer.flatten``; ``advantages`` / ``returns``: ``[T * N]`` step-major.
    ``train_actor=False`` (value warm-up) fits the critic alone. ``noise_actor``: ``actor: noise``'s actor.

    ``ctx`` (``uvla stage rl --nproc``): each process passes its own rollout's rows, and the minibatches are drawn
    over all processes' rows together (joined in rank order), so N processes update exactly as one process would
    on their buffers joined: the advantages are normalised over the whole minibatch, each loss is its rows' share of
    the minibatch's mean, the gradients are summed over processes before clipping, and the diagnostics (the KL that
    ``target_kl`` stops on too) are the global ones. The permutation has to be the same everywhere: ``generator``
    takes rank 0's state first.
    """
    ctx = ctx or DistContext()
    local = advantages.shape[0]
    # every process sees every row's advantage, return and old value (three floats a row): the global minibatches
    # normalise over them and the explained variance covers them
    gathered, offset = all_gather_rows(torch.stack([advantages.float(), returns.float(), rows["values"].float()], 1),
                                       ctx)  # [sum M_r, 3]
    all_advantages, all_returns, all_values = gathered.unbind(1)
    total = gathered.shape[0]
    if ctx.enabled:
        generator.set_state(broadcast(generator.get_state(), ctx))
    actor_params = [p for group in optimizer.param_groups if group.get("name") == "actor" for p in group["params"]]
    critic_params = list(value_head.parameters())
    sde_kind = getattr(config, "sde_kind", "sde")  # a bench's namespace config may lack it
    names = ("policy_loss", "value_loss", "approx_kl", "clip_fraction", "ratio_mean")
    sums: dict[str, float] = {}
    updates = 0
    first_epoch_stats: dict[str, float] = {}
    for epoch in range(config.epochs):
        epoch_kl, epoch_batches = 0.0, 0
        order = torch.randperm(total, generator=generator)
        for index in order.split(config.minibatch_size):  # [B] global row indices
            adv = all_advantages[index]
            if config.normalize_advantages:
                adv = normalize_advantages(adv)
            mine = ((index >= offset) & (index < offset + local)).nonzero().squeeze(1)  # positions of this rank's rows
            local_index, adv = index[mine] - offset, adv[mine.to(adv.device)]
            count = index.numel() if ctx.enabled else None  # the global minibatch (None: these rows are all of it)
            optimizer.zero_grad(set_to_none=True)
            shares = [0.0] * len(names)  # a rank with no row in this minibatch adds nothing but still joins the sums
            if local_index.numel():
                new_log_prob, new_value = new_log_prob_and_value(model, value_head, rows, local_index, num_steps,
                                                                  config.noise_level, noise_actor, sde_kind)
                loss_pi, diag = policy_loss(new_log_prob, rows["log_prob"][local_index], adv, config.clip_eps, count)
                loss_v = value_loss(new_value, rows["values"][local_index], returns[local_index], config.value_clip_eps,
                                    count)
                loss = (loss_pi if train_actor else 0.0) + config.value_coef * loss_v
                loss.backward()
                shares = [float(loss_pi.detach()), float(loss_v.detach()), *(diag[k] for k in names[2:])]
            if ctx.enabled:
                all_reduce_gradients(actor_params + critic_params if train_actor else critic_params, ctx)
                shares = all_reduce(torch.tensor(shares, dtype=torch.float64), ctx).tolist()
            stats = dict(zip(names, shares, strict=True))
            actor_norm = torch.nn.utils.clip_grad_norm_(actor_params, config.grad_clip) if train_actor else torch.tensor(0.0)
            critic_norm = torch.nn.utils.clip_grad_norm_(critic_params, config.grad_clip)
            if not train_actor:
                for p in actor_params:
                    p.grad = None
            optimizer.step()
            row = {"policy_loss": stats["policy_loss"], "value_loss": stats["value_loss"],
                   "actor_grad_norm": float(actor_norm), "critic_grad_norm": float(critic_norm),
                   **{k: stats[k] for k in names[2:]}}
            if epoch == 0 and not first_epoch_stats:  # the first minibatch: ratio 1 before any step
                first_epoch_stats = {"first_ratio_mean": stats["ratio_mean"], "first_clip_fraction": stats["clip_fraction"]}
            for key, value in row.items():
                sums[key] = sums.get(key, 0.0) + value
            updates += 1
            epoch_kl += stats["approx_kl"]
            epoch_batches += 1
        if config.target_kl is not None and epoch_kl / max(epoch_batches, 1) > config.target_kl:
            break
    with torch.no_grad():
        out = {key: value / max(updates, 1) for key, value in sums.items()}
        out.update(first_epoch_stats, explained_variance=explained_variance(all_values, all_returns), updates=updates,
                   epochs_run=epoch + 1)
    return out
