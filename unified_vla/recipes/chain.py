"""The stage chain every recipe runs: data preparation, a preset's own chain of stages, one stage kept or resumed,
and the evaluation of a checkpoint.

``uvla demo`` (its staged recipe), ``make results`` / ``results-rl`` and ``uvla compare`` all train through
``train_stage`` and plan their stages with ``stage_chain``, which honours ``preset.chain``: Qwen-VLA warm-starts
with T2A before CPT; a preset without T2A (pi0's own recipe, ``qwen-vla-tiny-no-t2a``) spends the same pre-SFT
steps on CPT from scratch. A complete run is kept, an interrupted one resumes from its newest checkpoint, so
re-running a recipe continues where it stopped.
"""

from __future__ import annotations

import os
import statistics
import subprocess
import time
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from unified_vla.errors import ConfigError
from unified_vla.recipes.budgets import EVAL_ENVS, STAGE_MIXTURES
from unified_vla.reporting import say

STAGES = ("t2a", "cpt", "sft")


def short_env_name(env_id: str) -> str:
    """``uvla/MobileNav-v0`` -> ``MobileNav``."""
    return env_id.removeprefix("uvla/").removesuffix("-v0")


def chosen_envs(envs, offered, command: str) -> tuple[str, ...]:
    """The envs a recipe runs (``--env``, repeatable; none: every env it ``offered``), in ``offered``'s order; an env
    it does not offer is refused by name (``command``: how the refusal names the recipe)."""
    if not envs:
        return tuple(offered)
    for env_id in envs:
        if env_id not in offered:
            raise ConfigError("--env", env_id, f"{command} trains {', '.join(offered)}")
    return tuple(env_id for env_id in offered if env_id in envs)


# ---------------------------------------------------------------- the chain of stages
@dataclass(frozen=True)
class StagePlan:
    stage: str  # t2a | cpt | sft
    steps: int  # with a time budget: the most it may train (its schedule's length)
    init: str | None  # the stage whose run initialises this one (None: from scratch)
    seconds: float | None = None  # its share of a time budget (the run's max_seconds); None: steps only


def stage_chain(preset, steps: Any, seconds: float | None = None) -> list[StagePlan]:
    """A preset's own chain (``preset.chain``: T2A before CPT or not) at a budget of ``steps`` per stage (a mapping
    or an object with ``t2a`` / ``cpt`` / ``sft``): equal pre-SFT and SFT steps for every preset. With ``seconds``
    (--budget-seconds) each stage gets its share of them, in its steps' proportion of the chain's, so every family
    spends the same seconds before SFT and on SFT, as it does steps."""
    t2a, cpt, sft = (steps[k] if isinstance(steps, Mapping) else getattr(steps, k) for k in STAGES)
    if not preset.chain.t2a or t2a == 0:
        chain = [StagePlan("cpt", t2a + cpt, None), StagePlan("sft", sft, "cpt")]
    else:
        chain = [StagePlan("t2a", t2a, None), StagePlan("cpt", cpt, "t2a"), StagePlan("sft", sft, "cpt")]
    if seconds is None:
        return chain
    total = sum(plan.steps for plan in chain)
    return [StagePlan(plan.stage, plan.steps, plan.init, seconds * plan.steps / total) for plan in chain]


