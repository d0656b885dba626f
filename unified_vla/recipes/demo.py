"""``uvla demo``'s staged recipe: collect -> T2A -> CPT -> SFT -> evaluate, under one folder.

Everything lands under ``out``: the datasets (``OUT/runs/data``: the mixtures' relative paths under OUT), one run
folder per stage, the evaluation JSONs, ``summary.json`` and ``losses.png``. Re-running continues where it stopped:
complete stages are kept, interrupted ones resume from their newest checkpoint. The preset's own chain decides
whether T2A runs (``recipes.chain.stage_chain``), as it does for ``uvla compare``.

Budgets (``recipes.budgets.BUDGETS``): ``quick`` (CI, a few minutes: proves every step runs) and ``demo`` (the
default). ``make results`` and ``make results-rl`` are their own recipes (``recipes.results``,
``recipes.results_rl``).
"""

from __future__ import annotations

import json
from dataclasses import asdict
from pathlib import Path

from unified_vla.recipes.budgets import EVAL_ENVS, RESULTS_DEMOS, STAGE_MIXTURES, Budget
from unified_vla.recipes.chain import (
    evaluate_checkpoint,
    prepare_data,
    schedule_overrides,
    short_env_name,
    stage_chain,
    train_stage,
)
from unified_vla.recipes.transfer import TARGET_ENV
from unified_vla.run_folder_marker import Layout


def demo_layout() -> Layout:
    """Every top-level entry ``uvla demo`` writes in --out, over its budgets, so that ``--fresh`` clears only those.

    The staged recipe (default and --quick): the datasets under ``runs/data`` (the mixtures' relative paths), a run
    folder per stage, summary.json, losses.png. --results: ``data/<env>``, its two mixtures, the start-frame and SFT
    runs per evaluated env and seed (``start-<env>-seed<K>``; without ``-seed<K>``: a one-seed make results' runs)
    and their logs. --results-rl (``results_rl``): ``data/mobilenav``, its mixtures, start/
    and sft/ and their logs, eval/, the RL seeds' runs and logs, the SFT control's run and log, the SB3 baseline's
    folder, rl_curve.png; with --sft-from, one folder per env (``mobilenav/``, ``tabletoppickplace/``) holding that
    env's runs. A new top-level output must be added here, or ``--fresh`` refuses the folders holding it (it never
    deletes them)."""
    # "mobilenav": the literal name results_rl gives its data and mixtures; the transfer's held-out robot: the
    # folder of RL --sft-from a uvla transfer
    names = "|".join(sorted({short_env_name(env_id).lower() for env_id in (*RESULTS_DEMOS, TARGET_ENV)} | {"mobilenav"}))
    return Layout("demo", "uvla demo",
                  files=(r"summary\.json", r"losses\.png",  # the staged recipe
                         rf"({names})(_start)?\.yaml", rf"(start|sft)-({names})(-seed\d+)?\.log",  # --results
                         r"(start|sft|control)\.log", r"rl-seed\d+\.log", r"rl_curve\.png"),  # --results-rl
                  folders=("runs", "t2a", "cpt", "sft",  # the staged recipe
                           "data", rf"(start|sft)-({names})(-seed\d+)?",  # --results
                           "start", "eval", r"rl-seed\d+", r"sb3(-progress[0-9.e+-]+)?", "control",  # --results-rl
                           f"({names})"))  # --results-rl --sft-from


def run_recipe(budget: Budget, preset: str, out: Path, num_envs: int = 2) -> dict:
    from unified_vla.presets import get_preset

    prepare_data(budget, out, num_envs)  # the mixtures name runs/data/<dataset>, so data lands in OUT/runs/data
    stages: list[dict] = []
    for plan in stage_chain(get_preset(preset), budget.steps):
        overrides = {"mixture": STAGE_MIXTURES[plan.stage], "data_root": str(out), "batch_size": budget.batch_size,
                     "save_every": budget.save_every, **schedule_overrides(plan.steps)}
        init = None if plan.init is None else str(out / plan.init)
        result = train_stage(plan.stage, preset, overrides, out / plan.stage, init)
        stages.append({"stage": plan.stage, "final_loss": result.final_loss, "steps": result.step,
                       "checkpoint": str(result.checkpoint)})
    evaluations = evaluate_checkpoint(out / "sft", EVAL_ENVS, budget.eval_episodes, num_envs,
                                      counterfactual_rooms=budget.counterfactual_rooms)
    summary = {"budget": asdict(budget), "preset": preset, "stages": stages, "evaluations": evaluations}
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    plot_losses(out, out / "losses.png")
    return summary


def plot_losses(out: Path, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from unified_vla.training.metrics import read_metrics

    fig, ax = plt.subplots(figsize=(7, 4))
    offset = 0
    for stage in ("t2a", "cpt", "sft"):
        rows = read_metrics(out / stage)
        if rows:
            ax.plot([offset + r["step"] for r in rows], [r["loss"] for r in rows], label=stage)
            offset += rows[-1]["step"]
    ax.set_xlabel("optimiser step (stages concatenated)")
    ax.set_ylabel("training loss")
    ax.set_yscale("log")
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
