"""The one way to make batched envs: ``make_vector_env`` for collection, RL and evaluation.

MuJoCo (one GL context each) and libsumo (one simulation per process) run asynchronously, one
subprocess per env; highway-env and single envs run synchronously. Observations hold a
``Text`` instruction, which shared memory cannot carry, so sub-envs pipe their observations.

Autoreset is *disabled*: the caller resets finished envs itself with ``reset_envs``, passing
the seed of each new episode. An episode's content then depends on its seed only, not on which
worker ran it or what ran before, so 1 env and N envs produce the same episodes.
"""

from __future__ import annotations

import os
import signal
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.vector import AsyncVectorEnv, AutoresetMode, SyncVectorEnv

from unified_vla.envs.base import execute_chunk
from unified_vla.envs.registration import check_progress_reward, register_all, suite_spec
from unified_vla.errors import ConfigError

VECTOR_MODES = ("auto", "sync", "async")


class ExpertActionInInfo(gym.Wrapper):
    """Puts the scripted expert's next action in ``info["expert_action"]`` and its plan of one
    chunk from the current state in ``info["expert_plan"]`` (``[chunk_size, c]``, the embodiment's
    chunk; its first row is the next action).

    The expert reads simulator ground truth, which lives inside the sub-process of an async
    vector env; computing it there keeps collection batched.
    """

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        from unified_vla.envs.experts import make_expert

        self.expert = make_expert(env, chunk_size=env.unwrapped.embodiment.chunk_size)

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        return obs, self._with_expert(info)

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        return obs, reward, terminated, truncated, self._with_expert(info)

    def _with_expert(self, info: dict) -> dict:
        plan = self.expert.act()  # [chunk_size, c]
        return {**info, "expert_action": plan[0], "expert_plan": plan}


class ProgressReward(gym.Wrapper):
    """Adds ``coef x (d_before - gamma x d_after)`` to each step's reward, ``d`` = ``info["distance"]`` to the named goal.

    Potential-based shaping (Ng et al. 1999) with the potential ``-coef x d`` and the learner's discount ``gamma``:
    the discounted return of an episode of T steps is the task's plus ``coef x (d_0 - gamma^T d_T)`` whatever the
    path, so the term cannot make a detour pay (``d - d'`` under ``gamma < 1`` pays ``(1 - gamma) coef d'`` every
    step, more the longer the drive stays far). ``gamma`` is the discount of the learner's step: wrapped outside
    ``ChunkedActions`` (``make_vector_env``) one step is one chunk, RL's PPO step; ``gamma`` 1 gives back the plain
    ``coef x (d_0 - d_end)`` at any granularity.

    The sparse task reward (1 on success) is kept and ``info["success"]`` is untouched, so success
    is scored as before; the term only tells a failed drive that ended near its goal from one that
    went elsewhere. Episodes from one layout (GRPO's groups) rank by success first as long as
    ``coef x success_radius < 1`` (the closest a failure ends is the radius), then by how close they ended.
    """

    def __init__(self, env: gym.Env, coef: float, gamma: float = 1.0) -> None:
        super().__init__(env)
        if not coef > 0:
            raise ConfigError("progress_reward", coef, "the coefficient of the distance term must be > 0")
        if not 0 < gamma <= 1:
            raise ConfigError("gamma", gamma, "the discount of the progress term's potential is in (0, 1]")
        self.coef, self.gamma = coef, gamma
        self._distance = None

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        self._distance = self._read(info)
        return obs, info

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        distance = self._read(info)
        reward = float(reward) + self.coef * (self._distance - self.gamma * distance)
        self._distance = distance
        return obs, reward, terminated, truncated, info

    def _read(self, info: dict) -> float:
        if "distance" not in info:
            raise ConfigError("progress_reward", self.coef, f"{self.env.spec.id if self.env.spec else self.env} "
                              "reports no info['distance'] to its goal, so it has no progress term")
        return float(info["distance"])


class ChunkedActions(gym.Wrapper):
    """One ``step`` executes a whole chunk ``[n, c]`` (one PPO step = one chunk, docs/design.md, "RL").

    The reward is the chunk's sum; ``info["chunk_steps"]`` says how many low-level steps ran
    before the episode ended (the rest of the chunk is not executed).
    """

    def __init__(self, env: gym.Env, chunk_size: int) -> None:
        super().__init__(env)
        if chunk_size < 1:
            raise ConfigError("chunk_size", chunk_size, "a chunk has at least one step")
        low, high = env.action_space.low, env.action_space.high
        self.action_space = gym.spaces.Box(
            np.broadcast_to(low, (chunk_size, *low.shape)).copy(),
            np.broadcast_to(high, (chunk_size, *high.shape)).copy(),
            dtype=np.float32,
        )

    def step(self, chunk):
        obs, reward, terminated, truncated, info, steps = execute_chunk(self.env, chunk)
        return obs, reward, terminated, truncated, {**info, "chunk_steps": steps}


