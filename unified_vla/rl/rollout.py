"""Chunk-level rollouts of the flow policy in a vector env, and the buffer PPO learns from.

One PPO step is one executed chunk: the policy samples a chunk ``[H, K]`` with one stochastic
denoising step (``flow_sde``), the env executes its first ``execute_steps`` actions (the receding
horizon of ``uvla eval``) and returns the summed reward (sparse, or with the progress term). What the update needs per step:

* the frozen backbone's share of the context (``model.frozen_context``), stored once, so no PPO
  epoch re-runs the VLM; tokens right-padded to a common length (``frozen_layout``);
* the stochastic transition ``(x_t, x_next, t)`` and its log-probability, over the entries the
  env executed (``executed_mask``: the first ``execute_steps`` rows x the embodiment's channels);
* the critic's inputs beside the VLM state: the chunk's index in its episode over the episode's chunks
  (``time``) and the proprio state (``critic_state``), so V is Markov under the time limit (``value``);
* value, reward, done.

Every iteration resets all envs with fresh seeds (an episode never spans two iterations; an
unfinished one is bootstrapped from the value of its last observation), so an iteration's data
is a function of the weights and the iteration's seeds alone and ``--resume`` is exact.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch

from unified_vla.action_space import make_normalizer, pack_state
from unified_vla.rl.flow_sde import log_prob, sde_sample

# Rollout episode seeds: disjoint from collection (0.., 100_000.., 200_000..) and evaluation
# (EVAL_SEED_BASE = 1_000_000 + i): RL never trains on the layouts it is scored on.
ROLLOUT_SEED_BASE = 10_000_000
SEEDS_PER_RUN_SEED = 1_000_000


def rollout_seed(config_seed: int, episode: int) -> int:
    return ROLLOUT_SEED_BASE + config_seed * SEEDS_PER_RUN_SEED + episode


def first_episodes(first_episode: int, num_envs: int, group_size: int = 1, rank: int = 0) -> list[int]:
    """The episode index of each of this rank's ``num_envs`` envs' first episode of an iteration.

    Under ``--nproc`` rank ``r``'s env ``i`` is env ``r * num_envs + i`` of one process running them all: the
    ranks together play the first episodes (the layouts, the groups) that one process with all their envs would.
    ``group_size`` divides ``num_envs``, so a group never spans two ranks."""
    return [first_episode + (rank * num_envs + i) // group_size for i in range(num_envs)]


def later_episode(base: int, k: int, rank: int = 0, world_size: int = 1) -> int:
    """The episode index of this rank's ``k``-th episode after the first ones: the ranks interleave past ``base``
    (the first index no first episode took), so they never share a layout without having to ask each other; the
    next iteration starts past every rank's (``base + world_size x`` the most any rank played)."""
    return base + k * world_size + rank


def executed_mask(action_mask: torch.Tensor, execute_steps: int) -> torch.Tensor:
    """``[B, H, K]``: the action mask restricted to the first ``execute_steps`` rows (what the env runs)."""
    rows = torch.arange(action_mask.shape[1], device=action_mask.device) < execute_steps  # [H]
    return action_mask.bool() & rows[None, :, None]


def critic_state(policy, observations: list[dict], samples, width: int) -> torch.Tensor:
    """``[N, width]``: each observation's proprio state, normalised as the policy normalises it (its dataset's state
    stats, where the checkpoint has them), zero-padded; ``width`` 0 gives ``[N, 0]`` (a head without that input)."""
    rows = torch.zeros(len(observations), width)
    if not width:
        return rows
    for row, (obs, sample) in enumerate(zip(observations, samples, strict=True)):
        native = np.asarray(obs["state"], dtype=np.float64).reshape(-1)
        key = policy.dataset_key(obs, sample.embodiment)
        if key in policy.state_stats:
            native = make_normalizer(policy.model.preset.action.normalization, policy.state_stats[key]).normalize(native)
        rows[row] = torch.from_numpy(pack_state(native, width)[0])
    return rows


