"""``uvla compare``: the quick comparison runs and writes what it says; an interrupted one resumes to the same result.

One quick comparison (qwen-vla-tiny vs pi0-tiny, 1 seed) through the CLI is shared by the module; the resume test
copies its data and its first preset into a new folder, SIGKILLs a comparison in the middle of the second preset's
CPT run, re-runs it and compares every deterministic part with the uninterrupted one.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from PIL import Image
from typer.testing import CliRunner

from unified_vla.cli.main import app
from unified_vla.recipes.compare.recipe import load_recipe
from unified_vla.recipes.compare.runner import run_comparison
from unified_vla.errors import ConfigError
from unified_vla.evaluation.runner import EVAL_SEED_BASE
from unified_vla.training.checkpoint import list_checkpoints
from unified_vla.training.run import FAULT_KILL_ENV

runner = CliRunner()
PRESETS = ["qwen-vla-tiny", "pi0-tiny"]
QUICK = ["compare", *PRESETS, "--quick", "--seeds", "1", "--num-envs", "1"]


@pytest.fixture(scope="module")
def quick(tmp_path_factory):
    out = tmp_path_factory.mktemp("compare") / "quick"
    result = runner.invoke(app, [*QUICK, "--out", str(out)], env={"COLUMNS": "250"})
    assert result.exit_code == 0, result.output
    return out, json.loads((out / "results.json").read_text()), result.output


def _finite_numbers(value, where="results"):
    if isinstance(value, bool) or value is None or isinstance(value, str):
        return
    if isinstance(value, (int, float)):
        assert math.isfinite(value), where
    elif isinstance(value, dict):
        for key, item in value.items():
            _finite_numbers(item, f"{where}.{key}")
    else:
        for i, item in enumerate(value):
            _finite_numbers(item, f"{where}[{i}]")


def test_quick_comparison_writes_results_report_and_plots(quick):
    out, results, printed = quick
    assert results["schema"] == "uvla-compare/1"
    assert {"command", "budget", "recipe", "training_seeds", "evaluation", "machine", "presets", "runs", "evaluations",
            "table"} <= set(results)
    assert results["budget"]["kind"] == "steps" and "equal training steps at equal batch" in results["budget"]["statement"]
    assert [p["name"] for p in results["presets"]] == PRESETS and [r["preset"] for r in results["table"]] == PRESETS
    for preset in results["presets"]:
        assert preset["params"] > 0 and preset["latency_ms"]["median"] > 0
        assert len(preset["latency_ms"]["samples_ms"]) == preset["latency_ms"]["repeats"]
    for row in results["table"]:
        assert row["train_seconds"] > 0 and row["samples_per_s"] > 0
        cell = row["success"]["uvla/MobileNav-v0"]
        assert set(cell) == {"train", "heldout"} and all(c["episodes"] == 2 for c in cell.values())
    _finite_numbers(results["table"], "table")
    _finite_numbers([r["stages"] for r in results["runs"]], "runs")
    _finite_numbers([p["latency_ms"] for p in results["presets"]], "latency")
    # both families at both sizes, measured in this run; the tiny ones have the trained presets' parameter count
    sizes = {row["preset"]: row for row in results["sizes"]}
    assert list(sizes) == ["qwen-vla-tiny", "qwen-vla-small", "pi0-tiny", "pi0-small"]
    _finite_numbers(results["sizes"], "sizes")
    for family in ("qwen-vla", "pi0"):
        tiny, small = sizes[f"{family}-tiny"], sizes[f"{family}-small"]
        trained = next(p for p in results["presets"] if p["name"] == f"{family}-tiny")
        assert tiny["params"] == trained["params"] and small["params"] > 4 * tiny["params"]
        assert tiny["chunk_shape"] == small["chunk_shape"] == trained["chunk_shape"]
        assert all(row["latency_ms"]["median"] > 0 and len(row["latency_ms"]["samples_ms"]) == 5 for row in (tiny, small))
    # each family's own chain at the same budget: Qwen-VLA T2A -> CPT -> SFT, pi0 CPT (T2A's steps too) -> SFT
    chains = {r["preset"]: [(s["stage"], s["steps"], s["init"]) for s in r["stages"]] for r in results["runs"]}
    assert chains == {"qwen-vla-tiny": [("t2a", 4, None), ("cpt", 4, "t2a"), ("sft", 4, "cpt")],
                      "pi0-tiny": [("cpt", 8, None), ("sft", 4, "cpt")]}
    stages = [s for r in results["runs"] for s in r["stages"]]
    assert all(s["reached_steps"] == s["steps"] and s["max_seconds"] is None for s in stages)  # a steps budget
    assert "stage_seconds" not in results["budget"]
    pi0_cpt = json.loads((list_checkpoints(out / "runs/pi0-tiny/seed0/cpt")[-1] / "lineage.json").read_text())
    assert pi0_cpt["parent"] is None and pi0_cpt["config"]["seed"] == 0 and pi0_cpt["preset"] == "pi0-tiny"
    for path in ("losses.png", "success.png", "latency.png"):
        with Image.open(out / path) as image:
            image.load()
            assert image.size[0] > 100 and image.size[1] > 100
    report = (out / "report.md").read_text()
    assert "| preset | params | train time | samples/s |" in report and "MobileNav held-out" in report
    assert all(name in report for name in PRESETS) and "Budget" in report
    assert "| qwen-vla-small |" in report and "| pi0-small |" in report
    assert "qwen-vla-tiny" in printed and "pi0-tiny" in printed and "latency / chunk" in printed


def test_every_preset_is_evaluated_on_the_same_episode_seeds(quick):
    _, results, _ = quick
    expected = [EVAL_SEED_BASE + i for i in range(2)]
    assert results["evaluation"]["episode_seeds"] == expected
    by_cell = {}
    for row in results["evaluations"]:
        by_cell.setdefault((row["env"], row["split"]), {})[row["preset"]] = row["episode_seeds"]
    assert set(by_cell) == {("uvla/MobileNav-v0", "train"), ("uvla/MobileNav-v0", "heldout")}
    for seeds in by_cell.values():
        assert set(seeds) == set(PRESETS) and all(s == expected for s in seeds.values())


def _deterministic(results: dict) -> dict:
    """What a comparison must reproduce exactly: losses and curves, evaluation outcomes, seeds and params."""
    return {
        "runs": [[(s["stage"], s["steps"], s["final_loss"], s["curve"]) for s in r["stages"]] for r in results["runs"]],
        "evaluations": [(e["preset"], e["env"], e["split"], e["successes"], e["episode_seeds"], e["episode_successes"])
                        for e in results["evaluations"]],
        "params": [p["params"] for p in results["presets"]],
        "budget": results["budget"]["stage_steps"],
        "recipe": results["recipe"],
    }


def test_an_interrupted_comparison_resumes_to_the_uninterrupted_result(quick, tmp_path):
    out, uninterrupted, _ = quick
    resumed = tmp_path / "resumed"
    # the interrupted comparison had collected the data and finished the first preset (copied: they are complete)
    for part in ("comparison.json", "data", "runs/qwen-vla-tiny", "evals/qwen-vla-tiny", "latency/qwen-vla-tiny.json"):
        source, target = out / part, resumed / part
        target.parent.mkdir(parents=True, exist_ok=True)
        (shutil.copytree if source.is_dir() else shutil.copy2)(source, target)
    kept = {p: p.stat().st_mtime_ns for p in (resumed / "runs").rglob("model.safetensors")}
    # ... then was SIGKILLed in the middle of pi0's CPT (right after its step-6 checkpoint, of 8)
    killed = subprocess.run([sys.executable, "-m", "unified_vla.cli.main", *QUICK, "--out", str(resumed)],
                            env={**os.environ, FAULT_KILL_ENV: "6"}, capture_output=True, text=True, timeout=300)
    assert killed.returncode == -9, killed.stdout + killed.stderr
    cpt = resumed / "runs/pi0-tiny/seed0/cpt"
    assert list_checkpoints(cpt)[-1].name == "step_00000006" and not (resumed / "results.json").exists()
    assert not (cpt.parent / "cpt.done.json").exists()
    # the same arguments continue it
    again = run_comparison(PRESETS, load_recipe("quick"), 1, resumed, num_envs=1)
    assert {p: p.stat().st_mtime_ns for p in kept} == kept  # complete runs are kept, not retrained
    mark = json.loads((cpt.parent / "cpt.done.json").read_text())
    assert mark["resumed_from_step"] == 6 and again["table"][1]["train_seconds_partial"]
    assert _deterministic(again) == _deterministic(uninterrupted)
    # an evaluation of a run trained again since (its completion mark changed) is stale: made again, not kept
    mark_path = resumed / "runs/qwen-vla-tiny/seed0/sft.done.json"
    mark = json.loads(mark_path.read_text())
    mark_path.write_text(json.dumps({**mark, "completed_utc": "2000-01-01T00:00:00+00:00"}))
    evaluation = resumed / "evals/qwen-vla-tiny/seed0/MobileNav-train.json"
    before = evaluation.stat().st_mtime_ns
    assert _deterministic(run_comparison(PRESETS, load_recipe("quick"), 1, resumed, num_envs=1)) == _deterministic(again)
    assert evaluation.stat().st_mtime_ns != before and "2000-01-01" in json.loads(evaluation.read_text())["trained"]
    # a comparison made with other arguments is refused, naming the argument
    with pytest.raises(ConfigError, match="--seeds") as err:
        run_comparison(PRESETS, load_recipe("quick"), 2, resumed, num_envs=1)
    assert "holds a comparison made with 1" in str(err.value)
    with pytest.raises(ConfigError, match="--budget-steps"):
        run_comparison(PRESETS, load_recipe("quick").with_total_steps(9), 1, resumed, num_envs=1)


@pytest.mark.parametrize("args, expected", [
    (["qwen-vla-tiny", "pi0-tyni"], "unknown preset"),
    (["qwen-vla-tiny"], "at least two presets"),
    (["qwen-vla-tiny", "qwen-vla-tiny"], "named twice"),
    (["qwen-vla-tiny", "pi0-tiny", "--budget-steps", "10", "--budget-seconds", "60"], "choose one budget"),
    (["qwen-vla-tiny", "pi0-tiny", "--budget-seconds", "0"], "positive number of seconds"),
    (["qwen-vla-tiny", "pi0-tiny", "--budget-seconds", "nan"], "positive number of seconds"),
    (["qwen-vla-tiny", "pi0-tiny", "--envs", "uvla/MobileNv-v0"], "unknown env"),
    (["qwen-vla-tiny", "pi0-tiny", "--recipe", "dmo"], "unknown recipe"),
    (["qwen-vla-tiny", "pi0-tiny", "--budget-steps", "2"], "one step per stage"),
    (["qwen-vla-tiny", "pi0-tiny", "--first-seed", "-1"], "--first-seed"),
])
def test_bad_input_is_one_line(args, expected, tmp_path):
    result = runner.invoke(app, ["compare", *args, "--out", str(tmp_path / "c")])
    assert result.exit_code == 2, result.output
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error:") and expected in lines[0], result.stderr
    assert not (tmp_path / "c").exists()  # refused before anything is written


def test_close_names_are_suggested(tmp_path):
    result = runner.invoke(app, ["compare", "qwen-vla-tiny", "pi0-tyni", "--out", str(tmp_path / "c")])
    assert "did you mean: pi0-tiny" in result.stderr
    result = runner.invoke(app, ["compare", *PRESETS, "--envs", "uvla/MobileNv-v0", "--out", str(tmp_path / "c")])
    assert "uvla/MobileNav-v0" in result.stderr


def test_budget_steps_keep_the_recipe_proportions_and_the_total():
    recipe = load_recipe("demo").with_total_steps(70)
    assert recipe.steps.model_dump() == {"t2a": 20, "cpt": 20, "sft": 30}
    assert sum(load_recipe("demo").with_total_steps(101).steps.model_dump().values()) == 101


def test_a_recipe_file_is_validated(tmp_path):
    path = tmp_path / "mine.yaml"
    path.write_text("name: mine\ndata: envs\nenvs: [uvla/MobileNav-v0]\nepisodes: 3\n"
                    "steps: {t2a: 2, cpt: 2, sft: 2}\nbatch_size: 2\neval_episodes: 1\nsave_every: 1\n")
    assert load_recipe(str(path)).steps.sft == 2
    path.write_text(path.read_text() + "eval_episode: 3\n")
    with pytest.raises(ConfigError, match="eval_episode.*unknown field"):
        load_recipe(str(path))


def test_seeds_pool_into_one_interval_and_a_mean_loss(tmp_path):
    """The report's arithmetic over several training seeds, on made-up runs (no training)."""
    from unified_vla.recipes.compare.report import build_results, markdown, table_rows, write_report
    from unified_vla.recipes.compare.runner import check_presets

    recipe = load_recipe("quick")
    specs = check_presets(PRESETS)
    runs, evaluations, measured = [], [], []
    for spec in specs:
        chain = [("t2a", 4), ("cpt", 4), ("sft", 4)] if spec.family == "qwen-vla" else [("cpt", 8), ("sft", 4)]
        for seed, (loss, wins) in enumerate([(1.0, 1), (3.0, 2)]):
            runs.append({"preset": spec.name, "seed": seed, "stages": [
                {"stage": stage, "steps": steps, "init": None, "seed": seed, "batch_size": 4, "final_loss": loss,
                 "train_seconds": 10.0, "resumed_from_step": 0, "samples_per_s": 8.0,
                 "curve": [[1, loss + 1], [steps, loss]]} for stage, steps in chain]})
            for split in ("train", "heldout"):
                evaluations.append({"preset": spec.name, "seed": seed, "env": "uvla/MobileNav-v0", "split": split,
                                    "episodes": 2, "successes": wins, "success_rate": wins / 2, "ci95": [0.0, 1.0],
                                    "episode_seeds": [EVAL_SEED_BASE, EVAL_SEED_BASE + 1],
                                    "episode_successes": [True, wins == 2]})
        measured.append({"preset": spec.name, "params": 1000, "param_breakdown": [], "chunk_shape": [16, 3],
                         "observation_env": "uvla/MobileNav-v0",
                         "latency_ms": {"median": 5.0, "p10": 4.0, "p90": 6.0, "min": 4.0, "repeats": 3, "warmup": 2,
                                        "threads": 1, "samples_ms": [4.0, 5.0, 6.0]}})
    results = build_results(specs, recipe, [0, 1], runs, evaluations, measured, budget={"total_steps": None},
                            command=None, num_envs=1)
    row = results["table"][0]
    assert row["final_loss"]["sft"]["mean"] == 2.0 and row["final_loss"]["sft"]["std"] == pytest.approx(2 ** 0.5)
    cell = row["success"]["uvla/MobileNav-v0"]["train"]
    assert (cell["successes"], cell["episodes"], cell["rate"], cell["seed_rates"]) == (3, 4, 0.75, [0.5, 1.0])
    from unified_vla.evaluation.stats import wilson_interval

    assert cell["ci95"] == list(wilson_interval(3, 4))
    assert row["train_seconds"] == 30.0 and row["samples_per_s"] == pytest.approx(8.0)
    assert results["table"][1]["final_loss"].get("t2a") is None  # pi0 has no T2A
    cells = table_rows(results)[0]
    assert "2.0000 ± 1.4" in cells and any("3/4 75%" in c and "(seeds 50%/100%)" in c for c in cells)
    assert "—" in table_rows(results)[1]
    assert "| qwen-vla-tiny |" in markdown(results)
    write_report(results, tmp_path)
    for path in ("losses.png", "success.png", "latency.png"):
        with Image.open(tmp_path / path) as image:
            image.load()


