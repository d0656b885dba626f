"""``make results`` (``uvla demo --results``): the run behind the README's best result per env, on 3 training seeds.

The tiny model cannot learn the evaluated tasks through the staged recipe on a CPU budget, so per evaluated env it
trains on that env's DART-noised demos in two runs — a start-frame stage (``uvla stage cpt`` on each episode's first
frame only, where the instruction picks the target) then SFT teleop on whole episodes from it — once per training
seed of the budget (``--set seed=K`` on both runs; the same demos for every seed). The (env, seed) chains run at
most one per ``nproc`` cores (``recipes.chain.train_chains``): ``make results`` trains each run on both cores
(``--nproc 2``, the batch split over them), one chain after another, so each seed's time is that of one chain on
the machine; then each seed's final SFT checkpoint is evaluated on 200 + 200
episodes, and the summary holds every seed's row beside the mean ± std over seeds: a learning claim here rests on
the seeds, not on one run.
"""

from __future__ import annotations

import json
import sys
import time
from dataclasses import asdict
from pathlib import Path

from unified_vla.errors import ConfigError
from unified_vla.recipes.budgets import RESULTS_DEMOS, ResultsBudget
from unified_vla.recipes.chain import (
    TrainJob,
    available_cores,
    chosen_envs,
    collect_demos,
    evaluate_checkpoint,
    final_loss,
    mean_and_std,
    results_mixtures,
    short_env_name,
    train_chains,
    train_seconds,
)

# How summary.json's "std" is computed (``recipes.chain.mean_and_std``): the sample standard deviation over seeds (ddof=1), 0.0 with
# one seed, as ``uvla compare`` and ``uvla transfer`` report theirs.
STD_OVER_SEEDS = "sample (ddof=1); 0.0 with one seed"
PHASES = ("start", "sft")  # a chain's two runs, in order: the start-frame stage, then SFT teleop from it


def stage_command() -> list[str]:
    """``uvla stage`` as a child process of this interpreter."""
    return [sys.executable, "-m", "unified_vla.cli.main", "stage"]


def env_run_name(env_id: str) -> str:
    """``uvla/MobileNav-v0`` -> ``mobilenav``: the name of an env's data and mixtures in --out, and the stem of its
    ``start-`` / ``sft-`` runs (``run_dirs``)."""
    return short_env_name(env_id).lower()


def run_dirs(out: Path, env_id: str, seed: int) -> tuple[Path, Path]:
    """One (env, seed) chain's start-frame and SFT run folders: ``start-mobilenav-seed0``, ``sft-mobilenav-seed0``
    (``make results-rl --sft-from`` finds the SFT by this name)."""
    name = env_run_name(env_id)
    return out / f"start-{name}-seed{seed}", out / f"sft-{name}-seed{seed}"


def chain_key(env_id: str, seed: int) -> str:
    """``MobileNav seed 0``: a chain's key in ``train_chains`` and the suffix of its jobs' labels."""
    return f"{short_env_name(env_id)} seed {seed}"


def per_process_batch(budget: ResultsBudget, nproc: int) -> int:
    """The ``batch_size`` each of ``nproc`` data-parallel processes takes so that their global batch is the
    budget's: the same optimisation whatever the number of processes, only faster."""
    if nproc < 1 or budget.batch_size % nproc:
        raise ConfigError("--nproc", nproc, f"the results budget's batch of {budget.batch_size} must split evenly "
                          "over the processes (1, 2, 4, ...)")
    return budget.batch_size // nproc


def results_chains(budget: ResultsBudget, preset: str, out: Path, mixtures: dict[str, tuple[Path, Path]],
                   nproc: int = 1) -> dict[tuple[str, int], list[TrainJob]]:
    """(env, seed) -> its start-frame stage then SFT teleop, seed-major (every env's seed 0 first: an interrupted
    run has whole seeds), both runs on the seed's ``--set seed=K``. ``mixtures``: env id -> its start-frame and
    whole-episode mixtures (``recipes.chain.results_mixtures``). ``nproc`` > 1: each run is ``uvla stage --nproc``
    with the budget's batch split over the processes (``per_process_batch``)."""
    batch = per_process_batch(budget, nproc)
    processes = ["--nproc", str(nproc)] if nproc > 1 else []
    chains = {}
    for seed in budget.seeds:
        for env_id, (start_mixture, mixture) in mixtures.items():
            key = chain_key(env_id, seed)
            start_dir, sft_dir = run_dirs(out, env_id, seed)
            shared = [*processes, "--preset", preset, "--set", f"batch_size={batch}",
                      "--set", f"warmup_steps={budget.warmup_steps}", "--set", f"save_every={budget.save_every}",
                      "--set", f"seed={seed}"]
            start_floor = [arg for key, value in budget.start_floor(env_id).items()
                           for arg in ("--set", f"{key}={value}")]
            chains[(env_id, seed)] = [
                TrainJob(f"start {key}", start_dir, budget.start_steps[env_id],
                         [*stage_command(), "cpt", "--mixture", str(start_mixture), "--out", str(start_dir), *shared,
                          "--set", f"steps={budget.start_steps[env_id]}", "--set", f"lr={budget.start_lr}",
                          *start_floor]),
                TrainJob(f"sft {key}", sft_dir, budget.steps[env_id],
                         [*stage_command(), "sft", "--branch", "teleop", "--mixture", str(mixture), "--init",
                          str(start_dir), "--out", str(sft_dir), *shared, "--set", f"steps={budget.steps[env_id]}",
                          "--set", f"lr={budget.lr}"]),
            ]
    return chains


