"""The held-out robot and ``uvla transfer``.

The robot (``uvla/MobileNavDiffDrive-v0``, ``prompts/sim_diff_drive.yaml``): its prompt differs from every
pretraining embodiment's, its expert succeeds and a random policy does not, and no T2A / CPT mixture holds its data.
The command: ``uvla transfer --quick`` (shared by the module) writes its JSON, report and PNG, every init and N met
the same evaluation episodes, and a re-run keeps every cell.
"""

from __future__ import annotations

import json
import shutil

import gymnasium as gym
import numpy as np
import pytest
import yaml
from PIL import Image
from typer.testing import CliRunner

import unified_vla.envs  # noqa: F401  (registers the ids)
from unified_vla.cli.main import app
from unified_vla.data.mixture import SHIPPED_MIXTURES_DIR, load_mixture
from unified_vla.embodiment import (
    SHIPPED_PROMPTS_DIR,
    load_embodiment,
    load_embodiment_file,
)
from unified_vla.envs import suite_spec
from unified_vla.envs.experts import make_expert
from unified_vla.errors import ConfigError
from unified_vla.evaluation.runner import EVAL_SEED_BASE
from unified_vla.presets import get_preset
from unified_vla.recipes import transfer
from unified_vla.recipes.budgets import RESULTS_BUDGET, RESULTS_DEMOS

TARGET = transfer.TARGET_ENV
HELD_OUT = suite_spec(TARGET).embodiment
PRETRAINING = ("t2a", "cpt")  # the stages whose data the held-out robot must never be part of
runner = CliRunner()


def _pretraining_embodiments() -> set[str]:
    return {body for name in ("t2a", "cpt") for _, body in transfer.mixture_embodiments(str(SHIPPED_MIXTURES_DIR / f"{name}.yaml"))}


# ---------------------------------------------------------------- the held-out robot
def test_the_held_out_prompt_validates_and_differs_from_every_pretraining_embodiment():
    body = load_embodiment_file(SHIPPED_PROMPTS_DIR / f"{HELD_OUT}.yaml")
    assert body.name == HELD_OUT and body.kind == "navigation"
    pretraining = _pretraining_embodiments()
    assert HELD_OUT not in pretraining and "sim_base" in pretraining and None not in pretraining
    for name in pretraining:
        other = load_embodiment(name)
        assert other.action_channels != body.action_channels, name  # the layout differs from every one
        assert (other.control_frequency_hz, other.cameras) != (body.control_frequency_hz, body.cameras), name
    sim_base = load_embodiment("sim_base")  # the same room's pretraining robot: other channels and frequency
    assert body.num_action_channels == 2 < sim_base.num_action_channels
    assert body.control_frequency_hz != sim_base.control_frequency_hz
    assert body.render_prompt("go to the red door") != sim_base.render_prompt("go to the red door")


def test_no_pretraining_mixture_holds_the_held_out_robot(tmp_path):
    """Every shipped mixture: no T2A / CPT entry is the held-out robot's (by embodiment or by the env creating it)."""
    for path in sorted(SHIPPED_MIXTURES_DIR.glob("*.yaml")):
        spec, _ = load_mixture(path)
        for entry in spec.datasets:
            if set(entry.stages) & set(PRETRAINING):
                assert entry.embodiment != HELD_OUT, (path.name, entry.path)
                assert entry.create is None or entry.create.env != TARGET, (path.name, entry.path)
        transfer.check_held_out(str(path), TARGET)
    assert all(body != HELD_OUT for body in _pretraining_embodiments())
    leaky = tmp_path / "leaky.yaml"  # ... and the check the command runs refuses one that does
    leaky.write_text(yaml.safe_dump({"name": "leaky", "datasets": [
        {"path": "runs/data/mobile_nav", "create": {"env": "uvla/MobileNav-v0"}, "weight": 1.0, "stages": ["cpt"]},
        {"path": "runs/data/diff", "create": {"env": TARGET}, "weight": 1.0, "stages": ["t2a", "cpt"]}]}))
    with pytest.raises(ConfigError, match="held-out robot"):
        transfer.check_held_out(str(leaky), TARGET)


