"""``uvla demo --results-rl`` at smoke size: demos -> start stage -> early SFT -> RL seeds -> the equal-time SFT
control -> SB3 -> summary + curves; and ``--sft-from`` a ``make results`` folder (MobileNav and the tabletop)."""

from __future__ import annotations

import json

import pytest
import yaml
from typer.testing import CliRunner

from unified_vla.cli.main import app
from unified_vla.errors import ConfigError
from unified_vla.recipes import budgets, results_rl
from unified_vla.recipes.budgets import RLResultsBudget
from unified_vla.recipes.results import run_results
from unified_vla.training.checkpoint import list_checkpoints, load_checkpoint
# Imported here, before two tests below patch ``checkpoint.list_checkpoints``: a module first imported inside the
# patch would bind the stub for the rest of the session (run.py imports it at module level).
import unified_vla.training.run  # noqa: F401, E402

# ~4 min of CPU for the early-SFT recipe (eight subprocess stages, SB3's minimum rollout of 2048 steps) and ~3 for
# --sft-from (a make results at smoke size, then RL and the control on two envs): beside the fast suite
slow = pytest.mark.slow

SMOKE = RLResultsBudget(
    "smoke", episodes=2, start_steps=2, sft_steps=2, batch_size=2, start_lr=2e-3, sft_lr=1e-3, warmup_steps=1,
    seeds=(0, 1), eval_episodes=2, sb3_timesteps=64,
    rl_overrides={"num_envs": 2, "iterations": 2, "rollout_chunks": 2, "epochs": 1, "minibatch_size": 4,
                  "eval_episodes": 2, "eval_every": 1, "save_every": 1, "value_warmup_iterations": 0})
# --sft-from: one seed, the progress row on (MobileNav only: the tabletop reports no goal distance), no SB3 (the
# early-SFT run above has its row; its minimum rollout on the tabletop is 8 of this test's 13 min on 2 busy cores)
SMOKE_FROM = RLResultsBudget(**{**SMOKE.__dict__, "seeds": (0,), "progress_row_reward": 0.5, "sb3_timesteps": 0,
                                "rl_overrides": {**SMOKE.rl_overrides, "iterations": 1}})
# one training seed: --sft-from starts from seed 0's SFT (RESULTS_BUDGET.seeds[0]), the only one it reads
RESULTS_SMOKE = budgets.ResultsBudget(
    "smoke", episodes={env: 2 for env in budgets.RESULTS_DEMOS}, start_steps={env: 2 for env in budgets.RESULTS_DEMOS},
    steps={env: 2 for env in budgets.RESULTS_DEMOS}, batch_size=2, start_lr=2e-3, lr=1e-3, warmup_steps=1,
    eval_episodes=1, save_every=2, counterfactual_rooms=0, seeds=(0,))
NAV, TABLETOP = "uvla/MobileNav-v0", "uvla/TabletopPickPlace-v0"


def _seeds(path) -> list[int]:
    return [r["seed"] for r in json.loads(path.read_text())["records"]]


@pytest.fixture(scope="module")
def rl_results(tmp_path_factory):
    out = tmp_path_factory.mktemp("results_rl")
    return out, results_rl.run_results_rl(SMOKE, "qwen-vla-tiny", out, num_envs=1)


