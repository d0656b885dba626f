"""The training stages end to end on tiny data: freeze rules, lineage, resume after SIGKILL, DDP, eval."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from safetensors.torch import load_file
from typer.testing import CliRunner

from unified_vla.cli.main import app
from unified_vla.training.stage_scripts import STAGES_DIR, load_stage_module
from unified_vla.errors import ConfigError
from unified_vla.training.checkpoint import list_checkpoints
from unified_vla.training.config import shipped_stage_config
from unified_vla.training.metrics import read_metrics
from unified_vla.training.run import FAULT_KILL_ENV

runner = CliRunner()
QUICK = {"batch_size": 4, "warmup_steps": 1, "log_every": 1, "save_every": 2, "num_workers": 0}


@pytest.fixture(scope="module")
def workspace(tmp_path_factory) -> Path:
    """Tiny datasets (two sim envs + VL) and a mixture naming them, in a fresh working directory."""
    from unified_vla.data.collect import collect
    from unified_vla.data.vl_data import generate_vl_dataset

    root = tmp_path_factory.mktemp("stages")
    collect("uvla/TabletopPickPlace-v0", 3, root / "data" / "tabletop")
    collect("uvla/MobileNav-v0", 3, root / "data" / "nav")
    generate_vl_dataset(root / "data" / "vl", samples=16)
    (root / "mix.yaml").write_text(
        "name: mix\ndescription: test mixture\nalpha: 0.43\ndatasets:\n"
        f"  - {{path: {root}/data/tabletop, weight: 1.0, loss: action, stages: [t2a, cpt, sft]}}\n"
        f"  - {{path: {root}/data/nav, weight: 1.0, loss: action, stages: [t2a, cpt, sft]}}\n"
        f"  - {{path: {root}/data/vl, weight: 0.5, loss: vl, stages: [cpt]}}\n"
    )
    return root


def _config(stage: str, workspace: Path, **changes):
    overrides = {**QUICK, "mixture": str(workspace / "mix.yaml"), **changes}
    if stage == "sft":
        overrides["branch"] = "multitask"
    return shipped_stage_config(stage, "qwen-vla-tiny", overrides)


def _run_with_spy(stage: str, config, out: Path, monkeypatch, init=None):
    """Run a stage in-process, keeping a handle on the model it builds and counting vision calls."""
    import unified_vla.models.modeling as modeling

    module = load_stage_module(stage)
    seen = {}
    real_build = modeling.build_model

    def spy(preset, **kwargs):
        model = real_build(preset, **kwargs)
        seen["model"] = model
        seen["initial"] = {k: v.detach().clone() for k, v in model.state_dict().items()}
        seen["vision_calls"] = 0

        def count(*_):
            seen["vision_calls"] += 1

        model.vlm.model.visual.register_forward_hook(count)
        return model

    monkeypatch.setattr(modeling, "build_model", spy)
    result = module.main(config, out, init=init)
    return result, seen


def _groups(model) -> dict[str, list[str]]:
    """Parameter names by trainable group: the VLM's vision tower, language model, LM head; the expert parts."""
    groups: dict[str, list[str]] = {}
    for name, _ in model.named_parameters():
        parts = name.split(".")
        key = ".".join(parts[:3]) if parts[0] == "vlm" else ".".join(parts[:2])
        groups.setdefault(key, []).append(name)
    return groups


def test_t2a_freezes_the_vlm_and_never_sees_an_image(workspace, tmp_path, monkeypatch):
    result, seen = _run_with_spy("t2a", _config("t2a", workspace, steps=3), tmp_path / "t2a", monkeypatch)
    model, initial = seen["model"], seen["initial"]
    assert seen["vision_calls"] == 0
    final = load_file(str(result.checkpoint / "model.safetensors"))
    vlm = [k for k in initial if k.startswith("vlm.")]
    expert = [k for k in initial if not k.startswith("vlm.")]
    assert vlm and expert
    # every weight is in the checkpoint (safetensors would store a tied tensor once: a key may be absent
    # only as an alias of a stored one; qwen-vla-tiny has none), so no VLM weight escapes the comparison
    current = model.state_dict()
    stored = {current[k].data_ptr() for k in final}
    absent = [k for k in initial if k not in final]
    assert all(current[k].data_ptr() in stored for k in absent), f"not saved and not tied: {absent}"
    assert all(torch.equal(final[k], initial[k]) for k in vlm if k in final), "every VLM parameter is bit-identical"
    assert all(not p.requires_grad for n, p in model.named_parameters() if n.startswith("vlm."))
    unchanged = [k for k in expert if torch.equal(final[k], initial[k])]
    # everything but the spatial readout trains; the readout reads visual tokens only (none in T2A)
    assert unchanged == [k for k in expert if ".readout_" in k], unchanged
    lineage = json.loads((result.checkpoint / "lineage.json").read_text())
    assert lineage["stage"] == "t2a" and lineage["parent"] is None
    assert set(lineage["normalization_stats"]) == {"tabletop", "nav"}