def test_the_results_recipe_is_uvla_demo_results_for_one_env():
    from unified_vla.recipes.budgets import RESULTS_BUDGET, RESULTS_DEMOS
    from unified_vla.recipes.chain import stage_chain
    from unified_vla.presets import get_preset

    for env_id in RESULTS_DEMOS:
        recipe = load_recipe("results", envs=[env_id])
        assert recipe.steps.model_dump() == {"t2a": 0, "cpt": RESULTS_BUDGET.start_steps[env_id],
                                             "sft": RESULTS_BUDGET.steps[env_id]}
        assert (recipe.demo_noise, recipe.demo_seed) == (RESULTS_DEMOS[env_id]["noise"], RESULTS_DEMOS[env_id]["seed"])
        assert recipe.lr == {"cpt": RESULTS_BUDGET.start_lr, "sft": RESULTS_BUDGET.lr}
        floor = RESULTS_BUDGET.start_min_lr_ratio
        assert recipe.min_lr_ratio == ({"cpt": floor[env_id]} if env_id in floor else {})
        assert stage_chain(get_preset("qwen-vla-tiny"), recipe.steps) == stage_chain(get_preset("pi0-tiny"), recipe.steps)  # no T2A
    with pytest.raises(ConfigError, match="one of"):
        load_recipe("results", envs=["uvla/MobileNav-v0", "uvla/TabletopPickPlace-v0"])


