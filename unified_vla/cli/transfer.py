"""``uvla transfer``: success on a held-out robot vs its number of demonstrations, from scratch or pretrained.

For each demo count N x init (scratch; pretrained = T2A + CPT on the mixtures without the robot; cpt-only = CPT
without T2A) x training seed: SFT on N demos of the held-out robot at the same steps, evaluated on the same episodes
(``unified_vla.recipes.transfer``). Writes ``OUT/results.json``, ``OUT/report.md`` and ``OUT/success_vs_demos.png``
and prints the curve. Re-running continues where it stopped; ``--fresh`` starts over, deleting only a folder
``uvla transfer`` wrote (its ``.uvla-transfer`` mark).
"""

from __future__ import annotations

from pathlib import Path

import typer
from rich.table import Table

from unified_vla.cli._common import console, user_errors
from unified_vla.presets import DEFAULT_PRESET


@user_errors
def transfer_command(
    env: str = typer.Option("uvla/MobileNavDiffDrive-v0", "--env", help="The held-out robot's env (its data must be in no T2A / CPT mixture)."),
    preset: str = typer.Option(DEFAULT_PRESET, "--preset", help="Model preset (uvla presets); its chain must have T2A for the pretrained init."),
    demos: list[int] | None = typer.Option(None, "--demos", help="Demo counts N (repeat: --demos 25 --demos 100); default 25, 100, 400."),
    seeds: int | None = typer.Option(None, "--seeds", help="Training seeds 0 .. N-1 (pretraining once per seed, shared by every N); default 3."),
    inits: list[str] | None = typer.Option(None, "--inits", help="Inits to compare (repeat): scratch, pretrained, cpt-only; default all three."),
    t2a_steps: int | None = typer.Option(None, "--t2a-steps", help="T2A steps of the pretrained init (cpt-only trains them as CPT)."),
    cpt_steps: int | None = typer.Option(None, "--cpt-steps", help="CPT steps of the pretrained init."),
    sft_steps: int | None = typer.Option(None, "--sft-steps", help="SFT steps of every cell."),
    sft_lr: float | None = typer.Option(None, "--sft-lr", help="Learning rate of the adaptation (default: the preset's SFT config)."),
    batch_size: int | None = typer.Option(None, "--batch-size", help="Batch of every stage."),
    eval_episodes: int | None = typer.Option(None, "--eval-episodes", help="Evaluation episodes per cell (the same seeds for all); default 100."),
    pretrain_episodes: int | None = typer.Option(None, "--pretrain-episodes", help="Expert demos per env of the pretraining mixtures."),
    heldout: bool = typer.Option(False, "--heldout", help="Evaluate the held-out instruction split too."),
    budget_name: str = typer.Option("default", "--budget", help="The experiment: default (pretraining on MobileNav's room, driven by its holonomic base), shipped-mixtures (the shipped t2a / cpt mixtures), quick; the stage ablations of the default's cpt-only: cpt-mixture (the tabletop's demos in CPT too), cpt-vl (VL questions in CPT)."),
    quick: bool = typer.Option(False, "--quick", help="The smallest budget that runs every step (well under a minute): a smoke test, not a result (--budget quick)."),
    jobs: int = typer.Option(1, "--jobs", help="Train and evaluate N (init, seed) chains at once, one process each (one per core)."),
    out: Path = typer.Option(Path("runs/transfer"), "--out", help="Folder for data, runs, evaluations and the report."),
    num_envs: int = typer.Option(2, "--num-envs", help="Parallel envs for collection and evaluation."),
    fresh: bool = typer.Option(False, "--fresh", help="Delete what an earlier uvla transfer wrote in --out and start over (refused, deleting nothing, if --out holds anything else)."),
) -> None:
    """Success on a held-out robot vs demo count, per init (scratch / pretrained / cpt-only); results, report, plot."""
    from unified_vla.errors import ConfigError
    from unified_vla.presets import get_preset
    from unified_vla.recipes import transfer
    from unified_vla.run_folder_marker import clear_for_fresh

    if num_envs < 1:
        raise ConfigError("--num-envs", num_envs, "at least 1")
    if budget_name not in transfer.TRANSFER_BUDGETS:
        raise ConfigError("--budget", budget_name, f"one of {', '.join(transfer.TRANSFER_BUDGETS)}")
    if quick and budget_name != "default":
        raise ConfigError("--quick", True, f"is --budget quick; drop it or --budget {budget_name}")
    if jobs < 1:
        raise ConfigError("--jobs", jobs, "at least 1 (chains trained at once, one process each)")
    budget = transfer.TRANSFER_BUDGETS["quick" if quick else budget_name]
    steps = {**budget.steps, **{k: v for k, v in (("t2a", t2a_steps), ("cpt", cpt_steps), ("sft", sft_steps)) if v is not None}}
    budget = transfer.with_options(
        budget, demo_counts=tuple(demos) if demos else None, seeds=seeds, inits=tuple(inits) if inits else None,
        steps=steps, lr={**budget.lr, "sft": sft_lr} if sft_lr is not None else None, batch_size=batch_size,
        eval_episodes=eval_episodes, pretrain_episodes=pretrain_episodes,
        splits=("train", "heldout") if heldout else None)
    if budget.batch_size < 1:
        raise ConfigError("--batch-size", budget.batch_size, "at least 1")
    transfer.check_budget(budget, env, get_preset(preset))
    if fresh:  # every argument checked first: a refused command leaves OUT as it was
        clear_for_fresh(out, transfer.transfer_layout())
    results = transfer.run_transfer(budget, out, env_id=env, preset=preset, num_envs=num_envs,
                                    command=transfer.command_line(), jobs=jobs)
    console.print(curve_table(results))
    for gain in results["gains"]:
        matched = gain["scratch_demos_to_match"]
        console.print(f"{gain['init']} at N={gain['demos']}: {gain['points_over_scratch']:+.1f} points over scratch; "
                      + ("scratch does not reach it within the curve" if matched is None else
                         f"scratch reaches it at N={matched}"), markup=False)
    console.print(f"results: {out / 'results.json'}, report: {out / 'report.md'}, plot: {out / transfer.PLOT_FILE}")


def curve_table(results: dict) -> Table:
    smoke = " (--quick: a smoke test, not a result)" if results["budget"]["name"] == "quick" else ""
    table = Table(title=f"uvla transfer — {results['env']} ({results['embodiment']}), {results['preset']}, "
                        f"{len(results['training_seeds'])} seeds, {results['evaluation']['episodes']} episodes per cell{smoke}",
                  title_justify="left")
    for column in ("init", "N", "split", "success (mean ± std)", "per seed", "pooled 95% CI"):
        table.add_column(column)
    for cell in results["curve"]:
        for split, s in cell["success"].items():
            table.add_row(cell["init"], str(cell["demos"]), split, f"{s['mean']:.0%} ± {s['std']:.0%}",
                          " / ".join(f"{r:.0%}" for r in s["seed_rates"]), f"[{s['ci95'][0]:.0%}, {s['ci95'][1]:.0%}]")
    return table