@slow
def test_the_rl_recipe_starts_every_seed_from_the_early_sft_and_scores_all_on_the_same_episodes(rl_results):
    out, summary = rl_results
    sft = list_checkpoints(out / "sft")[-1]
    assert sft.name == f"step_{SMOKE.sft_steps:08d}" and summary["sft"]["checkpoint"] == str(sft)
    assert [r["seed"] for r in summary["rl"]] == list(SMOKE.seeds)
    for seed in SMOKE.seeds:
        final = list_checkpoints(out / f"rl-seed{seed}")[-1]
        lineage = json.loads((final / "lineage.json").read_text())
        assert lineage["stage"] == "rl" and lineage["parent"]["path"] == str(sft.resolve())
        assert lineage["config"]["seed"] == seed and lineage["config"]["iterations"] == 2
        scored = json.loads((out / "eval" / f"rl-seed{seed}.json").read_text())
        assert scored["checkpoint"] == str(final)
    seeds = [_seeds(out / "eval" / f"{name}.json") for name in ("sft", "rl-seed0", "rl-seed1")]
    sb3 = json.loads((out / "sb3" / "results.json").read_text())
    assert seeds[0] == seeds[1] == seeds[2] == [r["seed"] for r in sb3["records"]] == [1_000_000, 1_000_001]
    mean = sum(r["success_rate"] for r in summary["rl"]) / len(summary["rl"])
    assert summary["rl_mean_success"] == pytest.approx(mean)
    assert summary["gain_points"] == pytest.approx(100 * (mean - summary["sft"]["success_rate"]))
    assert [p["iteration"] for p in summary["rl"][0]["curve"]] == [0, 1, 2]
    assert (out / "rl_curve.png").stat().st_size > 1000
    assert json.loads((out / "summary.json").read_text()) == json.loads(json.dumps(summary))


@slow
def test_the_control_trains_the_same_sft_further_for_the_mean_rl_training_time_on_the_same_episodes(rl_results):
    out, summary = rl_results
    sft, control = list_checkpoints(out / "sft")[-1], summary["control"]
    mean_train_s = sum(r["train_s"] for r in summary["rl"]) / len(summary["rl"])
    assert control["seconds"] == pytest.approx(max(0.1, round(mean_train_s, 1)))
    lineage = json.loads((list_checkpoints(out / "control")[-1] / "lineage.json").read_text())
    assert lineage["stage"] == "sft" and lineage["parent"]["path"] == str(sft.resolve())  # more SFT on the RL start
    sft_config = json.loads((sft / "lineage.json").read_text())["config"]
    for key in ("mixture", "lr", "batch_size", "warmup_steps", "branch"):
        assert lineage["config"][key] == sft_config[key], key
    assert lineage["config"]["max_seconds"] == control["seconds"] and lineage["config"]["min_lr_ratio"] == 1.0
    state = load_checkpoint(list_checkpoints(out / "control")[-1])[0].trainer_state
    assert state["stopped_at_time_limit"] and control["train_s"] >= control["seconds"]  # stopped by time, not steps
    assert _seeds(out / "eval" / "control.json") == _seeds(out / "eval" / "rl-seed0.json") == _seeds(out / "eval" / "sft.json")
    assert summary["gain_over_control_points"] == pytest.approx(100 * (summary["rl_mean_success"] - control["success_rate"]))
    assert [p["train_s"] for p in control["curve"]] == [0.0, control["train_s"]]
    assert control["curve"][0]["success_rate"] == summary["sft"]["success_rate"]
    # the RL curves' time axis: training seconds up to each evaluation, rising to the run's total
    for row in summary["rl"]:
        times = [p["train_s"] for p in row["curve"]]
        assert times[0] == 0.0 and times == sorted(times) and times[-1] == pytest.approx(row["train_s"])
        assert row["train_s"] < row["wall_s"]  # the evaluations are not counted


@slow
def test_the_curves_are_two_panels_iteration_and_time(rl_results):
    import matplotlib.image

    out, summary = rl_results
    assert summary["curve_panels"] == 2
    assert matplotlib.image.imread(out / "rl_curve.png").shape[:2] == (400, 1100)  # one row of two 5.5 x 4 in panels


@slow
def test_a_rerun_keeps_every_finished_run(rl_results):
    out, first = rl_results
    weights = {p: p.stat().st_mtime_ns for p in out.glob("*/checkpoints/*/model.safetensors")}
    assert len(weights) >= 2 + 2 * 2 + 1  # start, sft, two checkpoints per RL seed, the control
    again = results_rl.run_results_rl(SMOKE, "qwen-vla-tiny", out, num_envs=1)
    assert {p: p.stat().st_mtime_ns for p in weights} == weights
    assert again["rl_mean_success"] == first["rl_mean_success"]
    assert again["control"] == first["control"]