def test_the_no_t2a_ablation_runs_the_pi0_chain_at_the_same_budget():
    """T2A warm start vs none is one compare call: qwen-vla-tiny-no-t2a spends the T2A steps on CPT from scratch."""
    from unified_vla.recipes.chain import StagePlan, stage_chain
    from unified_vla.presets import get_preset

    recipe = load_recipe("demo")
    steps = recipe.steps
    assert steps.t2a > 0
    assert stage_chain(get_preset("qwen-vla-tiny"), recipe.steps) == [
        StagePlan("t2a", steps.t2a, None), StagePlan("cpt", steps.cpt, "t2a"), StagePlan("sft", steps.sft, "cpt")]
    no_t2a = stage_chain(get_preset("qwen-vla-tiny-no-t2a"), recipe.steps)
    assert no_t2a == [StagePlan("cpt", steps.t2a + steps.cpt, None), StagePlan("sft", steps.sft, "cpt")]
    assert no_t2a == stage_chain(get_preset("pi0-tiny"), recipe.steps)


def test_a_start_frame_recipe_trains_the_same_chain_for_both_families(tmp_path):
    path = tmp_path / "start.yaml"
    path.write_text("name: start\ndata: start-frame\nenvs: [uvla/MobileNav-v0]\nepisodes: 2\ndemo_noise: 0.3\n"
                    "demo_seed: 100000\nsteps: {t2a: 0, cpt: 2, sft: 2}\nbatch_size: 2\neval_episodes: 1\n"
                    "save_every: 2\nlr: {cpt: 0.002, sft: 0.001}\nmin_lr_ratio: {cpt: 1.0}\nwarmup_steps: 1\nlatency_repeats: 1\n")
    out = tmp_path / "out"
    results = run_comparison(PRESETS, load_recipe(str(path)), 1, out, num_envs=1)
    assert [[(s["stage"], s["steps"], s["init"]) for s in r["stages"]] for r in results["runs"]] == [
        [("cpt", 2, None), ("sft", 2, "cpt")]] * 2
    info = json.loads((out / "data/mobilenav/meta/info.json").read_text())
    assert info["uvla_expert_noise"] == 0.3 and info["uvla_episode_seeds"][0] == 100000
    for preset in PRESETS:
        cpt = json.loads((list_checkpoints(out / f"runs/{preset}/seed0/cpt")[-1] / "lineage.json").read_text())
        sft = json.loads((list_checkpoints(out / f"runs/{preset}/seed0/sft")[-1] / "lineage.json").read_text())
        assert cpt["parent"] is None and cpt["config"]["lr"] == 0.002 and cpt["config"]["mixture"].endswith("mobilenav_start.yaml")
        assert cpt["config"]["min_lr_ratio"] == 1.0  # the recipe's floor
        assert sft["config"]["branch"] == "teleop" and sft["config"]["lr"] == 0.001