def test_cpt_trains_every_group_and_names_its_parent(workspace, tmp_path, monkeypatch):
    t2a = tmp_path / "t2a"
    runner.invoke(app, ["stage", "t2a", "--out", str(t2a), "--mixture", str(workspace / "mix.yaml"),
                        *[f"--set={k}={v}" for k, v in {**QUICK, "steps": 1}.items()]], catch_exceptions=False)
    result, seen = _run_with_spy("cpt", _config("cpt", workspace, steps=3), tmp_path / "cpt", monkeypatch, init=str(t2a))
    assert seen["vision_calls"] > 0
    final = load_file(str(result.checkpoint / "model.safetensors"))
    initial = load_file(str(list_checkpoints(t2a)[-1] / "model.safetensors"))  # CPT starts from the T2A weights
    unchanged = [group for group, names in _groups(seen["model"]).items()
                 if all(torch.equal(final[n], initial[n]) for n in names if n in final)]
    assert unchanged == [], f"groups that did not train in CPT: {unchanged}"
    lineage = json.loads((result.checkpoint / "lineage.json").read_text())
    assert lineage["parent"]["stage"] == "t2a" and len(lineage["parent"]["sha256"]) == 64
    assert lineage["git_commit"] is None or len(lineage["git_commit"]) == 40
    metrics = read_metrics(tmp_path / "cpt")
    assert "loss_vl" in metrics[-1] and "loss_act" in metrics[-1]


def test_init_from_the_wrong_stage_or_preset_is_refused(workspace, tmp_path):
    t2a = tmp_path / "t2a"
    args = [f"--set={k}={v}" for k, v in {**QUICK, "steps": 1}.items()]
    result = runner.invoke(app, ["stage", "t2a", "--out", str(t2a), "--mixture", str(workspace / "mix.yaml"), *args])
    assert result.exit_code == 0, result.output
    # a checkpoint that claims to come from SFT
    fake_sft = tmp_path / "sft_like"
    shutil.copytree(t2a, fake_sft)
    lineage_path = list_checkpoints(fake_sft)[-1] / "lineage.json"
    lineage = json.loads(lineage_path.read_text())
    lineage["stage"] = "sft"
    lineage_path.write_text(json.dumps(lineage))
    result = runner.invoke(app, ["stage", "cpt", "--out", str(tmp_path / "cpt"), "--init", str(fake_sft),
                                 "--mixture", str(workspace / "mix.yaml"), *args])
    assert result.exit_code == 2 and "'sft' checkpoint" in result.stderr and "t2a" in result.stderr
    result = runner.invoke(app, ["stage", "sft", "--branch", "multitask", "--preset", "pi0-tiny",
                                 "--out", str(tmp_path / "sft"), "--init", str(t2a), "--mixture", str(workspace / "mix.yaml"), *args])
    assert result.exit_code == 2 and "qwen-vla-tiny" in result.stderr and "pi0-tiny" in result.stderr
    result = runner.invoke(app, ["stage", "t2a", "--out", str(tmp_path / "again"), "--init", str(t2a),
                                 "--mixture", str(workspace / "mix.yaml"), *args])
    assert result.exit_code == 2 and "starts from scratch" in result.stderr
    assert not (tmp_path / "cpt" / "checkpoints").exists() and not (tmp_path / "sft" / "checkpoints").exists()
    # an existing run is never overwritten
    result = runner.invoke(app, ["stage", "t2a", "--out", str(t2a), "--mixture", str(workspace / "mix.yaml"), *args])
    assert result.exit_code == 2 and "--resume" in result.stderr