@slow
def test_a_changed_budget_refuses_the_kept_runs_instead_of_reusing_them(rl_results):
    out, _ = rl_results
    weights = {p: p.stat().st_mtime_ns for p in out.glob("rl-seed*/checkpoints/*/model.safetensors")}
    changed = RLResultsBudget(**{**SMOKE.__dict__, "rl_overrides": {**SMOKE.rl_overrides, "lr": 3e-5}})
    with pytest.raises(ConfigError) as err:
        results_rl.run_results_rl(changed, "qwen-vla-tiny", out, num_envs=1)
    assert err.value.field == "--out" and "rl-seed0" in str(err.value.value) and "lr" in str(err.value)
    assert {p: p.stat().st_mtime_ns for p in weights} == weights  # nothing replaced


# ---------------------------------------------------------------- --sft-from a make results folder
@pytest.fixture(scope="module")
def from_results(tmp_path_factory):
    results_out = tmp_path_factory.mktemp("results")
    run_results(RESULTS_SMOKE, "qwen-vla-tiny", results_out, num_envs=1)
    out = tmp_path_factory.mktemp("results_rl_from")
    return results_out, out, results_rl.run_results_rl(SMOKE_FROM, "qwen-vla-tiny", out, num_envs=1,
                                                       sft_from=results_out)


@slow
@pytest.mark.timeout(1200)  # ~3 min on 2 busy cores: a make results, then RL and the control on two envs
def test_sft_from_starts_rl_and_the_control_from_the_make_results_sft_of_each_env(from_results):
    results_out, out, summary = from_results
    assert list(summary["envs"]) == [NAV, TABLETOP] and summary["sft_from"] == str(results_out)
    assert not set(results_rl.EARLY_SFT_FIELDS) & set(summary["budget"])  # its SFT starts were kept, not built
    assert list(summary["budget"]["seeds"]) == list(SMOKE_FROM.seeds)
    for env, name in ((NAV, "mobilenav"), (TABLETOP, "tabletoppickplace")):
        env_summary, folder = summary["envs"][env], out / name
        sft = list_checkpoints(results_out / f"sft-{name}-seed0")[-1]
        assert env_summary["sft"]["checkpoint"] == str(sft)
        rl = json.loads((list_checkpoints(folder / "rl-seed0")[-1] / "lineage.json").read_text())
        assert rl["parent"]["path"] == str(sft.resolve()) and rl["config"]["env"] == env
        assert rl["config"]["progress_reward"] == 0.0  # the headline rows: the sparse success reward
        control = json.loads((list_checkpoints(folder / "control")[-1] / "lineage.json").read_text())
        assert control["parent"]["path"] == str(sft.resolve())
        assert control["config"]["mixture"] == str(results_out / f"{name}.yaml")
        sft_config = json.loads((sft / "lineage.json").read_text())["config"]
        assert sft_config["min_lr_ratio"] < 1.0  # make results' SFT: a cosine to its floor
        # more SFT at the lr its SFT ended at, not a restart at the peak
        assert control["config"]["lr"] == pytest.approx(RESULTS_SMOKE.lr * sft_config["min_lr_ratio"])
        seeds = [_seeds(folder / "eval" / f"{n}.json") for n in ("sft", "rl-seed0", "control")]
        assert seeds[0] == seeds[1] == seeds[2] == [1_000_000, 1_000_001]
        assert "gain_over_control_points" in env_summary and env_summary["sb3"] is None
    # the progress term: its own row, where the env reports a distance
    progress = summary["envs"][NAV]["rl_progress"]
    assert progress["progress_reward"] == 0.5 and [r["seed"] for r in progress["rows"]] == [0]
    lineage = json.loads((list_checkpoints(out / "mobilenav" / "rl-progress0.5-seed0")[-1] / "lineage.json").read_text())
    assert lineage["config"]["progress_reward"] == 0.5
    assert (out / "mobilenav" / "rl-progress0.5-seed0.log").is_file()  # its log beside it, named after it
    assert "rl_progress" not in summary["envs"][TABLETOP]
    # tabletop RL re-plans every 2 of its 16 steps on 60-step episodes (its EnvSpec), as its evaluation does
    steps = json.loads((out / "tabletoppickplace" / "eval" / "rl-seed0.json").read_text())["execute_steps"]
    assert steps == 2
    assert summary["curve_panels"] == 4  # a row of two panels per env
    assert not any(results_out.rglob("rl-seed*"))  # nothing written in the make results folder