# ---- --budget-seconds: equal wall-clock, each stage's max_seconds its share; the trainer's clock stepped by the test


@pytest.fixture
def stepped_clock(monkeypatch):
    """The training loop's clock advances 1 s per reading (once before the first step, once per step): a stage whose
    share is 2.5 s stops after step 3, however fast the machine."""
    from unified_vla.training import run

    readings = iter(range(100_000))
    monkeypatch.setattr(run, "_clock", lambda: float(next(readings)))


def test_a_time_budget_gives_each_stage_its_share_and_reports_the_steps_reached(quick, tmp_path, stepped_clock,
                                                                                 capsys):
    from unified_vla.recipes.compare.report import build_results, markdown
    from unified_vla.recipes.compare.runner import check_presets, train_preset_seed
    from unified_vla.training.checkpoint import load_checkpoint

    data = quick[0] / "data"  # the quick comparison's demos (read only)
    mixtures = {stage: str(data / "compare.yaml") for stage in ("t2a", "cpt", "sft")}
    recipe, out = load_recipe("quick"), tmp_path / "timed"
    specs = check_presets(PRESETS)
    # 7.5 s per preset and seed, in the steps' proportions: Qwen-VLA 4 + 4 + 4 steps -> 2.5 s each; pi0 8 + 4 -> 5 + 2.5
    runs = [{"preset": spec.name, "seed": 0, "stages": train_preset_seed(spec, 0, recipe, mixtures, data, out, 7.5)}
            for spec in specs]
    reached = {r["preset"]: [(s["stage"], s["max_seconds"], s["reached_steps"], s["steps"], s["stopped_at_time_limit"])
                             for s in r["stages"]] for r in runs}
    assert reached == {"qwen-vla-tiny": [("t2a", 2.5, 3, 4, True), ("cpt", 2.5, 3, 4, True), ("sft", 2.5, 3, 4, True)],
                       "pi0-tiny": [("cpt", 5.0, 5, 8, True), ("sft", 2.5, 3, 4, True)]}
    printed = capsys.readouterr().out
    assert "cpt: stopped at the time limit (max_seconds 5, 5.0 s trained) at step 5 of 8" in printed
    for run in runs:
        for stage in run["stages"]:
            meta, _ = load_checkpoint(out / stage["checkpoint"])  # the stop's, which the next stage starts from
            assert meta.step == stage["reached_steps"] and meta.trainer_state["stopped_at_time_limit"] is True
            assert (meta.lineage.config["max_seconds"], meta.lineage.config["steps"]) == (stage["max_seconds"],
                                                                                          stage["steps"])
            assert stage["loop_seconds"] == (3.0 if stage["max_seconds"] == 2.5 else 5.0)
    # a re-run keeps the complete (time-stopped) runs
    again = train_preset_seed(specs[1], 0, recipe, mixtures, data, out, 7.5)
    assert [s["completed_utc"] for s in again] == [s["completed_utc"] for s in runs[1]["stages"]]
    evaluations = [{"preset": spec.name, "seed": 0, "env": "uvla/MobileNav-v0", "split": split, "episodes": 2,
                    "successes": 1, "success_rate": 0.5, "ci95": [0.1, 0.9],
                    "episode_seeds": [EVAL_SEED_BASE, EVAL_SEED_BASE + 1], "episode_successes": [True, False]}
                   for spec in specs for split in ("train", "heldout")]
    latency = {"median": 5.0, "p10": 4.0, "p90": 6.0, "min": 4.0, "repeats": 3, "warmup": 2, "threads": 1,
               "samples_ms": [4.0, 5.0, 6.0]}
    measured = [{"preset": spec.name, "params": 1000, "param_breakdown": [], "chunk_shape": [16, 3],
                 "observation_env": "uvla/MobileNav-v0", "latency_ms": latency} for spec in specs]
    for run in runs:
        for stage in run["stages"]:
            stage["curve"] = []
    results = build_results(specs, recipe, [0], runs, evaluations, measured, budget={"total_steps": None, "seconds": 7.5},
                            command=None, num_envs=1)
    budget = results["budget"]
    assert budget["kind"] == "seconds" and budget["seconds"] == 7.5
    assert budget["stage_seconds"] == {"qwen-vla-tiny": {"t2a": 2.5, "cpt": 2.5, "sft": 2.5},
                                       "pi0-tiny": {"cpt": 5.0, "sft": 2.5}}
    statement = budget["statement"]
    assert statement.startswith("equal wall-clock on this machine: 7.5 s of training per preset and seed")
    assert "pi0-tiny: CPT 5 s (at most 8 steps) -> SFT 2.5 s (at most 4 steps)" in statement
    assert "one after another" in statement and "truncated" in statement
    assert "qwen-vla-tiny seed 0: T2A 3/4, CPT 3/4, SFT 3/4; pi0-tiny seed 0: CPT 5/8, SFT 3/4" in statement
    assert statement in markdown(results)