def _success_rate(env_id: str, policy, episodes: int) -> float:
    env = gym.make(env_id)
    successes = []
    for seed in range(episodes):
        obs, info = env.reset(seed=seed)
        act = policy(env)
        terminated = truncated = False
        while not (terminated or truncated):
            obs, _, terminated, truncated, info = env.step(act(obs))
        successes.append(info["success"])
    env.close()
    return float(np.mean(successes))


def test_the_expert_succeeds_and_a_random_policy_does_not():
    def expert(env):
        chosen = make_expert(env)
        return lambda obs: chosen.act(obs)[0]

    def random(env):
        rng = np.random.default_rng(0)
        return lambda obs: rng.uniform(env.action_space.low, env.action_space.high).astype(np.float32)

    assert _success_rate(TARGET, expert, 20) >= 0.95
    assert _success_rate(TARGET, random, 20) <= 0.1


def test_one_step_follows_the_arc_the_expert_plans_with():
    """The expert's chunk prediction (``integrate_arc``) is where the base ends; each chord fits the room's bounds."""
    from unified_vla.envs.mobile_nav import MAX_WAYPOINT
    from unified_vla.envs.mobile_nav_diff_drive import (
        CHORDS,
        MAX_ARC,
        arc_waypoint,
        integrate_arc,
    )

    assert np.all(np.abs(arc_waypoint(MAX_ARC[0] / CHORDS, MAX_ARC[1] / CHORDS)) <= MAX_WAYPOINT)
    env = gym.make(TARGET)
    env.reset(seed=0)
    base = env.unwrapped
    for arc in ([0.5, 0.0], [0.4, 0.6], [0.0, -0.7], [0.3, -0.3]):
        planned = integrate_arc(base.pose(), np.array(arc))
        env.step(np.array(arc, np.float32))
        np.testing.assert_allclose(base.pose(), planned, atol=0.04)
    env.close()


# ---------------------------------------------------------------- uvla transfer
@pytest.fixture(scope="module")
def quick(tmp_path_factory):
    out = tmp_path_factory.mktemp("transfer") / "quick"
    result = runner.invoke(app, ["transfer", "--quick", "--num-envs", "1", "--out", str(out)], env={"COLUMNS": "200"})
    assert result.exit_code == 0, result.output
    return out, json.loads((out / "results.json").read_text()), result.output