def _factory(env_id: str, expert: bool, chunk_size: int | None, progress_reward: float, env_kwargs: dict[str, Any],
             progress_gamma: float = 1.0):
    creator = os.getpid()

    def make() -> gym.Env:
        if os.getpid() != creator:  # an async worker (AsyncVectorEnv also makes one env in the parent, for its spaces)
            # Ctrl-C reaches the whole process group: a worker that died of it leaves the parent a broken pipe (a
            # BrokenPipe / EOFError traceback per env) where the parent's own KeyboardInterrupt closes it cleanly
            signal.signal(signal.SIGINT, signal.SIG_IGN)
        register_all()  # a fresh subprocess has not imported unified_vla.envs yet
        env = gym.make(env_id, **env_kwargs)
        if expert:
            env = ExpertActionInInfo(env)
        if chunk_size is not None:
            env = ChunkedActions(env, chunk_size)
        if progress_reward:  # outside the chunking: the potential's step is the learner's (one chunk)
            env = ProgressReward(env, progress_reward, progress_gamma)
        return env

    return make


def make_vector_env(
    env_id: str,
    num_envs: int,
    mode: str = "auto",
    expert: bool = False,
    chunk_size: int | None = None,
    progress_reward: float = 0.0,
    progress_gamma: float = 1.0,
    **env_kwargs: Any,
) -> gym.vector.VectorEnv:
    """``num_envs`` copies of a suite env, with autoreset disabled (see ``reset_envs``).

    ``progress_reward`` > 0 adds the distance-progress term of ``ProgressReward`` (RL's option), potential-based
    with the discount ``progress_gamma`` per step of the returned env (a chunk, given ``chunk_size``)."""
    spec = suite_spec(env_id)
    if not isinstance(num_envs, int) or num_envs < 1:
        raise ConfigError("num_envs", num_envs, "at least 1")
    if mode not in VECTOR_MODES:
        raise ConfigError("mode", mode, f"allowed: {', '.join(VECTOR_MODES)}")
    if mode == "auto":
        mode = "async" if num_envs > 1 and spec.vector_mode == "async" else "sync"
    check_progress_reward(env_id, progress_reward)
    factories = [_factory(env_id, expert, chunk_size, progress_reward, dict(env_kwargs), progress_gamma)
                 for _ in range(num_envs)]
    if mode == "async":
        return AsyncVectorEnv(factories, shared_memory=False, context="spawn", autoreset_mode=AutoresetMode.DISABLED)
    return SyncVectorEnv(factories, autoreset_mode=AutoresetMode.DISABLED)


def reset_envs(envs: gym.vector.VectorEnv, mask: np.ndarray, seeds: list[int | None],
               options: list[dict[str, Any] | None] | None = None) -> tuple[dict, dict]:
    """Reset the envs where ``mask`` is True, each with its own episode seed (and, given ``options``, its own
    reset options, e.g. ``{"target": k}``: one per masked env, in the order of ``seeds``).

    A vector env's ``reset`` hands every env the same options, so envs with different ones are reset in one
    call per distinct options (the others answer with their current observation); the infos are merged."""
    mask = np.asarray(mask, dtype=bool)
    indices = np.flatnonzero(mask)
    full = [None] * envs.num_envs
    for index, seed in zip(indices, seeds, strict=True):
        full[index] = seed
    if options is None:
        envs._uvla_was_reset = getattr(envs, "_uvla_was_reset", False) or bool(mask.all())
        return envs.reset(seed=full, options={"reset_mask": mask})
    if not getattr(envs, "_uvla_was_reset", False):
        # an async vector env answers a masked reset with the others' last observations, and before its first
        # reset an env has none (the batch fails to assemble): reset them all once, then per options group
        envs.reset(seed=full)
        envs._uvla_was_reset = True
    groups: dict[tuple, list[int]] = {}
    for index, option in zip(indices, options, strict=True):
        groups.setdefault(tuple(sorted((option or {}).items())), []).append(int(index))
    obs, info = None, {}
    for key, members in groups.items():
        group = np.zeros(envs.num_envs, dtype=bool)
        group[members] = True
        obs, part = envs.reset(seed=[s if group[i] else None for i, s in enumerate(full)],
                               options={**dict(key), "reset_mask": group})
        info = _merge_infos(info, part)
    return obs, info


def _merge_infos(into: dict, part: dict) -> dict:
    """``part``'s per-env entries (where its ``_key`` mask is set) written over ``into``'s (gymnasium's layout)."""
    out = dict(into)
    for key, value in part.items():
        if key.startswith("_"):
            continue
        present = part.get(f"_{key}")
        if isinstance(value, dict):
            out[key] = _merge_infos(out.get(key, {}), value)
        elif key not in out or present is None:
            out[key], out[f"_{key}"] = value, present
        else:
            merged, seen = np.array(out[key], copy=True), np.array(out[f"_{key}"], copy=True)
            if merged.dtype != np.asarray(value).dtype:
                merged = merged.astype(object)
            merged[present] = np.asarray(value)[present]
            out[key], out[f"_{key}"] = merged, seen | present
    return {k: v for k, v in out.items() if v is not None}


def policy_observation(obs: dict, i: int, embodiment: str, dataset: str) -> dict:
    """Env ``i``'s observation from a vector env's batched one, as ``Policy`` takes it (evaluation and RL)."""
    return {
        "embodiment": embodiment,
        "dataset": dataset,
        "instruction": obs["instruction"][i],
        "images": {view: batch[i] for view, batch in obs["images"].items()},
        "state": obs["state"][i],
    }