def concat_frozen(parts: list[dict[str, torch.Tensor]], layout: dict[str, tuple[int, float]]) -> dict[str, torch.Tensor]:
    """Concatenate frozen contexts over the batch, right-padding each token axis to the longest."""
    out = {}
    for key in parts[0]:
        tensors = [part[key] for part in parts]
        if key in layout:
            dim, pad_value = layout[key]
            length = max(t.shape[dim] for t in tensors)
            padded = []
            for t in tensors:
                missing = length - t.shape[dim]
                if missing:
                    shape = list(t.shape)
                    shape[dim] = missing
                    t = torch.cat([t, torch.full(shape, pad_value, dtype=t.dtype, device=t.device)], dim=dim)
                padded.append(t)
            tensors = padded
        out[key] = torch.cat(tensors, dim=0)
    return out


def select_rows(frozen: dict[str, torch.Tensor], index: torch.Tensor) -> dict[str, torch.Tensor]:
    return {key: value[index] for key, value in frozen.items()}


@dataclass
class RolloutBuffer:
    """``T`` chunk steps x ``N`` envs; tensors are ``[T, N, ...]`` until ``flatten``."""

    frozen: list[dict[str, torch.Tensor]] = field(default_factory=list)  # per step, [N, ...] (actor: flow)
    pooled: list[torch.Tensor] = field(default_factory=list)  # [N, d_vlm] the noise actor's input (actor: noise)
    noise: list[torch.Tensor] = field(default_factory=list)  # [N, H, K] the initial noise it drew (actor: noise)
    action_mask: list[torch.Tensor] = field(default_factory=list)  # [N, H, K]
    logprob_mask: list[torch.Tensor] = field(default_factory=list)  # [N, H, K]
    x_t: list[torch.Tensor] = field(default_factory=list)  # [N, S, H, K]
    x_next: list[torch.Tensor] = field(default_factory=list)
    t: list[torch.Tensor] = field(default_factory=list)  # [N, S]
    log_prob: list[torch.Tensor] = field(default_factory=list)  # [N]
    time: list[torch.Tensor] = field(default_factory=list)  # [N] chunk index in its episode / the episode's chunks
    critic_state: list[torch.Tensor] = field(default_factory=list)  # [N, S] the proprio state the critic reads
    values: list[torch.Tensor] = field(default_factory=list)  # [N]
    rewards: list[torch.Tensor] = field(default_factory=list)  # [N]
    dones: list[torch.Tensor] = field(default_factory=list)  # [N]
    # finished episodes: seed, success, return, chunks, and whether it was its env's first of the
    # iteration (those are an unbiased sample of the policy; later ones that finished are the quick ones)
    episodes: list[dict] = field(default_factory=list)
    in_first: list[torch.Tensor] = field(default_factory=list)  # [N] bool: the step belongs to its env's first episode
    first_returns: torch.Tensor | None = None  # [N] the return of each env's first episode (all end by default)

    def stacked(self, name: str) -> torch.Tensor:
        return torch.stack(getattr(self, name))  # [T, N, ...]

    def flatten(self, layout: dict[str, tuple[int, float]]) -> dict[str, torch.Tensor | dict]:
        """Everything as ``[T * N, ...]`` rows (step-major), the frozen contexts padded and joined."""
        names = ("action_mask", "logprob_mask", "x_t", "x_next", "t", "log_prob", "values", "pooled", "noise", "time",
                 "critic_state")
        flat = {name: torch.cat(getattr(self, name)) for name in names if getattr(self, name)}
        if self.frozen:
            flat["frozen"] = concat_frozen(self.frozen, layout)
        return flat