def schedule_overrides(steps: int) -> dict[str, int]:
    """A short run's warm-up and logging cadence: a quarter of the steps at most warms up, ~5 log rows at least."""
    return {"steps": steps, "warmup_steps": min(20, steps // 4), "log_every": max(1, min(10, steps // 5))}


def train_stage(stage: str, preset: str, overrides: dict, run_dir: Path, init: str | None, label: str | None = None):
    """Run one stage in this process: ``preset``'s shipped config + ``overrides`` (which hold ``steps``). A run whose
    newest checkpoint is its last step is kept, an interrupted one resumes from its newest checkpoint."""
    from unified_vla.training.checkpoint import list_checkpoints
    from unified_vla.training.config import shipped_stage_config
    from unified_vla.training.run import TrainResult
    from unified_vla.training.stage_scripts import load_stage_module

    config = shipped_stage_config(stage, preset, overrides)
    done = list_checkpoints(run_dir)
    if finished(done, config.steps):
        say(f"{label or stage}: complete in {run_dir}, kept")
        return TrainResult(run_dir=run_dir, step=config.steps, final_loss=final_loss(done[-1]), checkpoint=done[-1])
    return load_stage_module(stage).main(config, run_dir, init=init, resume=bool(done))


def finished(checkpoints: list[Path], steps: int) -> bool:
    """Whether a run's newest complete checkpoint (``list_checkpoints`` order) is its last step."""
    from unified_vla.training.checkpoint import checkpoint_step

    return bool(checkpoints) and checkpoint_step(checkpoints[-1]) == steps


def final_loss(checkpoint: Path) -> float:
    from unified_vla.training.checkpoint import load_checkpoint

    meta, _ = load_checkpoint(checkpoint)
    return float(meta.trainer_state.get("loss", float("nan")))


def mean_and_std(values: list[float]) -> tuple[float, float]:
    """Mean and sample standard deviation (ddof=1) of per-seed values, the std 0.0 for one seed: how every recipe
    (make results, uvla compare, uvla transfer) reports a number over its training seeds."""
    return statistics.fmean(values), statistics.stdev(values) if len(values) > 1 else 0.0


def train_seconds(checkpoint: Path) -> float | None:
    """The wall-clock seconds of a run's training loop up to ``checkpoint``, summed over its resumes (the trainer
    records them in every checkpoint, so a kept run still reports its time; process start-up is not counted).
    None: a checkpoint from before they were recorded."""
    from unified_vla.training.checkpoint import load_checkpoint
    from unified_vla.training.run import TRAIN_SECONDS_KEY

    meta, _ = load_checkpoint(checkpoint)
    seconds = meta.trainer_state.get(TRAIN_SECONDS_KEY)
    return None if seconds is None else float(seconds)


# ---------------------------------------------------------------- stages as their own processes
@dataclass(frozen=True)
class TrainJob:
    """One ``uvla stage`` run of a recipe, as its own process."""

    label: str  # "start MobileNav", "sft MobileNav"
    run_dir: Path
    steps: int
    command: list[str]  # without --resume


def available_cores() -> int:
    """The cores this process may run on (its CPU affinity where the OS reports one, else ``os.cpu_count()``)."""
    if hasattr(os, "sched_getaffinity"):
        return len(os.sched_getaffinity(0))
    return os.cpu_count() or 1


def train_chains(chains: dict[str, list[TrainJob]], jobs: int | None = None) -> None:
    """Run each chain's jobs in order, at most ``jobs`` chains at a time (default: one per core, ``available_cores``:
    more training processes than cores only slow each other down), started in the mapping's order. A complete run
    is kept without taking a slot, an interrupted one resumes; a failed run stops the others and raises."""
    from unified_vla.training.checkpoint import list_checkpoints

    jobs = available_cores() if jobs is None else jobs
    if jobs < 1:
        raise ConfigError("--jobs", jobs, "at least 1 training process at a time")
    queues = {key: list(chain) for key, chain in chains.items()}
    running: dict[str, tuple[TrainJob, Path, subprocess.Popen]] = {}
    try:
        while queues or running:
            for key in [k for k in queues if k not in running]:
                if len(running) >= jobs:
                    break
                while queues[key]:
                    job = queues[key].pop(0)
                    done = list_checkpoints(job.run_dir)
                    if finished(done, job.steps):
                        say(f"{job.label}: complete in {job.run_dir}, kept")
                        continue
                    log = job.run_dir.with_name(f"{job.run_dir.name}.log")  # not with_suffix: rl-progress0.5-seed0
                    say(f"{job.label}: {job.steps} steps in {job.run_dir}, log {log}")
                    with log.open("a") as stream:  # the child keeps its own copy of the descriptor
                        process = subprocess.Popen([*job.command, *(["--resume"] if done else [])], stdout=stream,
                                                   stderr=subprocess.STDOUT)
                    running[key] = (job, log, process)
                    break
                if not queues[key]:
                    del queues[key]
            for key, (job, log, process) in list(running.items()):
                code = process.poll()
                if code is None:
                    continue
                del running[key]
                if code != 0:
                    raise ConfigError("--results", job.label, f"its run failed (exit {code}); see {log}")
            if running:
                time.sleep(0.5)
    finally:  # interrupted or failed: stop the other chains too (every run resumes from its newest checkpoint)
        for _, _, process in running.values():
            if process.poll() is None:
                process.terminate()


# ---------------------------------------------------------------- data
def collected(root: Path, episodes: int) -> bool:
    """Whether ``root`` holds a complete collection of ``episodes`` (then it is kept).

    ``uvla collect`` writes the episode seeds last, so a collection without them was interrupted
    and is collected again; a complete one of another size is refused rather than replaced."""
    from unified_vla.data.collect import collected_episodes

    found = collected_episodes(root)
    if found is not None and found != episodes:
        raise ConfigError("--out", str(root), f"holds a collection of {found} episodes where this budget "
                          f"collects {episodes}; choose another --out or pass --fresh")
    return found is not None


def collect_demos(env_id: str, root: Path, episodes: int, num_envs: int, **options) -> bool:
    """``episodes`` expert demonstrations of ``env_id`` in ``root``, unless a complete collection is there.
    Returns whether it collected (False: the complete collection was kept)."""
    from unified_vla.data.collect import collect

    if collected(root, episodes):
        return False
    say(f"collecting {episodes} expert episodes of {env_id}" + (f" (noise {options['noise']})" if options.get("noise") else ""))
    root.parent.mkdir(parents=True, exist_ok=True)
    collect(env_id, episodes=episodes, out=root, num_envs=num_envs, overwrite=root.exists(), show_progress=True,
            **options)
    return True


def prepare_data(budget, data_root: Path, num_envs: int, mixtures=None, eval_envs=EVAL_ENVS) -> None:
    """Collect the evaluated envs' demos (more episodes), then every other dataset the mixtures name.

    ``mixtures`` (default: the demo's ``STAGE_MIXTURES``) and ``eval_envs`` let ``uvla compare`` prepare the same way."""
    from unified_vla.data.mixture import load_mixture
    from unified_vla.data.prepare import prepare_mixture

    mixtures = list(STAGE_MIXTURES.values() if mixtures is None else mixtures)
    for mixture in mixtures:
        spec, _ = load_mixture(mixture)
        for entry in spec.datasets:
            if entry.create is not None and entry.create.env in eval_envs:
                collect_demos(entry.create.env, data_root / entry.path, budget.eval_env_episodes, num_envs)
    for mixture in mixtures:
        rows = prepare_mixture(mixture, stage=None, data_root=data_root, episodes=budget.other_episodes,
                               hands_episodes=budget.hands_episodes, vl_samples=budget.vl_samples, resolution=64,
                               num_envs=num_envs, seed=0, redo_incomplete=True)  # the recipe owns its data folder
        kept = [row.name for row in rows if row.how == "-"]
        if kept:
            say(f"{mixture}: kept {len(kept)} complete datasets ({', '.join(kept)})")


START_FRAMES = [0, 1]  # a mixture entry's episode_frames for each episode's first frame: where the instruction picks the target


def results_mixtures(out: Path, name: str, data: Path) -> tuple[Path, Path]:
    """The start-frame mixture (each episode's frame 0, for the cpt stage) and the whole-episode one (for sft)."""
    import yaml

    entry = {"path": str(data.resolve()), "weight": 1.0, "loss": "action"}
    mixtures = []
    for stem, extra, description in (
            (f"{name}_start", {"name": f"{name}_start", "episode_frames": START_FRAMES, "stages": ["cpt"]},
             "each episode's first frame: where the instruction picks the target"),
            (name, {"stages": ["sft"]}, "whole episodes")):
        path = out / f"{stem}.yaml"  # a mixture's name is its file's stem
        path.write_text(yaml.safe_dump({"name": stem, "description": f"{name} demos for the results run, {description}",
                                        "datasets": [{**entry, **extra}]}, sort_keys=False))
        mixtures.append(path)
    return mixtures[0], mixtures[1]


# ---------------------------------------------------------------- evaluation
def eval_file(checkpoint: Path, env_id: str, split: str) -> Path:
    """Where ``evaluate_checkpoint`` saves one evaluation's summary (every episode's seed and outcome)."""
    return checkpoint / "eval" / f"{env_id.replace('/', '_')}-{split}.json"


def evaluate_checkpoint(checkpoint: Path, env_ids, episodes: int, num_envs: int,
                        splits: tuple[str, ...] = ("train", "heldout"), counterfactual_rooms: int = 0) -> list[dict]:
    """Train and held-out (``splits``) success of one checkpoint in each env, re-planning at each env's default
    interval; each summary is saved at ``eval_file``. ``counterfactual_rooms`` > 0: in the envs whose instruction
    names one target of the room (``TARGETED_ENVS``), also that many train rooms once per target
    (``uvla eval --counterfactual``), a row with split ``counterfactual`` and its ``blind_bound``."""
    import torch

    from unified_vla.envs.base import TARGETED_ENVS
    from unified_vla.envs.registration import suite_spec
    from unified_vla.evaluation.counterfactual import counterfactual_evaluate
    from unified_vla.evaluation.runner import evaluate, save_results
    from unified_vla.policy import dataset_for_embodiment, load_policy

    torch.set_num_threads(1)  # the envs run in their own processes beside the policy
    policy, meta, stats = load_policy(checkpoint)
    rows = []
    for env_id in env_ids:
        embodiment = suite_spec(env_id).embodiment
        dataset = dataset_for_embodiment(stats, embodiment, None)
        # Receding horizon: each env's default (EnvSpec.replan_every, else half the chunk).
        for split in splits:
            summary = evaluate(policy, env_id, episodes, dataset=dataset, split=split, num_envs=num_envs)
            save_results(summary, eval_file(checkpoint, env_id, split))
            rows.append({k: summary[k] for k in ("env", "split", "episodes", "successes", "success_rate", "ci95",
                                                 "execute_steps")})
        if counterfactual_rooms and env_id in TARGETED_ENVS:
            summary = counterfactual_evaluate(policy, env_id, counterfactual_rooms, dataset=dataset, split="train",
                                              num_envs=num_envs)
            save_results(summary, eval_file(checkpoint, env_id, "counterfactual"))
            rows.append({**{k: summary[k] for k in ("env", "episodes", "successes", "success_rate", "ci95",
                                                    "execute_steps", "blind_bound")}, "split": "counterfactual"})
    return rows
