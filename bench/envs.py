"""Simulation suite throughput, and expert vs random success rates.

Prints JSON. Default: env steps/s per env at 64x64 and 224x224, one env in this process vs
``make_vector_env`` with 2 envs (subprocesses for MuJoCo and SUMO, in-process for highway-env),
actions drawn uniformly from the action space, rendering every step (what collection and
evaluation pay). ``--success N``: the scripted expert's and a uniform-random policy's success
over seeds 0..N-1 instead (64x64, train split).

    .venv/bin/python bench/envs.py                     # throughput
    .venv/bin/python bench/envs.py --success 100       # success rates (minutes)
    .venv/bin/python bench/envs.py --envs uvla/MobileNav-v0 --steps 100
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time

import gymnasium as gym
import numpy as np

import unified_vla.envs  # noqa: F401  (registers the ids)
from unified_vla.envs import SUITE
from unified_vla.envs.experts import make_expert
from unified_vla.envs.vector import make_vector_env, reset_envs


def single_rate(env_id: str, resolution: int, steps: int) -> float:
    env = gym.make(env_id, resolution=resolution)
    rng = np.random.default_rng(0)
    env.action_space.seed(0)
    env.reset(seed=0)
    env.step(env.action_space.sample())  # warm caches
    start = time.perf_counter()
    for i in range(steps):
        _, _, terminated, truncated, _ = env.step(env.action_space.sample())
        if terminated or truncated:
            env.reset(seed=int(rng.integers(1 << 30)))
    rate = steps / (time.perf_counter() - start)
    env.close()
    return rate


def vector_rate(env_id: str, resolution: int, steps: int, num_envs: int) -> float:
    envs = make_vector_env(env_id, num_envs, resolution=resolution)
    envs.action_space.seed(0)
    envs.reset(seed=list(range(num_envs)))
    envs.step(envs.action_space.sample())
    seed = num_envs
    start = time.perf_counter()
    for _ in range(steps // num_envs):
        _, _, terminated, truncated, _ = envs.step(envs.action_space.sample())
        done = np.logical_or(terminated, truncated)
        if done.any():
            reset_envs(envs, done, list(range(seed, seed + int(done.sum()))))
            seed += int(done.sum())
    rate = (steps // num_envs) * num_envs / (time.perf_counter() - start)
    envs.close()
    return rate


def success_rates(env_id: str, episodes: int) -> dict:
    env = gym.make(env_id)
    expert = make_expert(env)
    env.action_space.seed(0)
    out = {}
    for policy in ("expert", "random"):
        wins, lengths = 0, []
        for seed in range(episodes):
            obs, _ = env.reset(seed=seed)
            for step in range(env.spec.max_episode_steps):
                action = expert.act(obs)[0] if policy == "expert" else env.action_space.sample()
                obs, _, terminated, truncated, info = env.step(action)
                if terminated or truncated:
                    break
            wins += bool(info["success"])
            lengths.append(step + 1)
        out[policy] = {"success": wins / episodes, "episodes": episodes, "mean_steps": float(np.mean(lengths))}
    env.close()
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--envs", nargs="*", default=list(SUITE))
    parser.add_argument("--steps", type=int, default=200, help="steps per measurement")
    parser.add_argument("--resolutions", nargs="*", type=int, default=[64, 224])
    parser.add_argument("--num-envs", type=int, default=2)
    parser.add_argument("--success", type=int, default=0, help="measure success over this many seeds instead")
    args = parser.parse_args()
    machine = {"cpus": os.cpu_count(), "processor": platform.processor() or platform.machine(),
               "mujoco_gl": os.environ.get("MUJOCO_GL", "egl")}
    if args.success:
        report = {"benchmark": "env_success", "machine": machine,
                  "results": {env_id: success_rates(env_id, args.success) for env_id in args.envs}}
    else:
        results = []
        for env_id in args.envs:
            for resolution in args.resolutions:
                results.append({"env": env_id, "resolution": resolution, "mode": "single", "num_envs": 1,
                                "steps_per_s": round(single_rate(env_id, resolution, args.steps), 1)})
                results.append({"env": env_id, "resolution": resolution, "mode": "vector", "num_envs": args.num_envs,
                                "vector_kind": SUITE[env_id].vector_mode,
                                "steps_per_s": round(vector_rate(env_id, resolution, args.steps, args.num_envs), 1)})
        report = {"benchmark": "env_steps_per_s", "machine": machine, "results": results}
    print(json.dumps(report, indent=2))


if __name__ == "__main__":
    main()
