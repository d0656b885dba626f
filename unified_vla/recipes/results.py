"""``make results`` (``uvla demo --results``): the run behind the README's best result per env.

The tiny model cannot learn the evaluated tasks through the staged recipe on a CPU budget, so per evaluated env it
trains on that env's DART-noised demos in two runs — a start-frame stage (``uvla stage cpt`` on each episode's first
frame only, where the instruction picks the target) then SFT teleop on whole episodes from it — the envs' chains
side by side on one core each (``recipes.chain.train_chains``), then evaluates each on 100 + 100 episodes.
"""

from __future__ import annotations

import json
import sys
from dataclasses import asdict
from pathlib import Path

from unified_vla.recipes.budgets import RESULTS_DEMOS, ResultsBudget
from unified_vla.recipes.chain import (
    TrainJob,
    collect_demos,
    evaluate_checkpoint,
    final_loss,
    results_mixtures,
    short_env_name,
    train_chains,
)


def stage_command() -> list[str]:
    """``uvla stage`` as a child process of this interpreter."""
    return [sys.executable, "-m", "unified_vla.cli.main", "stage"]


def env_run_name(env_id: str) -> str:
    """``uvla/MobileNav-v0`` -> ``mobilenav``: the name of an env's data, mixtures and ``start-`` / ``sft-`` runs in
    --out (``make results-rl --sft-from`` finds the SFT checkpoints by it)."""
    return short_env_name(env_id).lower()


def run_results(budget: ResultsBudget, preset: str, out: Path, num_envs: int = 2) -> dict:
    """Per evaluated env: collect its demos, a start-frame stage then SFT teleop on them (the envs side by side), evaluate."""
    from unified_vla.training.checkpoint import list_checkpoints

    chains: dict[str, list[TrainJob]] = {}
    for env_id, demos in RESULTS_DEMOS.items():
        name = env_run_name(env_id)
        data = out / "data" / name
        collect_demos(env_id, data, budget.episodes, num_envs, noise=demos["noise"], seed=demos["seed"])
        start_mixture, mixture = results_mixtures(out, name, data)
        start_dir, sft_dir = out / f"start-{name}", out / f"sft-{name}"
        shared = ["--preset", preset, "--set", f"batch_size={budget.batch_size}", "--set", f"warmup_steps={budget.warmup_steps}",
                  "--set", f"save_every={budget.save_every}"]
        chains[env_id] = [
            TrainJob(f"start {short_env_name(env_id)}", start_dir, budget.start_steps[env_id],
                     [*stage_command(), "cpt", "--mixture", str(start_mixture), "--out", str(start_dir), *shared,
                      "--set", f"steps={budget.start_steps[env_id]}", "--set", f"lr={budget.start_lr}"]),
            TrainJob(f"sft {short_env_name(env_id)}", sft_dir, budget.steps[env_id],
                     [*stage_command(), "sft", "--branch", "teleop", "--mixture", str(mixture), "--init", str(start_dir),
                      "--out", str(sft_dir), *shared, "--set", f"steps={budget.steps[env_id]}", "--set", f"lr={budget.lr}"]),
        ]
    train_chains(chains)
    stages, evaluations = [], []
    for env_id, jobs in chains.items():
        for job in jobs:
            checkpoint = list_checkpoints(job.run_dir)[-1]
            stages.append({"stage": job.label, "final_loss": final_loss(checkpoint), "steps": job.steps,
                           "checkpoint": str(checkpoint)})
        evaluations += evaluate_checkpoint(checkpoint, [env_id], budget.eval_episodes, num_envs,
                                           counterfactual_rooms=budget.counterfactual_rooms)
    summary = {"budget": asdict(budget), "preset": preset, "stages": stages, "evaluations": evaluations,
               "demos": RESULTS_DEMOS}
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    return summary
