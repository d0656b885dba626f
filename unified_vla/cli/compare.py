"""``uvla compare PRESET PRESET [...]``: the presets through the same recipe, data, budget and evaluation, one report.

Each preset runs its own stage chain (Qwen-VLA: T2A -> CPT -> SFT; π0: CPT from scratch -> SFT) at equal optimiser
steps and batch (or, with ``--budget-seconds``, equal training wall-clock), on datasets collected once under
``OUT/data``; every training seed of every preset is evaluated on
the same envs, splits and episode seeds. Writes ``OUT/results.json``, ``OUT/report.md`` and PNG plots, and prints the
table. Re-running the same command continues an interrupted comparison (docs/compare.md). ``--fresh`` starts over,
but deletes only a folder ``uvla compare`` wrote (its ``.uvla-compare`` mark, nothing else at its top level): --out
is the user's choice and may hold their files (``unified_vla.run_folder_marker``).
"""

from __future__ import annotations

import sys
from pathlib import Path

import typer
from rich.table import Table

from unified_vla.cli._common import console, user_errors
from unified_vla.errors import ConfigError


@user_errors
def compare_command(
    presets: list[str] = typer.Argument(None, metavar="PRESET", help="Two or more presets (uvla presets), e.g. qwen-vla-tiny pi0-tiny (none with --pool)."),
    recipe: str = typer.Option("demo", "--recipe", help="demo (uvla demo's budget on the shipped mixtures), results (uvla demo --results' recipe, one env), quick, or a recipe YAML file."),
    budget_steps: int | None = typer.Option(None, "--budget-steps", help="Optimiser steps per preset and seed (at the recipe's batch), split in its stage proportions."),
    budget_seconds: float | None = typer.Option(None, "--budget-seconds", help="Equal wall-clock: seconds of training per preset and seed, split in the recipe's stage proportions (its steps then an upper bound)."),
    seeds: int = typer.Option(3, "--seeds", help="Training seeds per preset (--first-seed .. --first-seed + N - 1); evaluation seeds are shared."),
    first_seed: int = typer.Option(0, "--first-seed", help="The first training seed: run seeds 1-2 of a 3-seed comparison elsewhere (--first-seed 1 --seeds 2) and pool the results."),
    envs: list[str] | None = typer.Option(None, "--envs", help="Evaluated env ids (repeat the option); default: the recipe's."),
    quick: bool = typer.Option(False, "--quick", help="The smallest budget that runs every step (one env, a few steps and episodes)."),
    out: Path = typer.Option(Path("runs/compare"), "--out", help="Folder for data, runs, evaluations and the report."),
    num_envs: int = typer.Option(2, "--num-envs", help="Parallel envs for collection and evaluation."),
    fresh: bool = typer.Option(False, "--fresh", help="Delete what an earlier uvla compare wrote in --out and start over (refused, deleting nothing, if --out holds anything else)."),
    jobs: int = typer.Option(1, "--jobs", help="Train and evaluate N (preset, seed) runs at once, one process each (one per core); equal-steps budgets only."),
    pool: list[Path] | None = typer.Option(None, "--pool", help="Pool finished comparisons of other seeds (repeat: --pool A --pool B) into one report under --out; trains nothing."),
) -> None:
    """Compare presets on the same data, budget and evaluation; writes results.json, report.md and plots."""
    from unified_vla.recipes.compare import runner
    from unified_vla.recipes.compare.recipe import load_recipe
    from unified_vla.run_folder_marker import clear_for_fresh, write_marker

    if pool:
        from unified_vla.recipes.compare.pool import pool_results

        results = pool_results(list(pool), out, command=_command(), presets=presets or None)
        write_marker(out, runner.COMPARE_LAYOUT)  # what it wrote (results, report, plots) is the comparison's own
        _print_results(results, out)
        return
    runner.check_presets(presets or [])
    if budget_steps is not None and budget_seconds is not None:
        raise ConfigError("--budget-steps/--budget-seconds", f"{budget_steps} steps and {budget_seconds} s",
                          "choose one budget: equal training steps or equal wall-clock")
    runner.check_budget_seconds(budget_seconds)
    if quick and recipe != "demo":
        raise ConfigError("--quick", recipe, "--quick is a recipe of its own; drop --recipe or --quick")
    runner.check_arguments(presets, seeds, first_seed, budget_seconds, jobs)
    if num_envs < 1:
        raise ConfigError("--num-envs", num_envs, "at least 1")
    chosen = load_recipe("quick" if quick else recipe, envs=envs)
    if budget_steps is not None:
        chosen = chosen.with_total_steps(budget_steps)
    if fresh:  # every argument checked first: a refused command leaves OUT as it was
        clear_for_fresh(out, runner.COMPARE_LAYOUT)  # only a folder this command wrote; else one line, nothing deleted
    results = runner.run_comparison(presets, chosen, seeds, out, num_envs=num_envs,
                                    budget={"total_steps": budget_steps}, command=_command(), seconds=budget_seconds,
                                    first_seed=first_seed, jobs=jobs)
    _print_results(results, out)


def _command() -> list[str] | None:
    return ["uvla", "compare", *sys.argv[2:]] if len(sys.argv) > 1 and sys.argv[1] == "compare" else None


def _print_results(results: dict, out: Path) -> None:
    """The table, then the verdict per env and split (read off its intervals), then what each latency timed."""
    from unified_vla.recipes.compare.report import LATENCY_COLUMN, is_smoke_test, smoke_test_line, verdict_lines

    console.print(results_table(results))
    if is_smoke_test(results):
        console.print(smoke_test_line(results).replace("**", "").replace("`", ""), markup=False)
    console.print("verdict, from the 95% Wilson intervals (they separate: a difference; they overlap: none this budget "
                  "can tell):", markup=False)
    for line in verdict_lines(results):
        console.print("  " + line.removeprefix("- ").replace("**", ""), markup=False, soft_wrap=True)
    timed = results["presets"][0]["latency_ms"]
    console.print(f"{LATENCY_COLUMN}: each preset's trained SFT checkpoint (first training seed), median of "
                  f"{timed['repeats']} Policy.predict calls on one fixed observation, {timed['threads']} torch "
                  "thread(s).", markup=False)
    if results.get("sizes"):
        console.print("sizes (random-init models, not the trained checkpoints above; the same measurement): " + "; ".join(
            f"{row['preset']} {row['params']:,} params, {row['latency_ms']['median']:.1f} ms / chunk"
            for row in results["sizes"]), markup=False)
    console.print(f"budget: {results['budget']['statement']}")
    console.print(f"results: {out / 'results.json'}, report: {out / 'report.md'}, plots: "
                  f"{out / 'losses.png'}, {out / 'success.png'}, {out / 'latency.png'}")


def results_table(results: dict) -> Table:
    from unified_vla.recipes.compare.report import is_smoke_test, table_columns, table_rows

    smoke = " (--quick: a smoke test that every step runs, not a result)" if is_smoke_test(results) else ""
    table = Table(title=f"uvla compare — recipe '{results['recipe']['name']}'{smoke}, seeds "
                        f"{len(results['training_seeds'])}, {results['evaluation']['episodes_per_split']} episodes per split",
                  title_justify="left")
    for column in table_columns(results):
        table.add_column(column)
    for cells in table_rows(results):
        table.add_row(*cells)
    return table