def collect_env_demos(env_id: str, data: Path, episodes: int, num_envs: int) -> float | None:
    """Collect ``env_id``'s demos into ``data`` (kept if complete); returns the collection's seconds, recorded in
    ``data/<name>.collection.json`` when it ran so that a re-run keeping the demos still reports them (None: kept
    from a run that did not record them)."""
    demos, record = RESULTS_DEMOS[env_id], data.with_name(f"{data.name}.collection.json")
    started = time.perf_counter()
    if collect_demos(env_id, data, episodes, num_envs, noise=demos["noise"], seed=demos["seed"]):
        record.write_text(json.dumps({"env": env_id, "episodes": episodes, "seconds": time.perf_counter() - started}))
    return json.loads(record.read_text())["seconds"] if record.exists() else None


def across_seeds(rows: list[dict]) -> list[dict]:
    """Per (env, split), in the rows' order: the seeds, their success rates, and the mean and sample std over them
    (``STD_OVER_SEEDS``). ``rows``: the per-seed evaluation rows (``seed``, ``env``, ``split``, ``success_rate``)."""
    groups: dict[tuple[str, str], list[dict]] = {}
    for row in rows:
        groups.setdefault((row["env"], row["split"]), []).append(row)
    summary = []
    for (env_id, split), group in groups.items():
        rates = [row["success_rate"] for row in group]
        mean, std = mean_and_std(rates)
        summary.append({"env": env_id, "split": split, "seeds": [row["seed"] for row in group], "success_rates": rates,
                        "mean": mean, "std": std,
                        **({"blind_bound": group[0]["blind_bound"]} if "blind_bound" in group[0] else {})})
    return summary


def results_envs(envs) -> tuple[str, ...]:
    """The evaluated envs a results run trains (``--env``, repeatable; none: every env of ``RESULTS_DEMOS``), in
    that mapping's order."""
    return chosen_envs(envs, tuple(RESULTS_DEMOS), "make results")


def run_results(budget: ResultsBudget, preset: str, out: Path, num_envs: int = 2, jobs: int | None = None,
                envs=None, nproc: int = 1) -> dict:
    """Per evaluated env (``envs``, default all): collect its demos; per (env, seed) a start-frame stage then SFT
    teleop on them, each run on ``nproc`` data-parallel processes (at most ``jobs`` chains at a time, default one
    per ``nproc`` cores); evaluate every seed's final SFT checkpoint.

    Each evaluation row carries its ``seed``, ``checkpoint``, ``seconds`` — the chain's time, its env's collection
    (shared by the seeds) plus both runs' training loops (``recipes.chain.train_seconds``; None where a kept part
    recorded none) — and ``eval_seconds``, that seed's evaluation in the env. ``across_seeds``: per (env, split)
    the mean and std of success over the seeds; ``wall_seconds``: this call from start to summary."""
    from unified_vla.training.checkpoint import list_checkpoints

    started = time.perf_counter()
    envs = results_envs(envs)
    per_process_batch(budget, nproc)  # refused before anything is collected
    jobs = max(1, available_cores() // nproc) if jobs is None else jobs
    collections, mixtures = {}, {}
    for env_id in envs:  # once per env, before the chains: every seed trains on the same demos
        name = env_run_name(env_id)
        data = out / "data" / name
        collections[env_id] = {"episodes": budget.episodes[env_id],
                               "seconds": collect_env_demos(env_id, data, budget.episodes[env_id], num_envs)}
        mixtures[env_id] = results_mixtures(out, name, data)
    chains = results_chains(budget, preset, out, mixtures, nproc=nproc)
    train_chains({chain_key(env_id, seed): chain for (env_id, seed), chain in chains.items()}, jobs=jobs)
    stages, evaluations = [], []
    for (env_id, seed), chain in chains.items():
        seconds = [collections[env_id]["seconds"]]  # the chain's time: its env's collection, then its two runs
        for phase, job in zip(PHASES, chain, strict=True):
            checkpoint = list_checkpoints(job.run_dir)[-1]
            seconds.append(train_seconds(checkpoint))
            stages.append({"stage": job.label, "phase": phase, "env": env_id, "seed": seed, "steps": job.steps,
                           "final_loss": final_loss(checkpoint), "seconds": seconds[-1], "checkpoint": str(checkpoint)})
        total = None if None in seconds else sum(seconds)
        evaluating = time.perf_counter()
        rows = evaluate_checkpoint(checkpoint, [env_id], budget.eval_episodes, num_envs,
                                   counterfactual_rooms=budget.counterfactual_rooms)
        evaluations += [{"seed": seed, **row, "checkpoint": str(checkpoint), "seconds": total,
                         "eval_seconds": time.perf_counter() - evaluating} for row in rows]
    summary = {"budget": asdict(budget), "preset": preset, "nproc": nproc, "demos": RESULTS_DEMOS,
               "collections": collections, "stages": stages, "evaluations": evaluations,
               "across_seeds": across_seeds(evaluations), "std": STD_OVER_SEEDS,
               "wall_seconds": time.perf_counter() - started}
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    return summary
