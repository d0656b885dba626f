"""``uvla eval CHECKPOINT --env ID --episodes N``: closed-loop success with a 95% Wilson interval."""

from __future__ import annotations

from pathlib import Path

import typer
from rich.table import Table

from unified_vla.cli._common import console, user_errors


@user_errors
def eval_command(
    checkpoint: Path = typer.Argument(..., help="A checkpoint folder or a run folder (its newest checkpoint)."),
    env: str = typer.Option(..., "--env", help="Suite env id, e.g. uvla/TabletopPickPlace-v0."),
    episodes: int = typer.Option(20, "--episodes", "-n", help="Episodes to run."),
    split: str = typer.Option("train", "--split", help="Instruction/layout split: train or heldout."),
    num_envs: int = typer.Option(1, "--num-envs", help="Parallel envs (subprocesses for MuJoCo and SUMO)."),
    execute_steps: int | None = typer.Option(None, "--execute-steps", help="Actions executed per predicted chunk before re-planning (default: the env's, e.g. 2 for the tabletop, 4 for MobileNav; else half the chunk)."),
    dataset: str | None = typer.Option(None, "--dataset", help="Whose normalisation stats to use (default: the one of this env's embodiment)."),
    out: Path | None = typer.Option(None, "--out", help="Results JSON (default: CHECKPOINT/eval/<env>-<split>.json)."),
    rerun: Path | None = typer.Option(None, "--rerun", help="Record the first env's episodes to this .rrd file."),
    seed: int | None = typer.Option(None, "--seed", help="Seed of the first episode (default 1000000, disjoint from collection seeds)."),
    threads: int = typer.Option(1, "--threads", min=1, help="torch threads for the policy (the envs run in their own processes)."),
) -> None:
    """Evaluate a checkpoint closed-loop: success rate, 95% Wilson interval, per-instruction breakdown."""
    import torch

    torch.set_num_threads(threads)
    from unified_vla.envs.registration import suite_spec
    from unified_vla.evaluation.runner import (
        EVAL_SEED_BASE,
        RerunRecorder,
        dataset_for_embodiment,
        evaluate,
        load_policy,
        save_results,
    )

    policy, meta, stats = load_policy(checkpoint)
    chosen = dataset_for_embodiment(stats, suite_spec(env).embodiment, dataset)
    recorder = RerunRecorder(rerun) if rerun is not None else None
    summary = evaluate(policy, env, episodes, dataset=chosen, split=split, num_envs=num_envs,
                       seed=EVAL_SEED_BASE if seed is None else seed, execute_steps=execute_steps, recorder=recorder)
    summary.update(checkpoint=str(meta.path), stage=meta.lineage.stage, preset=meta.lineage.preset, step=meta.step)
    path = out if out is not None else meta.path / "eval" / f"{env.replace('/', '_')}-{split}.json"
    save_results(summary, path)
    console.print(results_table(summary))
    console.print(f"results: {path}")


def results_table(summary: dict) -> Table:
    low, high = summary["ci95"]
    table = Table(title=f"{summary['env']} ({summary['split']}) — {summary.get('preset', '')} {summary.get('stage', '')}",
                  title_justify="left")
    for column in ("instruction", "episodes", "success", "95% CI"):
        table.add_column(column)
    for instruction, row in summary["per_instruction"].items():
        lo, hi = row["ci95"]
        table.add_row(instruction, str(row["episodes"]), f"{row['success_rate']:.0%}", f"[{lo:.0%}, {hi:.0%}]")
    table.add_row("[bold]all[/]", str(summary["episodes"]), f"[bold]{summary['success_rate']:.0%}[/]",
                  f"[{low:.0%}, {high:.0%}]", end_section=True)
    return table