def _script(stage: str, out: Path, workspace: Path, *extra: str, env: dict | None = None) -> subprocess.CompletedProcess:
    sets = [f"--set={k}={v}" for k, v in {**QUICK, "steps": 4}.items()]
    return subprocess.run(
        [sys.executable, str(STAGES_DIR / f"{stage}.py"), "--out", str(out), "--mixture", str(workspace / "mix.yaml"),
         *sets, *extra],
        cwd=workspace, env={**os.environ, **(env or {})}, capture_output=True, text=True, timeout=600,
    )


def test_resume_after_sigkill_is_bit_identical(workspace, tmp_path):
    straight = _script("t2a", tmp_path / "straight", workspace)
    assert straight.returncode == 0, straight.stderr[-2000:]
    killed = _script("t2a", tmp_path / "killed", workspace, env={FAULT_KILL_ENV: "2"})
    assert killed.returncode == -9, "the fault hook SIGKILLs the process after step 2's checkpoint"
    assert [p.name for p in list_checkpoints(tmp_path / "killed")] == ["step_00000002"]
    resumed = _script("t2a", tmp_path / "killed", workspace, "--resume")
    assert resumed.returncode == 0, resumed.stderr[-2000:]
    a = list_checkpoints(tmp_path / "straight")[-1]
    b = list_checkpoints(tmp_path / "killed")[-1]
    assert a.name == b.name == "step_00000004"
    weights_a, weights_b = load_file(str(a / "model.safetensors")), load_file(str(b / "model.safetensors"))
    assert weights_a.keys() == weights_b.keys()
    assert all(torch.equal(weights_a[k], weights_b[k]) for k in weights_a)
    state_a = torch.load(a / "training_state.pt", weights_only=True)["optimizer"]["state"]
    state_b = torch.load(b / "training_state.pt", weights_only=True)["optimizer"]["state"]
    assert state_a.keys() == state_b.keys()
    for key in state_a:
        assert all(torch.equal(state_a[key][k], state_b[key][k]) for k in ("exp_avg", "exp_avg_sq", "step"))
    losses_a = [m["loss"] for m in read_metrics(tmp_path / "straight")]
    losses_b = {m["step"]: m["loss"] for m in read_metrics(tmp_path / "killed")}
    assert [losses_b[s] for s in (1, 2, 3, 4)] == losses_a


def test_ddp_two_processes_match_one_process(workspace, tmp_path):
    single = _script("t2a", tmp_path / "one", workspace, "--set=steps=3", "--set=batch_size=4")
    assert single.returncode == 0, single.stderr[-2000:]
    _two_processes_match(workspace, tmp_path, "t2a", workspace / "mix.yaml", {**QUICK, "steps": 3, "batch_size": 2})


def _two_processes_match(workspace, tmp_path, stage, mixture, sets) -> None:
    """Run ``stage`` on 2 processes (torchrun) into tmp_path/two and check its 3 losses equal tmp_path/one's."""
    double = subprocess.run(
        [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node=2",
         str(STAGES_DIR / f"{stage}.py"), "--out", str(tmp_path / "two"), "--mixture", str(mixture),
         *[f"--set={k}={v}" for k, v in sets.items()]],
        cwd=workspace, capture_output=True, text=True, timeout=600,
    )
    assert double.returncode == 0, double.stderr[-3000:]
    one = [m["loss"] for m in read_metrics(tmp_path / "one")]
    two = [m["loss"] for m in read_metrics(tmp_path / "two")]
    assert len(one) == len(two) == 3
    assert all(abs(a - b) <= 1e-5 for a, b in zip(one, two)), (one, two)


def test_ddp_cpt_on_action_data_alone_matches_one_process(workspace, tmp_path):
    """CPT trains the whole model, so a batch with no VL sample leaves the language head without a gradient: DDP
    must allow it (it stopped at step 2 before: "Expected to have finished reduction in the prior iteration"), and two
    processes at batch 2 give one process's losses at batch 4, as for T2A."""
    mixture = tmp_path / "actions.yaml"
    mixture.write_text("name: actions\ndescription: action data alone\ndatasets:\n"
                       f"  - {{path: {workspace}/data/nav, weight: 1.0, loss: action, stages: [cpt]}}\n")
    sets = {**QUICK, "steps": 3}
    single = subprocess.run(
        [sys.executable, str(STAGES_DIR / "cpt.py"), "--out", str(tmp_path / "one"), "--mixture", str(mixture),
         *[f"--set={k}={v}" for k, v in sets.items()]], cwd=workspace, capture_output=True, text=True, timeout=600)
    assert single.returncode == 0, single.stderr[-2000:]
    _two_processes_match(workspace, tmp_path, "cpt", mixture, {**sets, "batch_size": 2})