def test_quick_transfer_writes_its_json_report_and_plot(quick):
    out, results, printed = quick
    budget = transfer.TRANSFER_BUDGETS["quick"]
    assert results["schema"] == transfer.SCHEMA and results["env"] == TARGET and results["embodiment"] == HELD_OUT
    cells = {(c["init"], c["demos"]) for c in results["curve"]}
    assert cells == {(i, n) for i in transfer.INITS for n in budget.demo_counts}
    for cell in results["curve"]:
        s = cell["success"]["train"]
        assert s["episodes"] == budget.eval_episodes * budget.seeds and 0 <= s["mean"] <= 1
        assert s["ci95"][0] <= s["pooled_rate"] <= s["ci95"][1]
    assert len(results["evaluations"]) == len(transfer.INITS) * len(budget.demo_counts) * budget.seeds
    # the pretraining ran once per seed for each pretrained init, shared by every N
    assert [(p["init"], p["stage"]) for p in results["pretraining"]] == [("pretrained", "t2a"), ("pretrained", "cpt"),
                                                                        ("cpt-only", "cpt")]
    steps = budget.steps
    assert [p["steps"] for p in results["pretraining"]] == [steps["t2a"], steps["cpt"], steps["t2a"] + steps["cpt"]]
    parents = {(c["init"], c["demos"]): c["init_from"] for c in results["cells"]}
    assert {parents[("pretrained", n)] for n in budget.demo_counts} == {"runs/pretrained/seed0/cpt"}
    assert {parents[("scratch", n)] for n in budget.demo_counts} == {None}
    assert all(c["steps"] == steps["sft"] for c in results["cells"])  # the same SFT steps for every init
    batches = {path.parent.name: yaml.safe_load(path.read_text())["batch_size"]
               for path in (out / "runs").rglob("config.yaml")}
    assert batches == {"t2a": budget.batch_size, "cpt": budget.batch_size, "sft": budget.stage_batch_size["sft"]}
    with Image.open(out / transfer.PLOT_FILE) as image:
        assert image.format == "PNG" and image.size[0] > 300
    report = (out / "report.md").read_text()
    assert "smoke test" in report and transfer.PLOT_FILE in report and "cpt-only" in report
    assert "smoke test" in printed and "results.json" in printed
    # its pretraining saw no data of the held-out robot; its CPT read each episode's first frame, its T2A all of them
    for stage in transfer.PRETRAIN_STAGES:
        transfer.check_held_out(str(out / "data" / f"pretrain-{stage}.yaml"), TARGET, out / "data")
    frames = {stage: [entry.get("episode_frames") for entry in
                      yaml.safe_load((out / "data" / f"pretrain-{stage}.yaml").read_text())["datasets"]]
              for stage in transfer.PRETRAIN_STAGES}
    assert frames == {"t2a": [None], "cpt": [[0, 1]]}
    # each pretraining chain is scored on its own env, on the same episodes for every init and seed
    scored = results["pretraining_evaluations"]
    assert [(e["init"], e["seed"], e["env"]) for e in scored] == [("pretrained", 0, "uvla/MobileNav-v0"),
                                                                   ("cpt-only", 0, "uvla/MobileNav-v0")]
    assert [e["run"] for e in scored] == ["runs/pretrained/seed0/cpt", "runs/cpt-only/seed0/cpt"]
    assert {tuple(e["episode_seeds"]) for e in scored} == {tuple(range(EVAL_SEED_BASE, EVAL_SEED_BASE + budget.eval_episodes))}
    assert [(r["init"], r["seed_rates"]) for r in results["pretraining_success"]] == \
        [(e["init"], [e["success_rate"]]) for e in scored]
    assert "own envs" in report


def test_every_init_and_demo_count_saw_the_same_evaluation_episodes(quick):
    _, results, _ = quick
    expected = list(range(EVAL_SEED_BASE, EVAL_SEED_BASE + transfer.TRANSFER_BUDGETS["quick"].eval_episodes))
    assert results["evaluation"]["episode_seeds"]["train"] == expected
    for evaluation in results["evaluations"]:
        assert evaluation["splits"]["train"]["episode_seeds"] == expected, (evaluation["init"], evaluation["demos"])
    # the held-out demos are nested (same first seed) and none of their rooms is an evaluation room
    first = transfer.TRANSFER_BUDGETS["quick"].demo_seed
    from unified_vla.data.collect import SEEDS_INFO_KEY

    for n in transfer.TRANSFER_BUDGETS["quick"].demo_counts:
        info = json.loads((quick[0] / "data" / f"mobilenavdiffdrive-n{n}" / "meta" / "info.json").read_text())
        assert info[SEEDS_INFO_KEY] == list(range(first, first + n))
        assert info["uvla_embodiment"] == HELD_OUT


def test_a_rerun_keeps_every_cell_and_another_budget_is_refused(quick):
    out, results, _ = quick
    marks = {p: p.read_text() for p in (out / "runs").rglob("sft.done.json")}
    result = runner.invoke(app, ["transfer", "--quick", "--num-envs", "1", "--out", str(out)], env={"COLUMNS": "200"})
    assert result.exit_code == 0, result.output
    assert "kept" in result.output and {p: p.read_text() for p in marks} == marks
    again = json.loads((out / "results.json").read_text())
    assert again["curve"] == results["curve"] and again["evaluations"] == results["evaluations"]
    refused = runner.invoke(app, ["transfer", "--quick", "--sft-steps", "3", "--num-envs", "1", "--out", str(out)])
    assert refused.exit_code == 2 and "steps" in refused.output