@torch.no_grad()
def act(policy, value_head, observations: list[dict], execute_steps: int, noise_level: float, sde_steps: str,
        num_steps: int, generator: torch.Generator, noise_group: int = 1,
        noise_actor=None, time: torch.Tensor | None = None, sde_kind: str = "sde") -> tuple[list[np.ndarray], dict]:
    """One decision for a batch of observations: native chunks and what the buffer stores.

    ``time`` ``[N]``: each observation's chunk index in its episode over the episode's chunks (None: 0, a first
    chunk), read by the critic with the proprio state.
    ``noise_group`` G > 1: rows ``G k .. G k + G - 1`` start from the same initial noise.
    ``noise_actor`` (``actor: noise``): the initial noise is its Gaussian draw, the chunk the deterministic
    Euler ODE from it, and the log-probability that of the noise over the embodiment's cells."""
    model = policy.model
    batch, samples = policy.model_batch(observations)
    frozen = model.frozen_context(batch)
    context = model.context_from_frozen(frozen)
    pooled = model.pooled_context(context)  # [N, d_vlm]
    device = pooled.device  # the policy's; the generator draws on the CPU and its draws move there
    time = (torch.zeros(len(observations)) if time is None else time.float()).to(device)
    state = critic_state(policy, observations, samples, value_head.state_width).to(device)  # [N, S]
    value = value_head(pooled, time, state)  # [N]
    critic = {"time": time, "critic_state": state, "values": value}
    mask = batch["action_mask"]  # what the expert is fed (all ones under loss.reduction "mean")
    channels = torch.zeros_like(mask)  # [N, H, K]: the embodiment's active channels only
    for row, sample in enumerate(samples):
        channels[row, :, : sample.embodiment.num_action_channels] = True
    shape = (mask.shape[0], model.preset.action.horizon, model.preset.action.action_dim)
    if noise_actor is not None:
        cells = (mask & channels).bool()  # every noise cell of the body feeds the chunk (the DiT attends across rows)
        mean, std = noise_actor(pooled)  # [N, H, K], [H, K]
        base = torch.randn(shape, generator=generator).to(device)  # N(0, I): cells the actor does not own keep the SFT's noise
        noise = torch.where(cells, mean + std * base, base)
        chunk = model.sample_actions(batch, noise=noise, num_steps=num_steps, context=context)  # [N, H, K]
        record = {"pooled": pooled, "noise": noise, "action_mask": mask, "logprob_mask": cells,
                  "log_prob": log_prob(noise, mean, std, cells), **critic}
        return policy.to_native(chunk, observations, samples), record
    run_mask = executed_mask(mask & channels, execute_steps)  # the log-prob covers what the env executes
    groups = -(-shape[0] // noise_group)
    noise = torch.randn((groups, *shape[1:]), generator=generator).repeat_interleave(noise_group, 0)[: shape[0]].to(device)
    drawn = sde_sample(lambda x, tau: model.velocity(context, x, tau), noise, num_steps, noise_level,
                       run_mask, mask, sde_steps=sde_steps, generator=generator, kind=sde_kind)
    native = policy.to_native(drawn.chunk, observations, samples)
    record = {"frozen": frozen, "action_mask": mask, "logprob_mask": run_mask, "x_t": drawn.x_t,
              "x_next": drawn.x_next, "t": drawn.t, "log_prob": drawn.log_prob, **critic}
    return native, record


def collect_rollout(policy, value_head, envs, *, embodiment: str, dataset: str, chunks: int, execute_steps: int,
                    noise_level: float, sde_steps: str, num_steps: int, generator: torch.Generator,
                    first_episode: int, config_seed: int, group_size: int = 1,
                    shared_noise: bool = False, noise_actor=None, episode_chunks: int | None = None,
                    sde_kind: str = "sde", rank: int = 0, world_size: int = 1) -> tuple[RolloutBuffer, torch.Tensor, int]:
    """``chunks`` decisions in each of the ``N`` envs; returns the buffer, ``last_value [N]`` and the next episode index
    (``--nproc``: this rank's; the next iteration's is the largest over ranks, ``later_episode``).

    ``rank`` / ``world_size``: this rank's envs are envs ``rank N .. rank N + N - 1`` of the ``world_size N`` that
    one process would run (their layouts, ``first_episodes``). The buffer's tensors are on the policy's device.

    ``episode_chunks``: the chunks of a whole episode (its time limit), what the critic's time is a fraction of
    (None: ``chunks``).
    ``group_size`` G > 1: the first episodes of envs ``G k .. G k + G - 1`` share one layout seed
    (a group, for group-relative advantages, ``ppo.group_advantages``); ``shared_noise``: a group's envs
    also share each decision's initial flow noise (common random numbers)."""
    from unified_vla.envs.vector import policy_observation, reset_envs

    n = envs.num_envs
    episode_chunks = episode_chunks or chunks
    low, high = envs.single_action_space.low[0], envs.single_action_space.high[0]
    device = policy.device
    buffer = RolloutBuffer()
    seeds = [rollout_seed(config_seed, e) for e in first_episodes(first_episode, n, group_size, rank)]
    running_seed, returns, lengths = list(seeds), np.zeros(n), np.zeros(n, dtype=int)
    first = np.ones(n, dtype=bool)  # each env's first episode of the iteration (all end inside it by default)
    first_returns = torch.zeros(n)
    later_base, later = first_episode + -(-n * world_size // group_size), 0  # the episodes after the first ones
    obs, _ = reset_envs(envs, np.ones(n, dtype=bool), seeds)
    for _ in range(chunks):
        observations = [policy_observation(obs, i, embodiment, dataset) for i in range(n)]
        native, record = act(policy, value_head, observations, execute_steps, noise_level, sde_steps, num_steps, generator,
                             noise_group=group_size if shared_noise else 1, noise_actor=noise_actor,
                             time=torch.as_tensor(lengths / episode_chunks, dtype=torch.float32), sde_kind=sde_kind)
        actions = np.stack([np.clip(c[:execute_steps], low, high) for c in native]).astype(np.float32)  # [N, steps, c]
        obs, reward, terminated, truncated, info = envs.step(actions)
        done = np.logical_or(terminated, truncated)
        for key, value in record.items():
            getattr(buffer, key).append(value)
        buffer.in_first.append(torch.as_tensor(first.copy(), device=device))
        buffer.rewards.append(torch.as_tensor(reward, dtype=torch.float32, device=device))
        buffer.dones.append(torch.as_tensor(done, dtype=torch.float32, device=device))
        returns += reward
        lengths += 1
        if done.any():
            new_seeds = []
            for i in np.flatnonzero(done):
                buffer.episodes.append({"seed": running_seed[i], "success": bool(info["success"][i]),
                                        "return": float(returns[i]), "chunks": int(lengths[i]), "first": bool(first[i]),
                                        **({"distance": float(info["distance"][i])} if "distance" in info else {})})
                if first[i]:
                    first_returns[i] = float(returns[i])
                first[i] = False
                running_seed[i] = rollout_seed(config_seed, later_episode(later_base, later, rank, world_size))
                new_seeds.append(running_seed[i])
                returns[i], lengths[i] = 0.0, 0
                later += 1
            obs, _ = reset_envs(envs, done, new_seeds)
    observations = [policy_observation(obs, i, embodiment, dataset) for i in range(n)]
    with torch.no_grad():
        batch, samples = policy.model_batch(observations)
        context = policy.model.context_from_frozen(policy.model.frozen_context(batch))
        time = torch.as_tensor(lengths / episode_chunks, dtype=torch.float32, device=device)
        last_value = value_head(policy.model.pooled_context(context), time,
                                critic_state(policy, observations, samples, value_head.state_width).to(device))
    buffer.first_returns = first_returns.to(device)
    return buffer, last_value, later_base + later * world_size