def test_eval_reports_success_with_an_interval(workspace, tmp_path):
    load_stage_module("t2a").main(_config("t2a", workspace, steps=1), tmp_path / "t2a")
    out = tmp_path / "eval.json"
    cli = runner.invoke(app, ["eval", str(tmp_path / "t2a"), "--env", "uvla/MobileNav-v0", "--episodes", "2",
                              "--out", str(out), "--rerun", str(tmp_path / "eval.rrd")], env={"COLUMNS": "200"})
    assert cli.exit_code == 0, cli.output
    summary = json.loads(out.read_text())
    assert summary["episodes"] == 2 and len(summary["records"]) == 2
    assert summary["dataset"] == "nav" and summary["stage"] == "t2a"
    low, high = summary["ci95"]
    assert 0.0 <= low <= summary["success_rate"] <= high <= 1.0
    assert [r["seed"] for r in summary["records"]] == [1_000_000, 1_000_001]
    for record in summary["records"]:  # the env's end-of-episode diagnostics say how an episode ended
        assert record["distance"] >= 0.0 and record["goal"].split()[1] in ("door", "pillar", "crate")
        assert record["success"] == (record["distance"] < 0.6)
    assert (tmp_path / "eval.rrd").stat().st_size > 0
    assert "all" in cli.stdout


def test_eval_is_reproducible_and_leaves_the_callers_rng_alone(workspace, tmp_path):
    """The flow noise is seeded from the episode seeds: a re-evaluation prints the same numbers, whatever ran before."""
    import torch

    from unified_vla.evaluation.runner import evaluate
    from unified_vla.policy import load_policy

    load_stage_module("t2a").main(_config("t2a", workspace, steps=1), tmp_path / "t2a")
    policy, _, _ = load_policy(tmp_path / "t2a")
    runs = []
    for disturbance in (0, 1):
        torch.manual_seed(disturbance)  # a caller whose global generator is somewhere else each time
        before = torch.get_rng_state()
        summary = evaluate(policy, "uvla/MobileNav-v0", 2, dataset="nav", progress=False)
        assert torch.equal(torch.get_rng_state(), before)
        runs.append([(r["success"], r["distance"], r["decisions"]) for r in summary["records"]])
    assert runs[0] == runs[1]


def test_teleop_branch_needs_one_embodiment(workspace, tmp_path):
    config = _config("sft", workspace, steps=1).with_overrides({"branch": "teleop"}, source="test")
    with pytest.raises(ConfigError, match="exactly one embodiment"):
        load_stage_module("sft").main(config, tmp_path / "sft")


def test_a_checkpoint_of_another_model_layout_is_refused(workspace, tmp_path):
    """Old token-stream / positional layouts would load and silently compute something else."""
    load_stage_module("t2a").main(_config("t2a", workspace, steps=1), tmp_path / "t2a")
    from unified_vla.models.processing import MODEL_LAYOUT
    from unified_vla.training.lineage import Lineage

    lineage_path = list_checkpoints(tmp_path / "t2a")[-1] / "lineage.json"
    lineage = json.loads(lineage_path.read_text())
    assert lineage["model_layout"] == MODEL_LAYOUT
    del lineage["model_layout"]  # as written before the field existed
    lineage_path.write_text(json.dumps(lineage))
    assert Lineage.from_file(lineage_path).model_layout == 1
    result = runner.invoke(app, ["eval", str(tmp_path / "t2a"), "--env", "uvla/MobileNav-v0", "--episodes", "1"])
    assert result.exit_code == 2 and "model layout 1" in result.stderr and f"layout {MODEL_LAYOUT}" in result.stderr
    args = [f"--set={k}={v}" for k, v in {**QUICK, "steps": 1}.items()]
    result = runner.invoke(app, ["stage", "cpt", "--out", str(tmp_path / "cpt"), "--init", str(tmp_path / "t2a"),
                                 "--mixture", str(workspace / "mix.yaml"), *args])
    assert result.exit_code == 2 and "model layout 1" in result.stderr
    assert not (tmp_path / "cpt" / "checkpoints").exists()


def _weights(run: Path, index: int = -1) -> dict:
    return load_file(str(list_checkpoints(run)[index] / "model.safetensors"))