def test_sft_from_a_missing_folder_or_env_is_refused_naming_the_option_and_the_path(tmp_path):
    missing = tmp_path / "no-results"
    with pytest.raises(ConfigError) as err:
        results_rl.run_results_rl(SMOKE, "qwen-vla-tiny", tmp_path / "out", num_envs=1, sft_from=missing)
    assert err.value.field == "--sft-from" and err.value.value == str(missing) and "make results" in str(err.value)
    partial = tmp_path / "partial"
    (partial / "sft-mobilenav").mkdir(parents=True)  # a one-seed make results' name: not read, named in the error
    with pytest.raises(ConfigError, match="rename it and start-mobilenav to sft-mobilenav-seed0 and start-mobilenav-seed0") as err:
        results_rl.check_sft_from(partial, tmp_path / "out", [NAV], "qwen-vla-tiny")
    assert err.value.field == "--sft-from" and err.value.value == str(partial / "sft-mobilenav-seed0")
    assert "no such folder" in str(err.value)
    (partial / "sft-mobilenav-seed0").mkdir()
    with pytest.raises(ConfigError, match="no complete SFT checkpoint") as err:
        results_rl.check_sft_from(partial, tmp_path / "out", [NAV], "qwen-vla-tiny")
    assert err.value.field == "--sft-from" and err.value.value == str(partial / "sft-mobilenav-seed0")
    with pytest.raises(ConfigError, match="--out") as err:  # results-rl would write into (or --fresh clear) it
        results_rl.check_sft_from(partial, partial, [NAV], "qwen-vla-tiny")
    assert not (tmp_path / "out").exists()


def test_the_cli_refuses_sft_from_before_writing_anything(tmp_path):
    out, missing = tmp_path / "out", tmp_path / "no-results"
    result = CliRunner().invoke(app, ["demo", "--results-rl", "--sft-from", str(missing), "--out", str(out), "--fresh"])
    assert result.exit_code == 2 and "--sft-from" in result.output and str(missing) in result.output
    result = CliRunner().invoke(app, ["demo", "--quick", "--sft-from", str(missing), "--out", str(out)])
    assert result.exit_code == 2 and "only with --results-rl" in result.output
    assert not out.exists()


def test_sft_from_refuses_an_unfinished_sft(tmp_path, monkeypatch):
    """A make results interrupted mid-SFT leaves a checkpoint short of its steps: not the start it claims to be."""
    run = tmp_path / "results" / "sft-mobilenav-seed0" / "checkpoints" / "step_00000500"
    run.mkdir(parents=True)
    (run / "lineage.json").write_text(json.dumps({"stage": "sft", "preset": "qwen-vla-tiny", "config": {"steps": 3000}}))
    monkeypatch.setattr("unified_vla.training.checkpoint.list_checkpoints", lambda path: [run] if "sft-" in str(path) else [])
    with pytest.raises(ConfigError, match="step 500 of 3000") as err:
        results_rl.check_sft_from(tmp_path / "results", tmp_path / "out", [NAV], "qwen-vla-tiny")
    assert err.value.field == "--sft-from"