def test_bad_budgets_are_one_line_errors():
    budget = transfer.TRANSFER_BUDGETS["quick"]
    preset = get_preset("qwen-vla-tiny")
    for changed, field in ((transfer.with_options(budget, demo_counts=(4, 4)), "--demos"),
                           (transfer.with_options(budget, inits=("warm",)), "--inits"),
                           (transfer.with_options(budget, seeds=0), "--seeds"),
                           (transfer.with_options(budget, pretrain_envs=(TARGET,)), "pretrain_envs"),
                           (transfer.with_options(budget, pretrain_demos={"uvla/HighwayParking-v0": {}}), "pretrain_demos"),
                           (transfer.with_options(budget, min_lr_ratio={"cpt": 1.5}), "min_lr_ratio.cpt"),
                           (transfer.with_options(budget, lr={"rl": 1e-3}), "lr.rl"),
                           (transfer.with_options(budget, stage_batch_size={"cpt": 0}), "stage_batch_size.cpt"),
                           (transfer.with_options(budget, warmup_steps=-1), "warmup_steps"),
                           (transfer.with_options(budget, pretrain_demos={"uvla/MobileNav-v0": {"rooms": 3}}),
                            "pretrain_demos.uvla/MobileNav-v0"),
                           (transfer.with_options(budget, pretrain_demos={"uvla/MobileNav-v0": {"episodes": 0}}),
                            "pretrain_demos.uvla/MobileNav-v0.episodes"),
                           (transfer.with_options(budget, pretrain_vl={"scenes": "kitchen", "samples": 4, "share": 0.1}),
                            "pretrain_vl.scenes"),
                           (transfer.with_options(budget, pretrain_vl={"scenes": "mobile_nav", "samples": 4, "share": 1}),
                            "pretrain_vl.share"),
                           (transfer.with_options(budget, pretrain_vl={"scenes": "mobile_nav", "samples": 0, "share": 0.1}),
                            "pretrain_vl.samples")):
        with pytest.raises(ConfigError) as err:
            transfer.check_budget(changed, TARGET, preset)
        assert err.value.field == field
    with pytest.raises(ConfigError) as err:  # no T2A in the chain: pretrained would be cpt-only
        transfer.check_budget(budget, TARGET, get_preset("qwen-vla-tiny-no-t2a"))
    assert err.value.field == "--preset"
    transfer.check_budget(transfer.with_options(budget, inits=("scratch", "cpt-only")), TARGET,
                          get_preset("qwen-vla-tiny-no-t2a"))


def test_every_shipped_budget_validates_and_the_default_pretrains_on_make_results_mobilenav_demos():
    for budget in transfer.TRANSFER_BUDGETS.values():
        transfer.check_budget(budget, TARGET, get_preset("qwen-vla-tiny"))
    default = transfer.TRANSFER_BUDGETS["default"]
    assert default.pretrain_envs == ("uvla/MobileNav-v0",) and default.pretrain_start_frames
    assert default.pretrain_demos == {"uvla/MobileNav-v0": RESULTS_DEMOS["uvla/MobileNav-v0"]}
    assert default.pretrain_episodes == RESULTS_BUDGET.episodes["uvla/MobileNav-v0"]
    refused = runner.invoke(app, ["transfer", "--budget", "huge", "--out", "/tmp/never"])
    assert refused.exit_code == 2 and "--budget" in refused.output and "shipped-mixtures" in refused.output