def test_grad_accum_and_bf16_in_the_real_loop(workspace, tmp_path):
    """grad_accum = 2 at batch 2 is batch 4 (the same draws, mean of the two halves' losses), up to
    float rounding; a batch of 2 without accumulation is another run; bf16 autocast is really on."""
    module = load_stage_module("t2a")
    module.main(_config("t2a", workspace, steps=2, batch_size=4), tmp_path / "one")
    module.main(_config("t2a", workspace, steps=2, batch_size=2, grad_accum=2), tmp_path / "accum")
    module.main(_config("t2a", workspace, steps=2, batch_size=2), tmp_path / "half")
    module.main(_config("t2a", workspace, steps=2, batch_size=4, bf16=True), tmp_path / "bf16")
    one, accum, half, bf16 = (_weights(tmp_path / n) for n in ("one", "accum", "half", "bf16"))
    assert one.keys() == accum.keys() and len(one) > 10
    for key in one:
        torch.testing.assert_close(accum[key], one[key], rtol=1e-4, atol=1e-6, msg=key)
    assert any(not torch.allclose(half[k], one[k], atol=1e-5) for k in one)  # the test can fail
    losses = {n: [m["loss"] for m in read_metrics(tmp_path / n)] for n in ("one", "accum", "bf16")}
    assert all(abs(a - b) <= 1e-5 for a, b in zip(losses["one"], losses["accum"], strict=True)), losses
    # bf16: the same run within bf16 rounding, but not bit for bit the fp32 one; weights stay fp32
    assert losses["bf16"] != losses["one"] and abs(losses["bf16"][0] - losses["one"][0]) < 0.05 * losses["one"][0]
    assert all(v.dtype == torch.float32 for v in bf16.values())


def test_ema_in_the_loop_follows_its_formula_and_is_what_eval_loads(workspace, tmp_path, monkeypatch):
    """decay 0.5 over two steps: ema = 0.25 w0 + 0.25 w1 + 0.5 w2 (w_i the weights after step i);
    ``load_policy`` evaluates those averaged weights, not the last ones."""
    from unified_vla.policy import load_policy

    config = _config("t2a", workspace, steps=2, save_every=1, keep_last=3, ema_decay=0.5)
    result, seen = _run_with_spy("t2a", config, tmp_path / "ema", monkeypatch)
    w0, w1, w2 = seen["initial"], _weights(tmp_path / "ema", 0), _weights(tmp_path / "ema", 1)
    ema = load_file(str(result.checkpoint / "ema.safetensors"))
    trainable = [n for n, p in seen["model"].named_parameters() if p.requires_grad]
    assert sorted(ema) == sorted(trainable) and trainable
    moved = 0
    for name in trainable:
        expected = 0.25 * w0[name].float() + 0.25 * w1[name].float() + 0.5 * w2[name].float()
        torch.testing.assert_close(ema[name], expected, rtol=1e-5, atol=1e-6, msg=name)
        moved += not torch.allclose(ema[name], w2[name], atol=1e-6)
    assert moved > 0  # the average is not the last weights
    policy, _, _ = load_policy(tmp_path / "ema")
    params = dict(policy.model.named_parameters())
    for name in trainable:
        assert torch.equal(params[name].detach(), ema[name].to(params[name].dtype)), name
    plain, _, _ = load_policy(tmp_path / "ema", use_ema=False)
    assert all(torch.equal(dict(plain.model.named_parameters())[n].detach(), w2[n]) for n in trainable)


def test_nproc_refuses_a_mixture_that_does_not_validate_before_torchrun_starts(tmp_path, monkeypatch):
    """A mixture whose name is not its file's stem (seen: ``name: tt_start`` in start.yaml) was reported once per
    process, under torchrun's ChildFailedError traceback; now in one line before any process starts."""
    from unified_vla.cli import stage as stage_cli

    launched = []
    monkeypatch.setattr(stage_cli, "_launch_torchrun", lambda *args: launched.append(args))
    mixture = tmp_path / "start.yaml"
    mixture.write_text("name: tt_start\ndescription: d\ndatasets:\n  - {path: data, weight: 1.0, loss: action, stages: [cpt]}\n")
    result = runner.invoke(app, ["stage", "cpt", "--nproc", "2", "--mixture", str(mixture), "--out", str(tmp_path / "run")])
    assert result.exit_code == 2 and not launched
    assert "'name'" in result.stderr and "tt_start" in result.stderr and result.stderr.count("error:") == 1
    assert not (tmp_path / "run").exists()