def test_sft_from_starts_from_the_first_seed_of_make_results(tmp_path, monkeypatch):
    """make results leaves sft-<env>-seed0/1/2; results-rl starts from seed 0's, whatever the other seeds hold."""
    results = tmp_path / "results"
    for env in (NAV, TABLETOP):
        name = results_rl.env_run_name(env)
        (results / f"{name}.yaml").parent.mkdir(parents=True, exist_ok=True)
        (results / f"{name}.yaml").write_text("name: x")
        for seed in (0, 1, 2):
            checkpoint = results / f"sft-{name}-seed{seed}" / "checkpoints" / "step_00000003"
            checkpoint.mkdir(parents=True)
            (checkpoint / "lineage.json").write_text(json.dumps({"stage": "sft", "preset": "qwen-vla-tiny",
                                                                 "config": {"steps": 3}}))
    monkeypatch.setattr("unified_vla.training.checkpoint.list_checkpoints",
                        lambda run: sorted((run / "checkpoints").glob("step_*")) if run.is_dir() else [])
    found = results_rl.check_sft_from(results, tmp_path / "out", [NAV, TABLETOP], "qwen-vla-tiny")
    assert budgets.RESULTS_BUDGET.seeds[0] == 0
    assert {env: checkpoint.parent.parent.name for env, (checkpoint, _) in found.items()} == {
        NAV: "sft-mobilenav-seed0", TABLETOP: "sft-tabletoppickplace-seed0"}
    assert found[NAV][1] == results / "mobilenav.yaml"


def test_a_control_trained_longer_than_the_rl_runs_is_refused_not_reused(tmp_path, monkeypatch):
    """RL re-run faster than before: the kept control would have had more time than RL; it is never silently kept."""
    run = tmp_path / "nav" / "control"
    run.mkdir(parents=True)
    (run / "config.yaml").write_text(yaml.safe_dump({"max_seconds": 120.0}))
    monkeypatch.setattr("unified_vla.training.checkpoint.list_checkpoints", lambda path: [run / "checkpoints" / "x"])
    start = results_rl.RLStart(NAV, tmp_path / "sft", tmp_path / "mixture.yaml", tmp_path / "nav")
    with pytest.raises(ConfigError, match="move it aside") as err:
        results_rl._control_job(SMOKE, "qwen-vla-tiny", start, 60.0)
    assert err.value.field == "--out" and err.value.value == str(run)



def test_env_picks_the_sft_from_envs_rl_trains_and_an_env_without_a_start_is_refused(tmp_path, monkeypatch):
    """``make results-rl RESULTS_ENVS=uvla/TabletopPickPlace-v0``: RL from that env's make results SFT alone; an env
    make results trains no SFT for, or --env without --sft-from (the early-SFT start is MobileNav's), is refused by
    name before anything is written."""
    assert results_rl.rl_envs(SMOKE) == (NAV, TABLETOP) == SMOKE.sft_from_envs
    assert results_rl.rl_envs(SMOKE, [TABLETOP]) == (TABLETOP,)
    assert results_rl.rl_envs(SMOKE, [TABLETOP, NAV]) == (NAV, TABLETOP)  # the budget's order
    with pytest.raises(ConfigError) as err:
        results_rl.rl_envs(SMOKE, ["uvla/Highway-v0"])
    assert err.value.field == "--env" and err.value.value == "uvla/Highway-v0" and TABLETOP in str(err.value)
    with pytest.raises(ConfigError) as err:
        results_rl.run_results_rl(SMOKE, "qwen-vla-tiny", tmp_path / "out", num_envs=1, envs=[TABLETOP])
    assert err.value.field == "--env" and "--sft-from" in str(err.value)
    # the CLI: only the named env's SFT is looked for (MobileNav's is absent here and not asked for)
    results = tmp_path / "results"
    name = results_rl.env_run_name(TABLETOP)
    checkpoint = results / f"sft-{name}-seed0" / "checkpoints" / "step_00000003"
    checkpoint.mkdir(parents=True)
    (checkpoint / "lineage.json").write_text(json.dumps({"stage": "sft", "preset": "qwen-vla-tiny",
                                                         "config": {"steps": 3}}))
    (results / f"{name}.yaml").write_text("name: x")
    monkeypatch.setattr("unified_vla.training.checkpoint.list_checkpoints",
                        lambda run: sorted((run / "checkpoints").glob("step_*")) if run.is_dir() else [])
    assert list(results_rl.check_sft_from(results, tmp_path / "out", results_rl.rl_envs(SMOKE, [TABLETOP]),
                                          "qwen-vla-tiny")) == [TABLETOP]
    out = tmp_path / "out"
    for extra in (["--env", "uvla/Highway-v0", "--sft-from", str(results)], ["--env", TABLETOP]):
        result = CliRunner().invoke(app, ["demo", "--results-rl", *extra, "--out", str(out)])
        assert result.exit_code == 2 and "--env" in result.output, (extra, result.output)
    assert not out.exists()


