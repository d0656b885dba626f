"""``uvla demo --results-rl`` at smoke size: demos -> start stage -> early SFT -> RL seeds -> SB3 -> summary + curve."""

from __future__ import annotations

import json

import pytest

from unified_vla.errors import ConfigError
from unified_vla.recipes import results_rl
from unified_vla.recipes.budgets import RLResultsBudget
from unified_vla.training.checkpoint import list_checkpoints

# ~4 min of CPU (eight subprocess stages, SB3's minimum rollout of 2048 steps): beside the fast suite's budget
pytestmark = pytest.mark.slow

SMOKE = RLResultsBudget(
    "smoke", episodes=2, start_steps=2, sft_steps=2, batch_size=2, start_lr=2e-3, sft_lr=1e-3, warmup_steps=1,
    seeds=(0, 1), eval_episodes=2, sb3_timesteps=64,
    rl_overrides={"num_envs": 2, "iterations": 2, "rollout_chunks": 2, "epochs": 1, "minibatch_size": 4,
                  "eval_episodes": 2, "eval_every": 1, "save_every": 1, "value_warmup_iterations": 0})


@pytest.fixture(scope="module")
def rl_results(tmp_path_factory):
    out = tmp_path_factory.mktemp("results_rl")
    return out, results_rl.run_results_rl(SMOKE, "qwen-vla-tiny", out, num_envs=1)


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
    seeds = [[r["seed"] for r in json.loads((out / "eval" / f"{name}.json").read_text())["records"]]
             for name in ("sft", "rl-seed0", "rl-seed1")]
    sb3 = json.loads((out / "sb3" / "results.json").read_text())
    assert seeds[0] == seeds[1] == seeds[2] == [r["seed"] for r in sb3["records"]] == [1_000_000, 1_000_001]
    mean = sum(r["success_rate"] for r in summary["rl"]) / len(summary["rl"])
    assert summary["rl_mean_success"] == pytest.approx(mean)
    assert summary["gain_points"] == pytest.approx(100 * (mean - summary["sft"]["success_rate"]))
    assert [p["iteration"] for p in summary["rl"][0]["curve"]] == [0, 1, 2]
    assert (out / "rl_curve.png").stat().st_size > 1000
    assert json.loads((out / "summary.json").read_text()) == json.loads(json.dumps(summary))


def test_a_rerun_keeps_every_finished_run(rl_results):
    out, first = rl_results
    weights = {p: p.stat().st_mtime_ns for p in out.glob("*/checkpoints/*/model.safetensors")}
    assert len(weights) >= 2 + 2 * 2  # start, sft, two checkpoints per RL seed
    again = results_rl.run_results_rl(SMOKE, "qwen-vla-tiny", out, num_envs=1)
    assert {p: p.stat().st_mtime_ns for p in weights} == weights
    assert again["rl_mean_success"] == first["rl_mean_success"]


def test_a_changed_budget_refuses_the_kept_runs_instead_of_reusing_them(rl_results):
    out, _ = rl_results
    weights = {p: p.stat().st_mtime_ns for p in out.glob("rl-seed*/checkpoints/*/model.safetensors")}
    changed = RLResultsBudget(**{**SMOKE.__dict__, "rl_overrides": {**SMOKE.rl_overrides, "lr": 3e-5}})
    with pytest.raises(ConfigError) as err:
        results_rl.run_results_rl(changed, "qwen-vla-tiny", out, num_envs=1)
    assert err.value.field == "--out" and "rl-seed0" in str(err.value.value) and "lr" in str(err.value)
    assert {p: p.stat().st_mtime_ns for p in weights} == weights  # nothing replaced
