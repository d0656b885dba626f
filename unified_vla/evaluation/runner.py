"""Closed-loop evaluation of a checkpoint in the simulation suite.

The policy predicts one chunk per decision from the current observation; the env executes
its first ``execute_steps`` actions (default: the env's ``replan_every``, else half the chunk) and
the policy re-plans. Each
episode is seeded from ``seed + i`` — a range disjoint from the seeds ``uvla collect`` uses for
demonstrations (0, 1, 2, ...), so evaluation layouts are never training layouts.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import torch

from unified_vla.errors import ConfigError
from unified_vla.evaluation.stats import summarize

EVAL_SEED_BASE = 1_000_000


def evaluate(
    policy,
    env_id: str,
    episodes: int,
    *,
    dataset: str,
    split: str = "train",
    num_envs: int = 1,
    seed: int = EVAL_SEED_BASE,
    execute_steps: int | None = None,
    env_kwargs: dict[str, Any] | None = None,
    recorder: Any | None = None,
    progress: bool = True,
) -> dict:
    """Run ``episodes`` closed-loop episodes; returns the summary with one record per episode."""
    from unified_vla.embodiment import load_embodiment
    from unified_vla.envs.registration import suite_spec
    from unified_vla.envs.vector import make_vector_env, policy_observation, reset_envs

    if episodes < 1:
        raise ConfigError("--episodes", episodes, "at least 1")
    spec = suite_spec(env_id)
    # the prompt the checkpoint trained with (a Policy's), else the shipped one (a serving client's)
    body = policy.embodiment(spec.embodiment) if hasattr(policy, "embodiment") else load_embodiment(spec.embodiment)
    chunk_steps = policy.processor.chunk_steps(body)
    steps = spec.execute_steps(chunk_steps) if execute_steps is None else execute_steps
    if not 1 <= steps <= chunk_steps:
        raise ConfigError("--execute-steps", execute_steps, f"must be within 1..{chunk_steps} (the predicted chunk)")
    num_envs = min(num_envs, episodes)
    # Simulators that want a process each (MuJoCo GL, libsumo) never run in this process, even
    # for one env: the trainer's process may already hold GL state from other simulators.
    mode = "async" if spec.vector_mode == "async" else "sync"
    envs = make_vector_env(env_id, num_envs, mode=mode, chunk_size=steps, split=split, **(env_kwargs or {}))
    low, high = envs.single_action_space.low[0], envs.single_action_space.high[0]  # one step of the [steps, c] box
    records: list[dict] = []
    running: list[int | None] = [None] * num_envs
    decisions = [0] * num_envs
    next_episode = 0

    def launch(mask: np.ndarray):
        nonlocal next_episode
        seeds = []
        for index in np.flatnonzero(mask):
            if next_episode < episodes:
                running[index] = next_episode
                seeds.append(seed + next_episode)
                next_episode += 1
            else:
                running[index] = None
                seeds.append(None)
            decisions[index] = 0
        return reset_envs(envs, mask, seeds)

    bar = _progress(env_id, episodes) if progress else None
    # The policy's flow noise comes from torch's global generator: seed it from the episode seeds' base (and restore
    # the caller's state after) so the same checkpoint, seeds and --num-envs print the same success every time.
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        try:
            obs, _ = launch(np.ones(num_envs, dtype=bool))
            while any(r is not None for r in running):
                observations = [policy_observation(obs, i, body.name, dataset) for i in range(num_envs)]
                chunks = policy.predict_batch(observations)
                for i, chunk in enumerate(chunks):  # NaN actions never reach a simulator (they read as failures)
                    if running[i] is not None and not np.isfinite(np.asarray(chunk)[:steps]).all():
                        raise ConfigError("policy actions", "NaN/inf", f"predicted at decision {decisions[i] + 1} of "
                                          f"episode {running[i]} (seed {seed + running[i]}); not sent to {env_id}: "
                                          "the checkpoint's weights or normalisation stats are broken")
                actions = np.stack([np.clip(c[:steps], low, high) for c in chunks]).astype(np.float32)  # [N, steps, c]
                if recorder is not None and running[0] is not None:
                    recorder.log_decision(running[0], decisions[0], observations[0], actions[0])
                obs, _, terminated, truncated, info = envs.step(actions)
                done = np.logical_or(terminated, truncated)
                for i in range(num_envs):
                    decisions[i] += 1
                    if done[i] and running[i] is not None:
                        records.append({"episode": running[i], "seed": seed + running[i],
                                        "instruction": observations[i]["instruction"],
                                        "success": bool(info["success"][i]), "decisions": decisions[i],
                                        **_final_info(info, i)})
                        if recorder is not None and i == 0:
                            recorder.log_outcome(running[i], bool(info["success"][i]))
                        if bar is not None:
                            bar[0].update(bar[1], advance=1)
                if done.any():
                    obs, _ = launch(done)
        finally:
            if bar is not None:
                bar[0].stop()
            envs.close()
    records.sort(key=lambda r: r["episode"])
    summary = summarize(records)
    summary.update(env=env_id, split=split, dataset=dataset, execute_steps=steps, seed=seed, records=records)
    return summary


def save_results(summary: dict, path: str | Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(summary, indent=2))
    return path


def _final_info(info: dict, i: int) -> dict[str, Any]:
    """The env's own end-of-episode diagnostics (e.g. ``distance`` to the goal, the ``goal`` named),
    so a failed episode says how it failed; ``success`` and ``task`` are recorded already."""
    out: dict[str, Any] = {}
    for key, values in info.items():
        present = info.get(f"_{key}")  # gymnasium's per-env mask of the key
        if key.startswith("_") or key in ("success", "task") or (present is not None and not present[i]):
            continue
        value = values[i].item() if isinstance(values[i], np.generic) else values[i]
        if isinstance(value, (bool, int, float, str)):
            out[key] = round(value, 4) if isinstance(value, float) else value
    return out


class RerunRecorder:
    """Logs the first env's decisions (images per view, executed chunk) and outcomes to a .rrd file."""

    def __init__(self, path: str | Path) -> None:
        import rerun as rr

        self.rr = rr
        rr.init("uvla_eval", spawn=False)
        rr.save(str(path))
        self.t = 0

    def log_decision(self, episode: int, decision: int, observation: dict, chunk: np.ndarray) -> None:
        rr = self.rr
        rr.set_time("decision", sequence=self.t)
        for view, image in observation["images"].items():
            rr.log(f"episode_{episode}/camera/{view}", rr.Image(image))
        for channel in range(chunk.shape[1]):
            rr.log(f"episode_{episode}/action/ch{channel}", rr.Scalars([float(chunk[0, channel])]))
        rr.log(f"episode_{episode}/instruction", rr.TextLog(observation["instruction"]))
        self.t += 1

    def log_outcome(self, episode: int, success: bool) -> None:
        self.rr.log(f"episode_{episode}/success", self.rr.Scalars([1.0 if success else 0.0]))


def _progress(env_id: str, total: int):
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    bar = Progress(TextColumn(f"[bold]eval[/] {env_id}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn())
    task = bar.add_task("eval", total=total)
    bar.start()
    return bar, task
