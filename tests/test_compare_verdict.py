"""The compare report opens with a verdict per env and split, read off the Wilson intervals (issue 36, item 5);
``--quick`` is called a smoke test in the report and the printed table; each latency says what it timed.
Made-up runs, no training (the arithmetic of ``build_results`` is tested in tests/test_compare.py)."""

from __future__ import annotations

import pytest
from typer.testing import CliRunner

from unified_vla.evaluation.runner import EVAL_SEED_BASE
from unified_vla.recipes.compare.recipe import load_recipe

PRESETS = ["qwen-vla-tiny", "pi0-tiny"]
ENV = "uvla/MobileNav-v0"


def made_up(recipe_name: str = "quick", wins: dict | None = None, episodes: int = 20) -> dict:
    """Results of a comparison where ``wins[preset][split]`` episodes of ``episodes`` succeeded (one seed)."""
    from unified_vla.recipes.compare.report import build_results
    from unified_vla.recipes.compare.runner import check_presets

    wins = wins or {"qwen-vla-tiny": {"train": 19, "heldout": 6}, "pi0-tiny": {"train": 2, "heldout": 4}}
    recipe = load_recipe(recipe_name, envs=[ENV])
    specs = check_presets(PRESETS)
    runs, evaluations, measured = [], [], []
    latency = {"median": 5.0, "p10": 4.0, "p90": 6.0, "min": 4.0, "repeats": 3, "warmup": 2, "threads": 1,
               "samples_ms": [4.0, 5.0, 6.0]}
    for spec in specs:
        chain = [("t2a", 4), ("cpt", 4), ("sft", 4)] if spec.family == "qwen-vla" else [("cpt", 8), ("sft", 4)]
        runs.append({"preset": spec.name, "seed": 0, "stages": [
            {"stage": stage, "steps": steps, "init": None, "seed": 0, "batch_size": 4, "final_loss": 1.0,
             "train_seconds": 10.0, "resumed_from_step": 0, "samples_per_s": 8.0, "curve": [[1, 2.0], [steps, 1.0]]}
            for stage, steps in chain]})
        for split in ("train", "heldout"):
            k = wins[spec.name][split]
            evaluations.append({"preset": spec.name, "seed": 0, "env": ENV, "split": split, "episodes": episodes,
                                "successes": k, "success_rate": k / episodes, "ci95": [0.0, 1.0],
                                "episode_seeds": [EVAL_SEED_BASE + i for i in range(episodes)],
                                "episode_successes": [i < k for i in range(episodes)]})
        measured.append({"preset": spec.name, "params": 1000, "param_breakdown": [], "chunk_shape": [8, 3],
                         "observation_env": ENV, "latency_ms": latency})
    sizes = [{"preset": name, "family": "f", "size": "tiny", "weights": "random init", "stats_from": PRESETS[0],
              "params": 1000, "latency_ms": latency, "chunk_shape": [8, 3], "observation_env": ENV}
             for name in ("qwen-vla-tiny", "qwen-vla-small")]
    return build_results(specs, recipe, [0], runs, evaluations, measured, budget={"total_steps": None},
                         command=None, num_envs=1, sizes=sizes)


def test_the_report_opens_with_a_verdict_per_env_and_split_from_the_intervals():
    from unified_vla.recipes.compare.report import markdown, verdicts

    results = made_up("demo")
    lines = markdown(results).splitlines()
    opening = "\n".join(lines[:8])
    assert "## Verdict" in opening and "95% Wilson intervals" in opening
    assert "- MobileNav train: **qwen-vla-tiny above pi0-tiny** (the intervals separate:" in opening
    assert "- MobileNav held-out: **no difference at this budget** (the intervals overlap:" in opening
    assert opening.index("## Verdict") < markdown(results).index("**Budget**")
    assert [(v["env"], v["split"], v["verdict"]) for v in verdicts(results)] == [
        (ENV, "train", "qwen-vla-tiny above pi0-tiny"), (ENV, "heldout", "no difference at this budget")]


@pytest.mark.parametrize("wins, verdict", [
    ({"qwen-vla-tiny": {"train": 0, "heldout": 0}, "pi0-tiny": {"train": 20, "heldout": 0}}, "pi0-tiny above qwen-vla-tiny"),
    ({"qwen-vla-tiny": {"train": 10, "heldout": 0}, "pi0-tiny": {"train": 10, "heldout": 0}}, "no difference at this budget"),
])
def test_the_verdict_follows_the_intervals_whichever_preset_leads(wins, verdict):
    from unified_vla.recipes.compare.report import verdicts

    assert verdicts(made_up("demo", wins))[0]["verdict"] == verdict


def test_quick_is_a_smoke_test_in_the_report_and_the_printed_table():
    from rich.console import Console

    from unified_vla.cli.compare import results_table
    from unified_vla.recipes.compare.report import markdown

    report = markdown(made_up("quick"))
    assert "smoke test" in "\n".join(report.splitlines()[:6]).lower()
    console = Console(width=300, record=True)
    console.print(results_table(made_up("quick")))
    assert "--quick: a smoke test" in console.export_text()
    assert "smoke test" not in markdown(made_up("demo")).lower()


def test_each_latency_says_what_it_timed(tmp_path, monkeypatch):
    from unified_vla.cli import compare
    from unified_vla.recipes.compare.report import markdown, table_columns

    results = made_up("demo")
    assert table_columns(results)[-1] == "latency / chunk (trained)"
    report = markdown(results)
    table_note = next(line for line in report.splitlines() if line.startswith("- **latency / chunk (trained)**"))
    assert "first training seed's SFT checkpoint" in table_note and "sizes table" in table_note
    sizes = report[report.index("## Sizes"):]
    assert "random-init" in sizes and "not the trained checkpoints of the first table" in sizes
    assert "| preset | params | latency / chunk, median (random init) |" in sizes
    printed = CliRunner().invoke(_printer(compare, results, tmp_path)).output
    assert "sizes (random-init models, not the trained checkpoints above" in " ".join(printed.split())


def _printer(compare, results, out):
    import typer

    app = typer.Typer()

    @app.command()
    def show() -> None:
        compare._print_results(results, out)

    return app
