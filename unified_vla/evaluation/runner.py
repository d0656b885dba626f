"""Closed-loop evaluation of a checkpoint in the simulation suite.

The policy predicts one chunk per decision from the current observation; the env executes
its first ``execute_steps`` actions (default: the env's ``replan_every``, else half the chunk) and
the policy re-plans. Each
episode is seeded from ``seed + i`` — a range disjoint from the seeds ``uvla collect`` uses for
demonstrations (0, 1, 2, ...), so evaluation layouts are never training layouts.

Each decision's initial flow noise comes from its own generator, seeded by ``(episode seed, decision
index)`` (``decision_noise``). Drawn from one stream shared by the batch, an episode's noise depended on
which env ran it and on how long the other episodes took, so the same checkpoint read 61% or 67% with
``--num-envs``; keyed by episode and decision it is the same whatever ``--num-envs`` and whatever the
other episodes do, and two checkpoints evaluated on the same seeds start every decision from the same
numbers (common random numbers: their difference is the checkpoints', not the draw's).
"""

from __future__ import annotations

import inspect
import json
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from unified_vla.errors import ConfigError
from unified_vla.evaluation.stats import summarize

EVAL_SEED_BASE = 1_000_000


def decision_noise_seed(episode_seed: int, decision: int) -> int:
    """The generator seed of one decision's noise: SeedSequence hashes the pair, so nearby episode seeds and
    decision indices give unrelated streams (``seed + decision`` would make episode i's decision 1 episode
    i + 1's decision 0)."""
    if episode_seed < 0 or decision < 0:
        raise ConfigError("seed", episode_seed if episode_seed < 0 else decision, "episode seeds and decisions are >= 0")
    return int(np.random.SeedSequence([int(episode_seed), int(decision)]).generate_state(1, np.uint64)[0])


def decision_noise(episode_seed: int, decision: int, shape: Sequence[int]) -> torch.Tensor:
    """The N(0, I) initial flow noise ``[H, K]`` of decision ``decision`` (0 = first) of the episode ``episode_seed``."""
    generator = torch.Generator().manual_seed(decision_noise_seed(episode_seed, decision))
    return torch.randn(tuple(shape), generator=generator)


@dataclass(frozen=True)
class Episode:
    """One episode to run: its seed (the room and everything drawn at reset), reset options, extra record fields."""

    seed: int
    options: dict[str, Any] | None = None
    fields: dict[str, Any] = field(default_factory=dict)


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
    if episodes < 1:
        raise ConfigError("--episodes", episodes, "at least 1")
    if seed < 0:
        raise ConfigError("--seed", seed, "at least 0")
    with EvalEnvs(policy, env_id, min(num_envs, episodes), split=split, execute_steps=execute_steps,
                  env_kwargs=env_kwargs) as run:
        records = run.episodes([Episode(seed + i) for i in range(episodes)], dataset=dataset, recorder=recorder,
                               progress=progress)
    summary = summarize(records)
    summary.update(env=env_id, split=split, dataset=dataset, execute_steps=run.steps, seed=seed, records=records)
    return summary