def test_budget_seconds_reaches_the_runner_and_is_fingerprinted(tmp_path, monkeypatch):
    from unified_vla.recipes.compare import runner as compare_runner
    from unified_vla.recipes.compare.runner import check_fingerprint, fingerprint

    class Called(Exception):
        pass

    def record(*args, **kwargs):
        raise Called(kwargs)

    monkeypatch.setattr(compare_runner, "run_comparison", record)
    result = runner.invoke(app, [*QUICK, "--budget-seconds", "90", "--out", str(tmp_path / "c")])
    assert isinstance(result.exception, Called) and result.exception.args[0]["seconds"] == 90.0
    recipe = load_recipe("quick")
    check_fingerprint(tmp_path, fingerprint(PRESETS, recipe, 1, 1))
    with pytest.raises(ConfigError, match="--budget-seconds") as err:
        check_fingerprint(tmp_path, fingerprint(PRESETS, recipe, 1, 1, seconds=90.0))
    assert "made with equal steps (no --budget-seconds)" in str(err.value)


def test_first_seed_reaches_the_runner_and_a_folder_of_other_seeds_is_refused(tmp_path, monkeypatch):
    """Seeds 1-2 of a comparison run elsewhere (--first-seed 1 --seeds 2); a folder made with seeds 0.. refuses them,
    and a fingerprint written before --first-seed existed reads as --first-seed 0."""
    from unified_vla.recipes.compare import runner as compare_runner
    from unified_vla.recipes.compare.runner import check_fingerprint, fingerprint

    class Called(Exception):
        pass

    def record(*args, **kwargs):
        raise Called(kwargs)

    monkeypatch.setattr(compare_runner, "run_comparison", record)
    result = runner.invoke(app, [*QUICK, "--first-seed", "1", "--seeds", "2", "--out", str(tmp_path / "c")])
    assert isinstance(result.exception, Called) and result.exception.args[0]["first_seed"] == 1
    recipe = load_recipe("quick")
    assert "first_seed" not in fingerprint(PRESETS, recipe, 2, 1)  # seeds from 0: the fingerprint of before
    check_fingerprint(tmp_path, fingerprint(PRESETS, recipe, 2, 1))
    check_fingerprint(tmp_path, fingerprint(PRESETS, recipe, 2, 1, first_seed=0))
    with pytest.raises(ConfigError, match="--first-seed"):
        check_fingerprint(tmp_path, fingerprint(PRESETS, recipe, 2, 1, first_seed=1))
    other = tmp_path / "seeds-1-2"
    check_fingerprint(other, fingerprint(PRESETS, recipe, 2, 1, first_seed=1))
    with pytest.raises(ConfigError, match="--first-seed"):
        check_fingerprint(other, fingerprint(PRESETS, recipe, 2, 1))


