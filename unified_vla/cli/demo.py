"""``uvla demo``: the whole tiny recipe end to end — collect -> T2A -> CPT -> SFT -> eval — in one command.

The recipes live in ``unified_vla.recipes`` (``demo``: the staged recipe and its --quick budget; ``results``:
``make results``; ``results_rl``: ``make results-rl``); this command picks one, guards ``--fresh`` and prints the
table. Re-running continues where it stopped. ``--fresh`` starts over: it clears a folder only while it holds
nothing but what ``uvla demo`` writes there and its ``.uvla-demo`` mark (``unified_vla.run_folder_marker``),
else refuses.
"""

from __future__ import annotations

from pathlib import Path

import typer
from rich.table import Table

from unified_vla.cli._common import console, user_errors
from unified_vla.errors import ConfigError
from unified_vla.presets import DEFAULT_PRESET
from unified_vla.recipes.chain import short_env_name
from unified_vla.recipes.demo import demo_layout, run_recipe
from unified_vla.recipes.results import PHASES
from unified_vla.run_folder_marker import clear_for_fresh, write_marker


@user_errors
def demo(
    out: Path = typer.Option(Path("runs/demo"), "--out", help="Folder for data, runs, evaluations and the summary."),
    preset: str = typer.Option(DEFAULT_PRESET, "--preset", help="Model preset (uvla presets)."),
    quick: bool = typer.Option(False, "--quick", help="CI budget: a few minutes, proves every step runs."),
    results: bool = typer.Option(False, "--results", help="The longer run behind the README's results table."),
    results_rl: bool = typer.Option(False, "--results-rl", help="The RL stage's learning result: SFT -> RL x 3 seeds, beside more SFT for the same time and SB3."),
    sft_from: Path | None = typer.Option(None, "--sft-from", help="With --results-rl: RL from the SFT checkpoints of a `make results` --out folder (its first seed's: sft-mobilenav-seed0, sft-tabletoppickplace-seed0), or of a `uvla transfer` --out folder (its held-out robot's SFT on its fewest demos), on the sparse reward (default: an early SFT of its own)."),
    fresh: bool = typer.Option(False, "--fresh", help="Delete what an earlier uvla demo wrote in --out and start over (refused, deleting nothing, if --out holds anything else)."),
    num_envs: int = typer.Option(2, "--num-envs", help="Parallel envs for collection and evaluation."),
    envs: list[str] = typer.Option([], "--env", help="With --results, or --results-rl --sft-from: train and evaluate only this env (repeatable; default: uvla/TabletopPickPlace-v0 and uvla/MobileNav-v0)."),
    nproc: int = typer.Option(1, "--nproc", help="With --results: data-parallel processes per training run (uvla stage --nproc, the batch split over them); the chains then run one per NPROC cores."),
) -> None:
    """Run the whole tiny recipe: collect demos -> T2A -> CPT -> SFT -> eval, then print one table."""
    if quick + results + results_rl > 1:
        raise ConfigError("--quick/--results/--results-rl", "several", "choose one budget")
    if sft_from is not None and not results_rl:
        raise ConfigError("--sft-from", str(sft_from), "only with --results-rl (the SFT checkpoints RL starts from)")
    if nproc != 1 and not results:
        raise ConfigError("--nproc", nproc, "only with --results (make results' chains)")
    if envs and not (results or sft_from is not None):
        raise ConfigError("--env", " ".join(envs), "only with --results or --results-rl --sft-from (the early-SFT "
                          "start of --results-rl is MobileNav's)")
    if results:  # an env or process count make results cannot run is refused before --fresh clears anything
        from unified_vla.recipes.budgets import RESULTS_BUDGET
        from unified_vla.recipes.results import per_process_batch, results_envs

        results_envs(envs)
        per_process_batch(RESULTS_BUDGET, nproc)
    if sft_from is not None:  # before --fresh clears anything: a missing start or an overlap with --out is refused
        from unified_vla.recipes.results_rl import find_starts, rl_budget

        find_starts(rl_budget(sft_from), sft_from, out, envs, preset)
    layout = demo_layout()
    if fresh:  # only a folder this command wrote, with nothing else in it; else one line and nothing deleted
        clear_for_fresh(out, layout)
    write_marker(out, layout)
    if results_rl:
        from unified_vla.recipes.results_rl import rl_budget, run_results_rl

        summary = run_results_rl(rl_budget(sft_from), preset, out, num_envs, sft_from=sft_from, envs=envs)
        for env_summary in summary["envs"].values() if "envs" in summary else [summary]:
            console.print(rl_table(env_summary))
        console.print(f"summary: {out / 'summary.json'}, curves: {out / 'rl_curve.png'}")
        return
    if results:
        from unified_vla.recipes.budgets import RESULTS_BUDGET
        from unified_vla.recipes.results import run_results

        summary = run_results(RESULTS_BUDGET, preset, out, num_envs, envs=envs, nproc=nproc)
        console.print(results_table(summary))
        console.print(f"summary: {out / 'summary.json'}")
        return
    from unified_vla.recipes.budgets import BUDGETS

    summary = run_recipe(BUDGETS["quick" if quick else "demo"], preset, out, num_envs)
    console.print(summary_table(summary))
    console.print(f"summary: {out / 'summary.json'}, loss curves: {out / 'losses.png'}")