# ---------------------------------------------------------------- --sft-from a uvla transfer folder
DIFF_DRIVE = "uvla/MobileNavDiffDrive-v0"


def _fake_transfer(root, inits=("scratch", "pretrained", "cpt-only"), counts=(4, 2), steps=3):
    """A uvla transfer --out as results-rl reads it: its fingerprint, results.json, each init's SFT per demo count
    and seed, and the SFT mixtures (the checkpoints' step = their config's steps: finished)."""
    from unified_vla.recipes.transfer import FINGERPRINT_FILE, cell_dir

    root.mkdir(parents=True)
    (root / FINGERPRINT_FILE).write_text("{}")
    (root / "results.json").write_text(json.dumps({"env": DIFF_DRIVE, "budget": {"inits": list(inits),
                                                                                   "demo_counts": list(counts)}}))
    (root / "data").mkdir()
    for n in counts:
        (root / "data" / f"sft-n{n}.yaml").write_text("name: x")
        for init in inits:
            for seed in (0, 1):
                checkpoint = cell_dir(root, init, n, seed) / "checkpoints" / f"step_{steps:08d}"
                checkpoint.mkdir(parents=True)
                (checkpoint / "lineage.json").write_text(json.dumps({"stage": "sft", "preset": "qwen-vla-tiny",
                                                                     "config": {"steps": steps}}))
    return root


def test_sft_from_a_transfer_starts_from_its_fewest_demos_sft_of_the_budgets_init_seed_0(tmp_path, monkeypatch):
    """The few-shot start: cpt-only's SFT on the fewest demos, training seed 0, and the mixture of those demos
    (the control's); --env may name only the transfer's robot; a folder without results.json (a transfer still
    running) or without the init is refused by name, before anything is written."""
    monkeypatch.setattr("unified_vla.training.checkpoint.list_checkpoints",
                        lambda run: sorted((run / "checkpoints").glob("step_*")) if run.is_dir() else [])
    folder = _fake_transfer(tmp_path / "transfer")
    # its own budget: every denoising step credited, no SB3 row (the robot has no privileged state); else make results'
    assert results_rl.rl_budget(folder) is budgets.RL_TRANSFER_BUDGET
    assert results_rl.rl_budget(tmp_path) is results_rl.rl_budget(None) is budgets.RL_RESULTS_BUDGET
    assert budgets.RL_TRANSFER_BUDGET.rl_overrides["sde_steps"] == "all"
    assert budgets.RL_TRANSFER_BUDGET.sb3_timesteps == 0 and budgets.RL_TRANSFER_BUDGET.progress_row_reward == 0
    found = results_rl.find_starts(SMOKE, folder, tmp_path / "out", [], "qwen-vla-tiny")
    assert SMOKE.transfer_init == "cpt-only" and list(found) == [DIFF_DRIVE]
    checkpoint, mixture = found[DIFF_DRIVE]
    assert checkpoint == folder / "runs" / "cpt-only" / "n2" / "seed0" / "sft" / "checkpoints" / "step_00000003"
    assert mixture == folder / "data" / "sft-n2.yaml"
    assert results_rl.find_starts(SMOKE, folder, tmp_path / "out", [DIFF_DRIVE], "qwen-vla-tiny") == found
    with pytest.raises(ConfigError) as err:
        results_rl.find_starts(SMOKE, folder, tmp_path / "out", [NAV], "qwen-vla-tiny")
    assert err.value.field == "--env" and err.value.value == NAV and DIFF_DRIVE in str(err.value)
    with pytest.raises(ConfigError, match="--out") as err:
        results_rl.find_starts(SMOKE, folder, folder, [], "qwen-vla-tiny")
    assert err.value.field == "--sft-from"
    with pytest.raises(ConfigError, match="pass --preset qwen-vla-tiny"):
        results_rl.find_starts(SMOKE, folder, tmp_path / "out", [], "pi0-tiny")
    no_init = _fake_transfer(tmp_path / "no-init", inits=("scratch", "pretrained"))
    with pytest.raises(ConfigError, match="'cpt-only' init") as err:
        results_rl.find_starts(SMOKE, no_init, tmp_path / "out", [], "qwen-vla-tiny")
    assert err.value.field == "--sft-from" and err.value.value == str(no_init)
    (folder / "results.json").unlink()
    with pytest.raises(ConfigError, match="make transfer") as err:
        results_rl.find_starts(SMOKE, folder, tmp_path / "out", [], "qwen-vla-tiny")
    assert err.value.value == str(folder / "results.json")
    assert not (tmp_path / "out").exists()