def test_jobs_train_runs_side_by_side_to_the_one_process_result(quick, tmp_path):
    """--jobs 2: each (preset, seed) in its own process, logs per run; the numbers are the one-process ones."""
    out, one_process, _ = quick
    side_by_side = tmp_path / "jobs"
    side_by_side.mkdir()
    for part in ("comparison.json", "data"):  # the collected data is kept, as in a resumed comparison
        (shutil.copytree if (out / part).is_dir() else shutil.copy2)(out / part, side_by_side / part)
    results = run_comparison(PRESETS, load_recipe("quick"), 1, side_by_side, num_envs=1, jobs=2)
    assert _deterministic(results) == _deterministic(one_process)
    assert results["budget"]["jobs"] == 2 and "2 runs trained at once" in (side_by_side / "report.md").read_text()
    for preset in PRESETS:
        log = (side_by_side / "logs" / f"{preset}-seed0.log").read_text()
        assert f"{preset} seed 0 sft" in log  # each run's own output went to its log
    with pytest.raises(ConfigError, match="--jobs"):
        run_comparison(PRESETS, load_recipe("quick"), 1, tmp_path / "timed", num_envs=1, jobs=2, seconds=30.0)
    with pytest.raises(ConfigError, match="--jobs"):
        run_comparison(PRESETS, load_recipe("quick"), 1, tmp_path / "none", num_envs=1, jobs=0)
    assert not (tmp_path / "timed").exists() and not (tmp_path / "none").exists()


