"""``uvla demo --results``: per evaluated env, demos with its noise -> SFT teleop -> eval (smoke size)."""

from __future__ import annotations

import json

import pytest

from unified_vla.cli import demo as demo_cli
from unified_vla.data.mixture import load_mixture
from unified_vla.training.checkpoint import list_checkpoints

SMOKE = demo_cli.ResultsBudget("smoke", episodes=2, steps=2, batch_size=2, lr=1e-3, warmup_steps=1,
                               eval_episodes=1, save_every=1)


@pytest.fixture(scope="module")
def results_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("results")
    return out, demo_cli.run_results(SMOKE, "qwen-vla-tiny", out, num_envs=1)


def test_each_env_gets_its_own_demos_run_and_evaluation(results_run):
    out, summary = results_run
    assert [row["steps"] for row in summary["stages"]] == [SMOKE.steps] * 2
    assert sorted((row["env"], row["split"]) for row in summary["evaluations"]) == sorted(
        (env, split) for env in demo_cli.RESULTS_DEMOS for split in ("train", "heldout"))
    assert all(row["episodes"] == SMOKE.eval_episodes for row in summary["evaluations"])
    assert json.loads((out / "summary.json").read_text())["evaluations"] == summary["evaluations"]
    for env_id, demos in demo_cli.RESULTS_DEMOS.items():
        name = env_id.removeprefix("uvla/").removesuffix("-v0").lower()
        info = json.loads((out / "data" / name / "meta" / "info.json").read_text())
        assert info["uvla_env"] == env_id and info["uvla_expert_noise"] == demos["noise"]
        assert info["uvla_episode_seeds"][0] == demos["seed"] and info["total_episodes"] == SMOKE.episodes
        spec, _ = load_mixture(out / f"{name}.yaml")  # validated like a shipped mixture
        assert [s.path for s in spec.datasets] == [str((out / "data" / name).resolve())]
        checkpoints = list_checkpoints(out / f"sft-{name}")
        assert checkpoints[-1].name == f"step_{SMOKE.steps:08d}"
        lineage = json.loads((checkpoints[-1] / "lineage.json").read_text())
        assert lineage["stage"] == "sft" and lineage["config"]["branch"] == "teleop"
        assert lineage["config"]["lr"] == SMOKE.lr and lineage["config"]["batch_size"] == SMOKE.batch_size


def test_a_rerun_keeps_complete_runs(results_run):
    out, first = results_run
    weights = {p: p.stat().st_mtime_ns for p in out.glob("sft-*/checkpoints/*/model.safetensors")}
    assert len(weights) >= 2
    again = demo_cli.run_results(SMOKE, "qwen-vla-tiny", out, num_envs=1)
    assert {p: p.stat().st_mtime_ns for p in weights} == weights
    assert [r["successes"] for r in again["evaluations"]] == [r["successes"] for r in first["evaluations"]]


def test_an_interrupted_collection_is_redone_and_another_size_refused(tmp_path):
    from unified_vla.cli.collect import SEEDS_INFO_KEY, collect
    from unified_vla.errors import ConfigError

    root = tmp_path / "nav"
    collect("uvla/MobileNav-v0", episodes=2, out=root)
    assert demo_cli._collected(root, 2)
    info_path = root / "meta" / "info.json"
    info = json.loads(info_path.read_text())
    with pytest.raises(ConfigError, match="2 episodes where this budget collects 3"):
        demo_cli._collected(root, 3)
    del info[SEEDS_INFO_KEY]  # as a collection killed before its last write leaves it
    info_path.write_text(json.dumps(info))
    assert not demo_cli._collected(root, 2)
    assert not demo_cli._collected(tmp_path / "absent", 2)