class EvalEnvs:
    """The vector env of an evaluation and the closed loop over it (``evaluate``, counterfactual evaluation)."""

    def __init__(self, policy, env_id: str, num_envs: int, *, split: str = "train", execute_steps: int | None = None,
                 env_kwargs: dict[str, Any] | None = None) -> None:
        from unified_vla.embodiment import load_embodiment
        from unified_vla.envs.registration import suite_spec
        from unified_vla.envs.vector import make_vector_env

        spec = suite_spec(env_id)
        self.policy, self.env_id = policy, env_id
        # the prompt the checkpoint trained with (a Policy's), else the shipped one (a serving client's)
        self.body = policy.embodiment(spec.embodiment) if hasattr(policy, "embodiment") else load_embodiment(spec.embodiment)
        chunk_steps = policy.processor.chunk_steps(self.body)
        self.steps = spec.execute_steps(chunk_steps) if execute_steps is None else execute_steps
        if not 1 <= self.steps <= chunk_steps:
            raise ConfigError("--execute-steps", execute_steps, f"must be within 1..{chunk_steps} (the predicted chunk)")
        if not isinstance(num_envs, int) or num_envs < 1:
            raise ConfigError("--num-envs", num_envs, "at least 1")
        # None: a policy that draws its own randomness (a scripted one, a LeRobot peer) gets torch's global
        # generator, seeded from the first episode seed: reproducible for one --num-envs, not across them
        self.noise_shape = _noise_shape(policy)
        self.noise_keyword = noise_keyword(policy)
        self.num_envs = num_envs
        # Simulators that want a process each (MuJoCo GL, libsumo) never run in this process, even
        # for one env: the trainer's process may already hold GL state from other simulators.
        mode = "async" if spec.vector_mode == "async" else "sync"
        self.envs = make_vector_env(env_id, num_envs, mode=mode, chunk_size=self.steps, split=split, **(env_kwargs or {}))

    def __enter__(self) -> EvalEnvs:
        return self

    def __exit__(self, *exc) -> None:
        self.envs.close()

    def reset_infos(self, seeds: list[int], options: dict[str, Any] | None = None) -> list[dict[str, Any]]:
        """Each seed's reset info (scalars), reset ``num_envs`` at a time: what a room holds before running it."""
        from unified_vla.envs.vector import reset_envs

        out = []
        for start in range(0, len(seeds), self.num_envs):
            batch = seeds[start : start + self.num_envs]
            mask = np.zeros(self.num_envs, dtype=bool)
            mask[: len(batch)] = True
            _, info = reset_envs(self.envs, mask, batch, [options] * len(batch))
            out += [_final_info(info, i) for i in range(len(batch))]
        return out

    def episodes(self, episodes: list[Episode], *, dataset: str, recorder: Any | None = None,
                 progress: bool = True) -> list[dict]:
        """Run ``episodes`` (in any order over the envs: each one's outcome depends on it alone); one record each,
        in the order given."""
        from unified_vla.envs.vector import policy_observation, reset_envs

        envs, num_envs, steps, policy, env_id = self.envs, self.num_envs, self.steps, self.policy, self.env_id
        low, high = envs.single_action_space.low[0], envs.single_action_space.high[0]  # one step of the [steps, c] box
        records: list[dict | None] = [None] * len(episodes)
        running: list[int | None] = [None] * num_envs
        decisions = [0] * num_envs
        next_episode = 0
        with_options = any(e.options for e in episodes)

        def launch(mask: np.ndarray):
            nonlocal next_episode
            seeds, options = [], []
            for index in np.flatnonzero(mask):
                if next_episode < len(episodes):
                    running[index] = next_episode
                    seeds.append(episodes[next_episode].seed)
                    options.append(episodes[next_episode].options)
                    next_episode += 1
                else:
                    running[index] = None
                    seeds.append(None)
                    options.append(None)
                decisions[index] = 0
            return reset_envs(envs, mask, seeds, options if with_options else None)

        bar = _progress(env_id, len(episodes)) if progress else None
        # torch's global generator is seeded from the first episode seed (and the caller's state restored after) for
        # policies that draw their own noise; the others get each decision's noise from its own generator
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(episodes[0].seed)
            try:
                obs, _ = launch(np.ones(num_envs, dtype=bool))
                while any(r is not None for r in running):
                    observations = [policy_observation(obs, i, self.body.name, dataset) for i in range(num_envs)]
                    active = [i for i in range(num_envs) if running[i] is not None]  # idle envs need no prediction
                    noise = None
                    if self.noise_shape is not None:
                        noise = torch.stack([decision_noise(episodes[running[i]].seed, decisions[i], self.noise_shape)
                                             for i in active])  # [B, H, K]
                    predicted = predict(policy, [observations[i] for i in active], noise, self.noise_keyword)
                    chunks = [np.zeros_like(low, shape=(steps, *low.shape)) for _ in range(num_envs)]
                    for i, chunk in zip(active, predicted, strict=True):
                        if not np.isfinite(np.asarray(chunk)[:steps]).all():  # NaN actions never reach a simulator
                            episode = episodes[running[i]]
                            raise ConfigError("policy actions", "NaN/inf", f"predicted at decision {decisions[i] + 1} of "
                                              f"episode {running[i]} (seed {episode.seed}); not sent to {env_id}: "
                                              "the checkpoint's weights or normalisation stats are broken")
                        chunks[i] = chunk
                    actions = np.stack([np.clip(np.asarray(c)[:steps], low, high) for c in chunks]).astype(np.float32)
                    if recorder is not None and running[0] is not None:
                        recorder.log_decision(running[0], decisions[0], observations[0], actions[0])
                    obs, _, terminated, truncated, info = envs.step(actions)
                    done = np.logical_or(terminated, truncated)
                    for i in range(num_envs):
                        decisions[i] += 1
                        if done[i] and running[i] is not None:
                            episode = episodes[running[i]]
                            records[running[i]] = {"episode": running[i], **episode.fields, "seed": episode.seed,
                                                   "instruction": observations[i]["instruction"],
                                                   "success": bool(info["success"][i]), "decisions": decisions[i],
                                                   **_final_info(info, i)}
                            if recorder is not None and i == 0:
                                recorder.log_outcome(running[i], bool(info["success"][i]))
                            if bar is not None:
                                bar[0].update(bar[1], advance=1)
                    if done.any():
                        obs, _ = launch(done)
            finally:
                if bar is not None:
                    bar[0].stop()
        return records


def predict(policy, observations: list[dict], noise: torch.Tensor | None, keyword: str | None = None) -> list[np.ndarray]:
    """The policy's chunks for ``observations`` from this N(0, I) draw ``[B, H, K]`` (None: it draws its own).

    The draw is the policy's ``eps`` where it takes one (``Policy``: an RL ``actor: noise`` checkpoint turns it into
    ``mean + std * eps``, so its episodes are seeded per decision too and the actor is not bypassed); a policy that
    takes only ``noise`` (a ``RemotePolicy``) gets it as the noise. ``keyword``: ``noise_keyword(policy)``, when the
    caller has it (an evaluation asks once, not per decision)."""
    if noise is None:
        return policy.predict_batch(observations)
    return policy.predict_batch(observations, **{keyword or noise_keyword(policy): noise})


def noise_keyword(policy) -> str | None:
    """How the policy's ``predict_batch`` takes a N(0, I) draw: ``"eps"``, ``"noise"``, or None (it takes none)."""
    try:
        parameters = inspect.signature(policy.predict_batch).parameters
    except (TypeError, ValueError):
        return None
    return next((name for name in ("eps", "noise") if name in parameters), None)


def _noise_shape(policy) -> tuple[int, int] | None:
    """``(H, K)`` of the policy's initial flow noise where its ``predict_batch`` takes one (a ``Policy``, a
    ``RemotePolicy``); None for a policy that takes none (scripted policies, LeRobot peers)."""
    if noise_keyword(policy) is None:
        return None
    shape = getattr(policy, "noise_shape", None)
    preset = getattr(getattr(policy, "model", None), "preset", None)
    if shape is None and preset is not None:
        shape = (preset.action.horizon, preset.action.action_dim)
    return None if shape is None else (int(shape[0]), int(shape[1]))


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