def summary_table(summary: dict) -> Table:
    table = Table(title=f"unified_vla recipe — {summary['preset']}, budget '{summary['budget']['name']}'",
                  title_justify="left")
    for column in ("stage", "steps", "loss at end", "env", "split", "success", "95% CI"):
        table.add_column(column)
    for row in summary["stages"]:
        table.add_row(row["stage"], str(row["steps"]), f"{row['final_loss']:.4f}", "", "", "", "")
    for row in summary["evaluations"]:
        low, high = row["ci95"]
        short = short_env_name(row["env"])
        split = row["split"] if "blind_bound" not in row else f"{row['split']} (blind <= {row['blind_bound']:.0%})"
        table.add_row("eval", "", "", short, split,
                      f"{row['successes']}/{row['episodes']} ({row['success_rate']:.0%})", f"[{low:.0%}, {high:.0%}]")
    return table


def results_table(summary: dict) -> Table:
    """``make results``: per env and split the mean ± std of success over the training seeds, then each seed's
    success with its 95% interval; per env each seed's final losses and its time (collection + both stages)."""
    seeds = list(summary["budget"]["seeds"])
    table = Table(title=f"make results — {summary['preset']}, {len(seeds)} training seeds (mean ± std over seeds; "
                  f"std: {summary['std']})", title_justify="left")
    for column in ("env", "split", "mean ± std", *(f"seed {seed}" for seed in seeds)):
        table.add_column(column)
    by_seed = {(row["env"], row["split"], row["seed"]): row for row in summary["evaluations"]}
    for group in summary["across_seeds"]:
        split = group["split"] if "blind_bound" not in group else f"{group['split']} (blind <= {group['blind_bound']:.0%})"
        cells = []
        for seed in seeds:
            row = by_seed[(group["env"], group["split"], seed)]
            low, high = row["ci95"]
            cells.append(f"{row['successes']}/{row['episodes']} ({row['success_rate']:.0%}) [{low:.0%}, {high:.0%}]")
        table.add_row(short_env_name(group["env"]), split, f"{group['mean']:.1%} ± {group['std']:.1%}", *cells)
    stages = {(row["env"], row["seed"], row["phase"]): row for row in summary["stages"]}
    for env_id in summary["collections"]:
        for phase in PHASES:
            table.add_row(short_env_name(env_id), f"{phase} loss at end", "",
                          *(f"{stages[(env_id, seed, phase)]['final_loss']:.4f}" for seed in seeds))
        seconds = {row["seed"]: row["seconds"] for row in summary["evaluations"] if row["env"] == env_id}
        table.add_row(short_env_name(env_id), f"time (collect + start + sft, {summary.get('nproc', 1)} proc)", "",
                      *("-" if seconds[seed] is None else f"{seconds[seed] / 60:.1f} min" for seed in seeds))
        evaluating = {row["seed"]: row.get("eval_seconds") for row in summary["evaluations"] if row["env"] == env_id}
        table.add_row(short_env_name(env_id), "time (evaluation)", "",
                      *("-" if evaluating[seed] is None else f"{evaluating[seed] / 60:.1f} min" for seed in seeds))
    if summary.get("wall_seconds") is not None:
        table.add_row("all", "wall-clock of this command", f"{summary['wall_seconds'] / 60:.1f} min")
    return table


def rl_table(summary: dict) -> Table:
    """One env's rows: the SFT start, the RL seeds and their mean, the equal-time SFT control RL must beat, SB3."""
    table = Table(title=f"RL on {summary['env']} — {summary['preset']} (same {summary['sft']['episodes']} evaluation "
                  "episodes; training time: RL's rollouts + updates, the control's steps, SB3's wall-clock)",
                  title_justify="left")
    for column in ("policy", "success", "95% CI", "training time", "vs start", "vs more SFT"):
        table.add_column(column)

    def row(name: str, result: dict, seconds: float | None = None) -> None:
        low, high = result["ci95"]
        table.add_row(name, f"{result['successes']}/{result['episodes']} ({result['success_rate']:.0%})",
                      f"[{low:.0%}, {high:.0%}]", "" if seconds is None else f"{seconds / 60:.1f} min", "", "")

    def mean(name: str, success: float, group: dict) -> None:
        table.add_row(name, f"{success:.0%}", "", "", f"{group['gain_points']:+.0f} points",
                      f"{group['gain_over_control_points']:+.0f} points")

    row("SFT start", summary["sft"])
    for r in summary["rl"]:
        row(f"RL seed {r['seed']}", r, r["train_s"])
    mean("RL mean", summary["rl_mean_success"], summary)
    progress = summary.get("rl_progress")
    if progress:
        for r in progress["rows"]:
            row(f"RL + progress {progress['progress_reward']:g}, seed {r['seed']}", r, r["train_s"])
        mean(f"RL + progress {progress['progress_reward']:g}, mean", progress["mean_success"], progress)
    control = summary["control"]
    row(f"more SFT, equal time ({control['steps']} steps, lr {control['lr']:g})", control, control["train_s"])
    sb3 = summary["sb3"]
    if sb3 is not None:  # None: a budget without the SB3 baseline (sb3_timesteps 0)
        row(f"SB3 PPO, privileged state, {sb3['timesteps']:,} steps", sb3, sb3["wall_clock_s"])
    return table