def test_sft_from_a_transfer_refuses_an_unfinished_few_shot_sft(tmp_path, monkeypatch):
    monkeypatch.setattr("unified_vla.training.checkpoint.list_checkpoints",
                        lambda run: sorted((run / "checkpoints").glob("step_*")) if run.is_dir() else [])
    folder = _fake_transfer(tmp_path / "transfer")
    lineage = folder / "runs" / "cpt-only" / "n2" / "seed0" / "sft" / "checkpoints" / "step_00000003" / "lineage.json"
    lineage.write_text(json.dumps({"stage": "sft", "preset": "qwen-vla-tiny", "config": {"steps": 500}}))
    with pytest.raises(ConfigError, match=r"step 3 of 500: re-run `uvla transfer`") as err:
        results_rl.find_starts(SMOKE, folder, tmp_path / "out", [], "qwen-vla-tiny")
    assert err.value.field == "--sft-from" and err.value.value == str(lineage.parent.parent.parent)


@slow
@pytest.mark.timeout(1200)
def test_rl_from_a_quick_transfer_trains_its_robot_from_the_few_shot_sft(tmp_path):
    """End to end: uvla transfer --quick, then the RL recipe from its folder: RL, the control and the evaluations
    of the held-out robot, from cpt-only's fewest-demos SFT, in OUT/mobilenavdiffdrive/."""
    from unified_vla.recipes import transfer

    source = tmp_path / "transfer"
    transfer.run_transfer(transfer.TRANSFER_BUDGETS["quick"], source, num_envs=1)
    out = tmp_path / "rl"
    summary = results_rl.run_results_rl(SMOKE_FROM, "qwen-vla-tiny", out, num_envs=1, sft_from=source)
    n = min(transfer.TRANSFER_BUDGETS["quick"].demo_counts)
    sft = list_checkpoints(transfer.cell_dir(source, "cpt-only", n, 0))[-1]
    env_summary, folder = summary["envs"][DIFF_DRIVE], out / "mobilenavdiffdrive"
    assert list(summary["envs"]) == [DIFF_DRIVE] and env_summary["sft"]["checkpoint"] == str(sft)
    rl = json.loads((list_checkpoints(folder / "rl-seed0")[-1] / "lineage.json").read_text())
    assert rl["parent"]["path"] == str(sft.resolve()) and rl["config"]["env"] == DIFF_DRIVE
    control = json.loads((list_checkpoints(folder / "control")[-1] / "lineage.json").read_text())
    assert control["config"]["mixture"] == str(source / "data" / f"sft-n{n}.yaml")
    seeds = [_seeds(folder / "eval" / f"{name}.json") for name in ("sft", "rl-seed0", "control")]
    assert seeds[0] == seeds[1] == seeds[2]
    assert not any(source.rglob("rl-seed*"))  # nothing written in the transfer folder
