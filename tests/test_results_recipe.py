"""``uvla demo --results``: per evaluated env, demos with its noise -> start-frame stage -> SFT teleop -> eval (smoke size)."""

from __future__ import annotations

import json

import pytest

from unified_vla.recipes import budgets, chain
from unified_vla.recipes.results import run_results
from unified_vla.data.mixture import load_mixture
from unified_vla.training.checkpoint import list_checkpoints

SMOKE = budgets.ResultsBudget("smoke", episodes=2, start_steps={env: 2 for env in budgets.RESULTS_DEMOS},
                               steps={env: 3 for env in budgets.RESULTS_DEMOS}, batch_size=2, start_lr=2e-3, lr=1e-3,
                               warmup_steps=1, eval_episodes=1, save_every=1, counterfactual_rooms=1)


@pytest.fixture(scope="module")
def results_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("results")
    return out, run_results(SMOKE, "qwen-vla-tiny", out, num_envs=1)


def test_each_env_gets_its_own_demos_start_stage_sft_and_evaluation(results_run):
    out, summary = results_run
    assert [(row["stage"], row["steps"]) for row in summary["stages"]] == [
        (f"{phase} {env.removeprefix('uvla/').removesuffix('-v0')}", steps)
        for env in budgets.RESULTS_DEMOS for phase, steps in (("start", 2), ("sft", 3))]
    assert sorted((row["env"], row["split"]) for row in summary["evaluations"]) == sorted(
        (env, split) for env in budgets.RESULTS_DEMOS for split in ("train", "heldout", "counterfactual"))
    plain = [row for row in summary["evaluations"] if row["split"] != "counterfactual"]
    assert all(row["episodes"] == SMOKE.eval_episodes for row in plain)
    for row in summary["evaluations"]:  # one room, once per target: the blind bound is 1 / its targets
        if row["split"] == "counterfactual":
            assert row["episodes"] >= 1 and row["blind_bound"] == 1 / row["episodes"]
    assert json.loads((out / "summary.json").read_text())["evaluations"] == summary["evaluations"]
    for env_id, demos in budgets.RESULTS_DEMOS.items():
        name = env_id.removeprefix("uvla/").removesuffix("-v0").lower()
        info = json.loads((out / "data" / name / "meta" / "info.json").read_text())
        assert info["uvla_env"] == env_id and info["uvla_expert_noise"] == demos["noise"]
        assert info["uvla_episode_seeds"][0] == demos["seed"] and info["total_episodes"] == SMOKE.episodes
        data = str((out / "data" / name).resolve())
        start_spec, _ = load_mixture(out / f"{name}_start.yaml")  # validated like a shipped mixture
        assert [(s.path, s.episode_frames, s.stages) for s in start_spec.datasets] == [(data, (0, 1), ("cpt",))]
        spec, _ = load_mixture(out / f"{name}.yaml")
        assert [(s.path, s.episode_frames, s.stages) for s in spec.datasets] == [(data, None, ("sft",))]
        start = list_checkpoints(out / f"start-{name}")[-1]
        assert start.name == f"step_{SMOKE.start_steps[env_id]:08d}"
        start_lineage = json.loads((start / "lineage.json").read_text())
        assert start_lineage["stage"] == "cpt" and start_lineage["config"]["lr"] == SMOKE.start_lr
        sft = list_checkpoints(out / f"sft-{name}")[-1]
        assert sft.name == f"step_{SMOKE.steps[env_id]:08d}"
        lineage = json.loads((sft / "lineage.json").read_text())
        assert lineage["stage"] == "sft" and lineage["config"]["branch"] == "teleop"
        assert lineage["config"]["lr"] == SMOKE.lr and lineage["config"]["batch_size"] == SMOKE.batch_size
        assert lineage["parent"]["stage"] == "cpt" and f"start-{name}" in lineage["parent"]["path"]
        assert (sft / "eval" / f"{env_id.replace('/', '_')}-train.json").exists()


def test_a_rerun_keeps_complete_runs(results_run):
    out, first = results_run
    weights = {p: p.stat().st_mtime_ns for p in out.glob("*-*/checkpoints/*/model.safetensors")}
    assert len(weights) >= 4
    again = run_results(SMOKE, "qwen-vla-tiny", out, num_envs=1)
    assert {p: p.stat().st_mtime_ns for p in weights} == weights
    assert [r["successes"] for r in again["evaluations"]] == [r["successes"] for r in first["evaluations"]]


def test_an_interrupted_collection_is_redone_and_another_size_refused(tmp_path):
    from unified_vla.data.collect import SEEDS_INFO_KEY, collect
    from unified_vla.errors import ConfigError

    root = tmp_path / "nav"
    collect("uvla/MobileNav-v0", episodes=2, out=root)
    assert chain.collected(root, 2)
    info_path = root / "meta" / "info.json"
    info = json.loads(info_path.read_text())
    with pytest.raises(ConfigError, match="2 episodes where this budget collects 3"):
        chain.collected(root, 3)
    del info[SEEDS_INFO_KEY]  # as a collection killed before its last write leaves it
    info_path.write_text(json.dumps(info))
    assert not chain.collected(root, 2)
    assert not chain.collected(tmp_path / "absent", 2)


def test_chains_run_in_order_side_by_side_and_a_failure_stops_its_chain(tmp_path):
    """Each env's jobs run one after another (the SFT needs its start stage); a failed job raises, naming it."""
    import sys

    from unified_vla.errors import ConfigError

    def job(label, code=0):
        marker = tmp_path / f"{label}.done"
        script = f"import pathlib, sys; pathlib.Path({str(marker)!r}).write_text(str(len(list(pathlib.Path({str(tmp_path)!r}).glob('*.done'))))); sys.exit({code})"
        return chain.TrainJob(label, tmp_path / label, steps=1, command=[sys.executable, "-c", script])

    chain.train_chains({"a": [job("a1"), job("a2")], "b": [job("b1")]})
    assert int((tmp_path / "a2.done").read_text()) > int((tmp_path / "a1.done").read_text())
    assert (tmp_path / "b1.done").exists() and (tmp_path / "a1.log").exists()
    with pytest.raises(ConfigError, match="c1.*exit 3"):
        chain.train_chains({"c": [job("c1", code=3), job("c2")]})
    assert not (tmp_path / "c2.done").exists()