def test_jobs_train_the_chains_side_by_side_to_the_one_process_result(quick, tmp_path):
    """--jobs 2: each (init, seed) chain in its own process, its output in its log; the numbers are the one-process
    ones (same cells, same per-episode outcomes)."""
    out, one_process, _ = quick
    side_by_side = tmp_path / "jobs"
    side_by_side.mkdir()
    shutil.copytree(out / "data", side_by_side / "data")  # the collected demos are kept, as in a resumed run
    result = runner.invoke(app, ["transfer", "--quick", "--num-envs", "1", "--jobs", "2", "--out", str(side_by_side)],
                           env={"COLUMNS": "200"})
    assert result.exit_code == 0, result.output
    results = json.loads((side_by_side / "results.json").read_text())
    assert [{k: e[k] for k in ("init", "demos", "seed", "splits")} for e in results["evaluations"]] == \
        [{k: e[k] for k in ("init", "demos", "seed", "splits")} for e in one_process["evaluations"]]
    assert [c["final_loss"] for c in results["cells"]] == pytest.approx([c["final_loss"] for c in one_process["cells"]])
    for init in transfer.INITS:
        log = (side_by_side / "logs" / f"{init}-seed0.log").read_text()
        assert log.count("eval uvla/MobileNavDiffDrive-v0") >= len(transfer.TRANSFER_BUDGETS["quick"].demo_counts)
    refused = runner.invoke(app, ["transfer", "--quick", "--jobs", "0", "--out", str(tmp_path / "none")])
    assert refused.exit_code == 2 and "--jobs" in refused.output and not (tmp_path / "none").exists()


def test_an_ablation_budget_pretrains_on_two_envs_with_vl_questions_and_scores_each(tmp_path):
    """The stage ablations' machinery at quick size: CPT over two robots' first frames (episodes per env) and a share
    of VL questions in groups, T2A on neither's VL; the pretraining checkpoint scored on both envs; an OUT made before
    a budget field existed (fingerprint without it) continues."""
    budget = transfer.with_options(
        transfer.TRANSFER_BUDGETS["quick"], name="quick-ablation", demo_counts=(2,), inits=("cpt-only",),
        pretrain_envs=("uvla/MobileNav-v0", "uvla/TabletopPickPlace-v0"),
        pretrain_demos={"uvla/TabletopPickPlace-v0": {"episodes": 1, "noise": 0.1}},
        pretrain_vl={"scenes": "mobile_nav", "samples": 4, "share": 0.25})
    results = transfer.run_transfer(budget, tmp_path, num_envs=1)
    cpt = yaml.safe_load((tmp_path / "data" / "pretrain-cpt.yaml").read_text())
    assert cpt["groups"] == {"actions": 0.75, "vision_language": 0.25}
    assert [(d["loss"], d["group"]) for d in cpt["datasets"]] == [("action", "actions"), ("action", "actions"),
                                                                  ("vl", "vision_language")]
    t2a = yaml.safe_load((tmp_path / "data" / "pretrain-t2a.yaml").read_text())
    assert "groups" not in t2a and [d["loss"] for d in t2a["datasets"]] == ["action", "action"]
    load_mixture(str(tmp_path / "data" / "pretrain-cpt.yaml"))  # a valid mixture
    info = json.loads((tmp_path / "data" / "pretrain" / "tabletoppickplace" / "meta" / "info.json").read_text())
    assert info["total_episodes"] == 1  # its own episode count, not pretrain_episodes (2)
    assert [(e["env"], e["episodes"]) for e in results["pretraining_evaluations"]] == \
        [("uvla/MobileNav-v0", budget.eval_episodes), ("uvla/TabletopPickPlace-v0", budget.eval_episodes)]
    assert "VL questions" in (tmp_path / "report.md").read_text()
    fingerprint = json.loads((tmp_path / transfer.FINGERPRINT_FILE).read_text())
    fingerprint.pop("warmup_steps")  # as written before the field existed: at its default, the same experiment
    (tmp_path / transfer.FINGERPRINT_FILE).write_text(json.dumps(fingerprint))
    again = transfer.run_transfer(budget, tmp_path, num_envs=1)
    assert again["pretraining_evaluations"] == results["pretraining_evaluations"]