def _as_seed(results: dict, seed: int) -> dict:
    """The quick comparison's results relabelled as another training seed's, with one more train-split success
    for every preset (what a folder run with --first-seed would hold)."""
    other = json.loads(json.dumps(results))
    other["training_seeds"] = [seed]
    for run in other["runs"]:
        run["seed"] = seed
        for stage in run["stages"]:
            stage["seed"], stage["final_loss"] = seed, stage["final_loss"] + 1.0
    for evaluation in other["evaluations"]:
        evaluation["seed"] = seed
        if evaluation["split"] == "train" and evaluation["successes"] < evaluation["episodes"]:
            evaluation["successes"] += 1
            evaluation["success_rate"] = evaluation["successes"] / evaluation["episodes"]
    return other


def test_pool_joins_folders_of_other_seeds_into_one_report(quick, tmp_path):
    from unified_vla.evaluation.stats import wilson_interval

    out, seed0, _ = quick
    seeds12 = tmp_path / "seeds-1-2"
    seeds12.mkdir()
    seed1, seed2 = _as_seed(seed0, 1), _as_seed(seed0, 2)
    pair = {**seed1, "training_seeds": [1, 2], "runs": seed1["runs"] + seed2["runs"],
            "evaluations": seed1["evaluations"] + seed2["evaluations"]}
    (seeds12 / "results.json").write_text(json.dumps(pair))
    kept = tmp_path / "results_seeds12.json"  # a results file kept on its own (docs/compare/) pools like its folder
    kept.write_text(json.dumps(pair))
    pooled_dir = tmp_path / "pooled"
    result = runner.invoke(app, ["compare", "--pool", str(kept), "--pool", str(out), "--out", str(pooled_dir)],
                           env={"COLUMNS": "250"})
    assert result.exit_code == 0, result.output
    pooled = json.loads((pooled_dir / "results.json").read_text())
    assert pooled["training_seeds"] == [0, 1, 2]
    assert [p["training_seeds"] for p in pooled["pooled_from"]] == [[0], [1, 2]]  # by first seed
    assert pooled["sizes"] == seed0["sizes"]  # the tiny / small table: the lowest seed's folder's, as latency
    assert [(r["preset"], r["seed"]) for r in pooled["runs"]] == [(p, s) for p in PRESETS for s in (0, 1, 2)]
    for i, preset in enumerate(PRESETS):
        row = pooled["table"][i]
        for split in ("train", "heldout"):
            cells = [e for e in seed0["evaluations"] + pair["evaluations"]
                     if e["preset"] == preset and e["split"] == split]
            k, n = sum(e["successes"] for e in cells), sum(e["episodes"] for e in cells)
            cell = row["success"]["uvla/MobileNav-v0"][split]
            assert (cell["successes"], cell["episodes"], cell["ci95"]) == (k, n, list(wilson_interval(k, n)))
        sft = [s["final_loss"] for r in pooled["runs"] if r["preset"] == preset for s in r["stages"] if s["stage"] == "sft"]
        assert row["final_loss"]["sft"]["mean"] == pytest.approx(sum(sft) / 3) and len(set(sft)) == 2
        assert row["params"] == seed0["table"][i]["params"] and row["latency_ms"] == seed0["table"][i]["latency_ms"]
    pooled_line = next(line for line in (pooled_dir / "report.md").read_text().splitlines() if "**Pooled** from" in line)
    assert f"`{out}` (seeds 0;" in pooled_line and f"`{kept}` (seeds 1, 2;" in pooled_line
    for path in ("losses.png", "success.png", "latency.png"):
        with Image.open(pooled_dir / path) as image:
            image.load()
    # what cannot be pooled is refused, naming the folder
    from unified_vla.recipes.compare.pool import pool_results

    with pytest.raises(ConfigError, match="training seed 0"):
        pool_results([out, pooled_dir], tmp_path / "twice")
    other_recipe = tmp_path / "other-recipe"
    other_recipe.mkdir()
    (other_recipe / "results.json").write_text(json.dumps({**seed1, "recipe": {**seed1["recipe"], "batch_size": 8}}))
    with pytest.raises(ConfigError, match="recipe") as err:
        pool_results([out, other_recipe], tmp_path / "mixed")
    assert str(other_recipe) in str(err.value)
    with pytest.raises(ConfigError, match="no results.json"):
        pool_results([out, tmp_path / "missing"], tmp_path / "x")
    with pytest.raises(ConfigError, match="the pooled folders compare"):
        pool_results([out, seeds12], tmp_path / "y", presets=["pi0-tiny", "qwen-vla-tiny"])
    assert not any((tmp_path / name).exists() for name in ("twice", "mixed", "x", "y"))
