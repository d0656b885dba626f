"""Fault injection (issue 19): diverging runs, hostile YAML, interrupted and concurrent runs, damaged files.

Each test reproduces one finding of the issue: it failed before the fix and passes after. The cases
that train the real tiny model share one small checkpoint (``tiny_run``); the long ones are marked slow.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest
import torch
from typer.testing import CliRunner
from toy_training import ToyBatches, ToyModel

from unified_vla.errors import ConfigError, TrainingDiverged
from unified_vla.training.checkpoint import CheckpointManager, list_checkpoints, weights_finite
from unified_vla.training.config import validate_stage_config
from unified_vla.training.distributed import DistContext
from unified_vla.training.lineage import Lineage

ROOT = Path(__file__).resolve().parents[1]
runner = CliRunner()


def _one_error_line(result) -> str:
    """The CLI's error: exactly one line on stderr, no traceback."""
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert len(lines) == 1, result.stderr
    assert "Traceback" not in result.output and lines[0].startswith("error:"), result.stderr
    return lines[0]


# ---- toy training: train_supervised on a model and loader small enough to run in milliseconds ----------------


def _toy_lineage() -> Lineage:
    return Lineage(stage="t2a", preset="qwen-vla-tiny", family="qwen-vla", size="tiny", step=0, parent=None,
                   config={}, mixture=None, normalization_stats={})


def _toy_config(**changes):
    data = {"stage": "t2a", "preset": "qwen-vla-tiny", "mixture": "unused.yaml", "steps": 10, "batch_size": 4,
            "lr": 1e-2, "log_every": 1, "save_every": 2, "keep_last": 2, **changes}
    return validate_stage_config(data, source="test")


def _toy_train(run_dir: Path, batches: ToyBatches, **changes):
    from unified_vla.training.run import train_supervised

    model = ToyModel()
    run_dir.mkdir(parents=True, exist_ok=True)
    return train_supervised(stage="t2a", config=_toy_config(**changes), run_dir=run_dir, model=model, wrapped=model,
                            batches=batches, to_model_batch=lambda b: b, lineage=_toy_lineage(), ctx=DistContext(),
                            resume=False, progress=False)


def test_a_non_finite_loss_stops_the_run_naming_step_and_datasets_and_keeps_the_finite_checkpoints(tmp_path):
    """Finding 1: a NaN loss used to train on to step 10 and prune the good checkpoints (exit 0, loss nan)."""
    with pytest.raises(TrainingDiverged) as err:
        _toy_train(tmp_path, ToyBatches(poison_at=6))  # the 7th step's batch
    message = str(err.value)
    assert "\n" not in message and err.value.field == "loss" and math.isnan(err.value.value)
    assert "step 7" in message and "bad_nav" in message and "arm" in message
    kept = list_checkpoints(tmp_path)
    assert [p.name for p in kept] == ["step_00000004", "step_00000006"]
    assert all(weights_finite(p) for p in kept) and str(kept[-1]) in message
    rows = [json.loads(line) for line in (tmp_path / "metrics.jsonl").read_text().splitlines()]
    assert rows[-1]["step"] == 7 and rows[-1]["diverged"] is True


def test_an_exploding_loss_stops_the_run_unless_the_factor_is_off(tmp_path):
    with pytest.raises(TrainingDiverged) as err:
        _toy_train(tmp_path / "a", ToyBatches(poison_at=6, kind="huge"))
    assert "divergence_factor" in str(err.value) and "step 7" in str(err.value)
    result = _toy_train(tmp_path / "b", ToyBatches(poison_at=6, kind="huge"), divergence_factor=None)
    assert result.step == 10 and math.isfinite(result.final_loss)
    with pytest.raises(ConfigError) as err:
        _toy_config(divergence_factor=0.5)
    assert err.value.field == "divergence_factor"


def test_a_non_finite_checkpoint_is_never_written_and_pruning_keeps_the_last_finite_one(tmp_path):
    from safetensors.torch import save_model

    from unified_vla.training.optim import build_optimizer, build_scheduler

    model = ToyModel()
    optimizer = build_optimizer(model, lr=1e-3)
    scheduler = build_scheduler(optimizer, 0, 10)
    manager = CheckpointManager(tmp_path, keep_last=2)
    good = manager.save(1, model, optimizer, scheduler, _toy_lineage())
    with torch.no_grad():
        model.net.weight[0, 0] = float("nan")
    with pytest.raises(TrainingDiverged) as err:
        manager.save(2, model, optimizer, scheduler, _toy_lineage())
    assert "model:net.weight" in str(err.value) and str(good) in str(err.value)
    assert [p.name for p in manager.complete()] == ["step_00000001"] and not list(manager.folder.glob(".tmp-*"))
    # checkpoints written without the check (older versions) may hold NaN: pruning spares the last finite one
    for step in (2, 3):
        bad = manager.folder / f"step_{step:08d}"
        bad.mkdir()
        for name in ("training_state.pt", "lineage.json"):
            (bad / name).write_bytes((good / name).read_bytes())
        (bad / "trainer_state.json").write_text(json.dumps({"step": step}))
        save_model(model, str(bad / "model.safetensors"))
    assert not weights_finite(manager.folder / "step_00000003") and weights_finite(good)
    manager._prune()
    assert [p.name for p in manager.complete()] == ["step_00000001", "step_00000002", "step_00000003"]
    assert manager.latest_finite() == good


# ---- the real tiny model on two small fake datasets -------------------------------------------------------------


@pytest.fixture(scope="module")
def workspace(tmp_path_factory) -> Path:
    from unified_vla.data.fake import write_fake_dataset

    root = tmp_path_factory.mktemp("faults")
    write_fake_dataset(root / "arm", "widowx", [6, 7], image_size=8)
    write_fake_dataset(root / "nav", "ground_robot", [8], image_size=8)
    (root / "mix.yaml").write_text(textwrap.dedent(f"""\
        name: mix
        datasets:
          - {{path: {root}/arm, weight: 1, stages: [t2a, cpt, sft]}}
          - {{path: {root}/nav, weight: 1, stages: [t2a, cpt, sft]}}
        """))
    return root


QUICK = {"batch_size": 4, "warmup_steps": 0, "log_every": 1, "save_every": 2, "num_workers": 0, "threads": 1}


def _stage(stage: str, out: Path, workspace: Path, *extra: str, **sets):
    args = [f"--set={k}={v}" for k, v in {**QUICK, "steps": 2, **sets}.items()]
    from unified_vla.cli.main import app

    return runner.invoke(app, ["stage", stage, "--out", str(out), "--mixture", str(workspace / "mix.yaml"),
                               *args, *extra])


@pytest.fixture(scope="module")
def tiny_run(workspace, tmp_path_factory) -> Path:
    """A 4-step T2A run of qwen-vla-tiny (checkpoints at steps 2 and 4)."""
    out = tmp_path_factory.mktemp("tiny") / "t2a"
    result = _stage("t2a", out, workspace, steps=4)
    assert result.exit_code == 0, result.output
    return out


def test_the_loader_names_the_datasets_of_the_batch_it_yielded(workspace):
    from unified_vla.data.loader import MixtureLoader, open_mixture

    opened = open_mixture(workspace / "mix.yaml", with_images=False)
    for rank in (0, 1):
        loader = MixtureLoader(opened, batch_size=3, seed=2, rank=rank, world_size=2)
        stream = loader.stream()
        for _ in range(6):
            batch = next(stream)
            assert batch["dataset"] == loader.datasets_of(loader.position)
    assert {"arm", "nav"} <= set(MixtureLoader(opened, batch_size=3).datasets_of(30))


@pytest.mark.slow
def test_a_diverging_stage_exits_non_zero_with_one_line(workspace, tmp_path):
    """Finding 1 end to end: the issue's `--set lr=1.0 --set grad_clip=1e30` run (it exited 0 with loss nan)."""
    result = _stage("t2a", tmp_path / "run", workspace, steps=40, lr=1.0, grad_clip=1e30, keep_last=1)
    line = _one_error_line(result)
    assert result.exit_code == 3, result.output
    assert "t2a: field 'loss'" in line or "field 'grad_norm'" in line, line
    assert "arm" in line or "nav" in line
    kept = list_checkpoints(tmp_path / "run")
    assert kept and all(weights_finite(p) for p in kept)


def _copy_run(run: Path, dest: Path) -> Path:
    import shutil

    shutil.copytree(run, dest)
    return dest


def test_eval_refuses_non_finite_weights_with_one_line(tiny_run, tmp_path):
    """Finding 1: `uvla eval` of a diverged checkpoint reported 0% success without a word."""
    from safetensors.torch import load_file, save_file

    from unified_vla.cli.main import app

    run = _copy_run(tiny_run, tmp_path / "run")
    weights_path = list_checkpoints(run)[-1] / "model.safetensors"
    weights = load_file(str(weights_path))
    name = next(k for k in weights if not k.startswith("vlm."))  # an expert tensor
    weights[name][...] = float("nan")
    save_file(weights, str(weights_path))
    result = runner.invoke(app, ["eval", str(run), "--env", "uvla/MobileNav-v0", "--episodes", "1"])
    line = _one_error_line(result)
    assert result.exit_code == 2 and "NaN/inf" in line and "earlier" in line


class _NaNPolicy:
    """A policy whose chunks are NaN (what NaN normalisation stats produce)."""

    def __init__(self, chunk: int, channels: int) -> None:
        from types import SimpleNamespace

        self.processor = SimpleNamespace(chunk_steps=lambda body: chunk)
        self.shape = (chunk, channels)

    def predict_batch(self, observations):
        return [np.full(self.shape, np.nan, np.float32) for _ in observations]


def test_nan_actions_are_never_sent_to_the_env(monkeypatch):
    """Finding 7: NaN actions went to the simulator and were counted as ordinary failures."""
    from unified_vla.embodiment import load_embodiment
    from unified_vla.envs.registration import suite_spec
    from unified_vla.evaluation import runner as eval_runner

    spec = suite_spec("uvla/MobileNav-v0")
    body = load_embodiment(spec.embodiment)
    sent = []
    import unified_vla.envs.vector as vector  # evaluate imports make_vector_env from here when it runs

    make = vector.make_vector_env

    def spying_make(*args, **kwargs):
        envs = make(*args, **kwargs)
        step = envs.step

        def spy(actions):
            sent.append(np.asarray(actions).copy())
            return step(actions)

        envs.step = spy
        return envs

    monkeypatch.setattr(vector, "make_vector_env", spying_make)
    with pytest.raises(ConfigError) as err:
        eval_runner.evaluate(_NaNPolicy(8, body.num_action_channels), "uvla/MobileNav-v0", 2, dataset="nav",
                             progress=False)
    assert err.value.field == "policy actions" and "not sent" in str(err.value) and "\n" not in str(err.value)
    assert sent == []


def test_eval_refuses_nan_normalisation_stats_naming_the_dataset(tiny_run, tmp_path):
    """Finding 7: NaN stats in a lineage gave NaN actions sent to MuJoCo, counted as failures."""
    from unified_vla.cli.main import app

    run = _copy_run(tiny_run, tmp_path / "run")
    lineage_path = list_checkpoints(run)[-1] / "lineage.json"
    lineage = json.loads(lineage_path.read_text())
    lineage["normalization_stats"]["nav"]["action"]["q99"][0] = float("nan")
    lineage_path.write_text(json.dumps(lineage))
    result = runner.invoke(app, ["eval", str(run), "--env", "uvla/MobileNav-v0", "--episodes", "1"])
    line = _one_error_line(result)
    assert result.exit_code == 2 and "nav" in line and "NaN" in line


# ---- finding 3: a YAML alias bomb; finding 8: non-UTF-8 YAML ----------------------------------------------------


def _billion_laughs(levels: int = 9) -> str:
    lines = ['  l0: &l0 ["lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol"]']
    for i in range(1, levels):
        lines.append(f"  l{i}: &l{i} [{', '.join([f'*l{i - 1}'] * 9)}]")
    return "bomb:\n" + "\n".join(lines) + "\n"


def _bomb_files(tmp_path: Path) -> dict[str, Path]:
    from unified_vla.training.config import shipped_config_files

    stage = tmp_path / "cpt.yaml"
    stage.write_text(shipped_config_files("cpt", "qwen-vla-tiny")[0].read_text() + _billion_laughs())
    prompt = tmp_path / "widowx.yaml"
    prompt.write_text((ROOT / "prompts" / "widowx.yaml").read_text() + _billion_laughs())
    mixture = tmp_path / "bombmix.yaml"
    mixture.write_text("name: bombmix\ndatasets:\n  - {path: x, weight: 1, stages: [cpt]}\n" + _billion_laughs())
    return {"stage": stage, "prompt": prompt, "mixture": mixture}


_LOAD_BOMB = """
import resource, sys, time
resource.setrlimit(resource.RLIMIT_AS, (3 << 30, 3 << 30))  # a hang must not take the machine's memory with it
kind, path = sys.argv[1], sys.argv[2]
from unified_vla.errors import ConfigError
if kind == "stage":
    from unified_vla.training.config import load_stage_config as load
elif kind == "prompt":
    from unified_vla.embodiment import load_embodiment_file as load
else:
    from unified_vla.data.mixture import load_mixture as load
start = time.perf_counter()
try:
    load(path)
except ConfigError as err:
    print(f"{time.perf_counter() - start:.3f}")
    print(err)
"""


@pytest.mark.parametrize("kind", ["stage", "prompt", "mixture"])
def test_a_yaml_alias_bomb_fails_fast_with_one_line(tmp_path, kind):
    """Finding 3: the error formatter repr()-ed the whole expanded value (9^9 strings) and hung."""
    path = _bomb_files(tmp_path)[kind]
    try:
        done = subprocess.run([sys.executable, "-c", _LOAD_BOMB, kind, str(path)], capture_output=True, text=True,
                              timeout=60, cwd=tmp_path)
    except subprocess.TimeoutExpired:
        pytest.fail(f"loading the {kind} file hung")
    lines = done.stdout.strip().splitlines()
    assert done.returncode == 0 and len(lines) == 2, done.stdout + done.stderr[-2000:]
    assert float(lines[0]) < 2.0
    assert str(path) in lines[1] and "alias bomb" in lines[1]


def test_short_repr_of_a_huge_shared_value_is_bounded():
    from unified_vla.errors import _short_repr

    value: list = ["lol"] * 10
    for _ in range(12):  # 10^13 leaves when expanded
        value = [value] * 10
    start = time.perf_counter()
    text = _short_repr(value)
    assert time.perf_counter() - start < 0.1 and len(text) == 120 and text.endswith("...")
    recursive: list = [1]
    recursive.append(recursive)
    assert _short_repr(recursive) == repr(recursive)
    for plain in ({"a": [1, (2,)], "b": {3}}, "it's", 1.5, None, (), frozenset()):
        assert _short_repr(plain) == repr(plain)
    error = ConfigError("bomb", value, "unknown field")
    assert len(str(error)) < 200


def test_a_non_utf8_yaml_is_one_line_naming_the_file(tmp_path):
    """Finding 8: one stray binary file in ./prompts gave a UnicodeDecodeError traceback."""
    from unified_vla.embodiment import load_embodiment_file

    path = tmp_path / "stray.yaml"
    path.write_bytes(b"name: stray\n\xff\xfe\x00binary")
    with pytest.raises(ConfigError) as err:
        load_embodiment_file(path)
    assert str(path) in str(err.value) and "UTF-8" in str(err.value) and "offset 12" in str(err.value)


# ---- finding 4: a run killed before its first checkpoint ---------------------------------------------------------


def test_a_start_that_died_before_its_first_checkpoint_is_reused_and_resume_says_what_to_do(tmp_path):
    """Finding 4: `--resume` said "no complete checkpoint" and a fresh start "already holds a run"."""
    from unified_vla.training.run import ABORTED_DIR, prepare_run_dir

    run = tmp_path / "run"
    config = _toy_config(save_every=100)
    prepare_run_dir(run, config, False, DistContext())
    with pytest.raises(TrainingDiverged):  # the start dies at step 1, before any checkpoint
        _toy_train(run, ToyBatches(poison_at=0), save_every=100)
    first_metrics = (run / "metrics.jsonl").read_text()
    assert first_metrics and not list_checkpoints(run)
    with pytest.raises(ConfigError) as err:
        prepare_run_dir(run, config, True, DistContext())
    assert "without --resume" in str(err.value) and "\n" not in str(err.value)
    prepare_run_dir(run, config, False, DistContext())  # a fresh start reuses the folder
    aside = list((run / ABORTED_DIR).iterdir())
    assert len(aside) == 1 and (aside[0] / "metrics.jsonl").read_text() == first_metrics
    assert (aside[0] / "config.yaml").exists() and (aside[0] / "tb").is_dir()
    assert (run / "config.yaml").exists() and not (run / "metrics.jsonl").exists() and not (run / "tb").exists()
    result = _toy_train(run, ToyBatches(), steps=2, save_every=100)
    assert [p.name for p in list_checkpoints(run)] == ["step_00000002"] and result.step == 2
    with pytest.raises(ConfigError, match="already holds a run"):
        prepare_run_dir(run, config, False, DistContext())


def _start_stage(out: Path, workspace: Path, *extra: str, **sets) -> subprocess.Popen:
    args = [f"--set={k}={v}" for k, v in {**QUICK, **sets}.items()]
    return subprocess.Popen([sys.executable, str(ROOT / "stages" / "t2a.py"), "--out", str(out),
                             "--mixture", str(workspace / "mix.yaml"), *args, *extra],
                            cwd=workspace, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _wait_for(predicate, timeout: float = 300.0) -> None:
    deadline = time.monotonic() + timeout
    while not predicate():
        assert time.monotonic() < deadline, "timed out"
        time.sleep(0.2)


@pytest.mark.slow
def test_sigkill_before_the_first_checkpoint_then_start_again(workspace, tmp_path):
    import signal

    out = tmp_path / "run"
    process = _start_stage(out, workspace, steps=500, save_every=400)
    try:
        _wait_for(lambda: (out / "metrics.jsonl").exists() and (out / "metrics.jsonl").read_text().count("\n") >= 2)
    finally:
        process.send_signal(signal.SIGKILL)
        process.communicate()
    assert not list_checkpoints(out)
    resumed = _stage("t2a", out, workspace, "--resume", steps=500, save_every=400)
    assert resumed.exit_code == 2 and "without --resume" in _one_error_line(resumed)
    again = _stage("t2a", out, workspace)
    assert again.exit_code == 0, again.output
    assert [p.name for p in list_checkpoints(out)] == ["step_00000002"]
    assert len(list((out / "aborted_starts").glob("*/metrics.jsonl"))) == 1


# ---- finding 5: two writers on one run folder ---------------------------------------------------------------------

_HOLD_LOCK = """
import sys, time
sys.path.insert(0, sys.argv[2])
from test_faults import _toy_config
from unified_vla.training.distributed import DistContext
from unified_vla.training.run import prepare_run_dir
prepare_run_dir(sys.argv[1], _toy_config(), False, DistContext())
print("locked", flush=True)
time.sleep(120)
"""


def test_a_second_writer_on_one_run_folder_is_refused_naming_the_holder(tmp_path):
    """Finding 5: two processes on one --out both trained and deleted each other's checkpoints in progress."""
    import socket

    from unified_vla.training.run import LOCK_FILE, lock_run_dir, prepare_run_dir, release_run_dir

    run = tmp_path / "run"
    holder = subprocess.Popen([sys.executable, "-c", _HOLD_LOCK, str(run), str(Path(__file__).parent)],
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "locked", holder.stderr.read()
        for resume in (False, True):
            with pytest.raises(ConfigError) as err:
                prepare_run_dir(run, _toy_config(), resume, DistContext())
            message = str(err.value)
            assert f"PID {holder.pid} on host {socket.gethostname()}" in message and "\n" not in message
        assert json.loads((run / LOCK_FILE).read_text())["pid"] == holder.pid
        assert not (run / "aborted_starts").exists(), "the running start's files were left alone"
    finally:
        holder.kill()
        holder.wait()
    prepare_run_dir(run, _toy_config(), False, DistContext())  # the kernel dropped the dead holder's lock
    assert json.loads((run / LOCK_FILE).read_text())["pid"] == os.getpid()
    lock_run_dir(run)  # the holder may take it again
    child = subprocess.run([sys.executable, "-c", "import sys; from unified_vla.training.run import lock_run_dir; "
                            "lock_run_dir(sys.argv[1])", str(run)], capture_output=True, text=True)
    assert child.returncode != 0 and f"PID {os.getpid()}" in child.stderr
    release_run_dir(run)


def test_forked_children_do_not_keep_the_lock(tmp_path):
    """A DataLoader worker or env process forked by the trainer must not hold its run's lock."""
    from unified_vla.training.run import lock_run_dir, release_run_dir

    run = tmp_path / "run"
    lock_run_dir(run)
    pid = os.fork()
    if pid == 0:  # the child outlives the parent's hold
        time.sleep(3)
        os._exit(0)
    try:
        release_run_dir(run)
        child = subprocess.run([sys.executable, "-c", "import sys; from unified_vla.training.run import lock_run_dir; "
                                "lock_run_dir(sys.argv[1])", str(run)], capture_output=True, text=True)
        assert child.returncode == 0, child.stderr
    finally:
        os.waitpid(pid, 0)


@pytest.mark.slow
def test_two_stage_processes_on_one_out(workspace, tmp_path):
    import signal

    out = tmp_path / "run"
    first = _start_stage(out, workspace, steps=500, save_every=400)
    try:
        _wait_for(lambda: (out / "metrics.jsonl").exists())
        second = _stage("t2a", out, workspace)
        assert second.exit_code == 2 and f"PID {first.pid}" in _one_error_line(second)
        assert first.poll() is None, "the first writer goes on"
    finally:
        first.send_signal(signal.SIGKILL)
        first.communicate()


# ---- finding 7: lineage and stats validated on load; NaN actions named ------------------------------------------


def test_a_lineage_edited_from_sft_to_cpt_is_refused_as_a_parent(tiny_run, workspace, tmp_path):
    """Finding 7: a lineage.json edited from sft to cpt was accepted as an --init parent of SFT."""
    run = _copy_run(tiny_run, tmp_path / "run")
    lineage_path = list_checkpoints(run)[-1] / "lineage.json"
    lineage = json.loads(lineage_path.read_text())
    assert lineage["stage"] == "t2a"
    lineage["stage"] = "sft"  # pretend an SFT checkpoint ...
    lineage_path.write_text(json.dumps(lineage, indent=2))
    result = _stage("sft", tmp_path / "sft", workspace, "--branch", "multitask", "--init", str(run))
    assert result.exit_code == 2 and "'sft' checkpoint" in _one_error_line(result)  # the stage rule still speaks first
    lineage["stage"] = "cpt"  # ... edited to pass as a CPT one
    lineage_path.write_text(json.dumps(lineage))
    result = _stage("sft", tmp_path / "sft", workspace, "--branch", "multitask", "--init", str(run))
    line = _one_error_line(result)
    assert result.exit_code == 2 and "was edited" in line and str(lineage_path) in line
    assert not list_checkpoints(tmp_path / "sft")
    from unified_vla.policy import load_policy

    with pytest.raises(ConfigError, match="was edited"):
        load_policy(run)
    lineage["stage"] = "t2a"  # restored (whatever its layout): accepted again
    lineage_path.write_text(json.dumps(lineage, indent=4))
    load_policy(run)


def test_a_lineage_with_an_unknown_stage_or_nan_stats_is_refused_on_load(tmp_path):
    lineage = _toy_lineage()
    lineage.normalization_stats = {"nav": {"action": {"mean": [0.0, 1.0]}}}
    path = tmp_path / "lineage.json"
    path.write_text(lineage.to_json())
    Lineage.from_file(path)
    for change, field, words in (({"stage": "pretrain"}, "lineage.stage", "t2a, cpt, sft, rl"),
                                 ({"normalization_stats": {"nav": {"action": {"mean": [0.0, float("nan")]}}}},
                                  "lineage.normalization_stats", "action.mean[1]")):
        path.write_text(json.dumps({**json.loads(lineage.to_json()), **change}))
        with pytest.raises(ConfigError) as err:
            Lineage.from_file(path)
        assert err.value.field == field and words in str(err.value) and str(path) in str(err.value)


def test_data_stats_refuses_nan_actions_naming_the_dataset(tmp_path):
    """Finding 7: `uvla data stats` printed NaN stats for a dataset with NaN actions without a word."""
    from unified_vla.cli.main import app
    from unified_vla.data.fake import fake_episodes
    from unified_vla.data.writer import write_lerobot_dataset

    episodes = list(fake_episodes("ground_robot", [5, 6], image_size=8))
    episodes[1]["action"][2, 1] = np.nan
    write_lerobot_dataset(tmp_path / "broken", "ground_robot", episodes, fps=5, image_shape=(8, 8))
    (tmp_path / "m.yaml").write_text("name: m\ndatasets:\n  - {path: broken, weight: 1, stages: [cpt]}\n")
    result = runner.invoke(app, ["data", "stats", str(tmp_path / "m.yaml"), "--data-root", str(tmp_path)])
    line = _one_error_line(result)
    assert result.exit_code == 2 and "'broken'" in line and "action" in line and "frames: 7" in line


# ---- finding 8: damaged files are one line naming the file; --resume falls back -----------------------------------


def _damage(file: Path, how: str) -> None:
    data = file.read_bytes()
    file.write_bytes({"truncated": data[: len(data) // 2], "empty": b"", "garbage": b"\x00\xffnot json"}[how])


@pytest.mark.parametrize("how", ["truncated", "empty"])
def test_damaged_weights_are_one_line_on_eval_and_init(tiny_run, workspace, tmp_path, how):
    """Finding 8: a truncated or empty model.safetensors gave a SafetensorError traceback."""
    from unified_vla.cli.main import app

    run = _copy_run(tiny_run, tmp_path / "run")
    weights = list_checkpoints(run)[-1] / "model.safetensors"
    _damage(weights, how)
    result = runner.invoke(app, ["eval", str(run), "--env", "uvla/MobileNav-v0", "--episodes", "1"])
    line = _one_error_line(result)
    assert result.exit_code == 2 and str(weights) in line and ("empty" in line if how == "empty" else "truncated" in line)
    result = _stage("cpt", tmp_path / "cpt", workspace, "--init", str(run))
    line = _one_error_line(result)
    assert result.exit_code == 2 and str(weights) in line


def test_a_garbage_trainer_state_is_one_line_and_eval_never_opens_the_optimiser_file(tiny_run, tmp_path):
    from unified_vla.policy import load_policy

    run = _copy_run(tiny_run, tmp_path / "run")
    newest = list_checkpoints(run)[-1]
    _damage(newest / "training_state.pt", "truncated")
    policy, meta, _ = load_policy(run)  # eval needs the weights and the lineage only
    assert meta.step == 4
    _damage(newest / "trainer_state.json", "garbage")
    with pytest.raises(ConfigError) as err:
        load_policy(run)
    assert str(newest / "trainer_state.json") in str(err.value) and "\n" not in str(err.value)


@pytest.mark.parametrize("part", ["model.safetensors", "training_state.pt", "trainer_state.json"])
def test_resume_falls_back_to_the_newest_intact_checkpoint_and_says_so(tiny_run, workspace, tmp_path, part):
    """Finding 8: --resume did not fall back to the older intact checkpoint (a traceback instead)."""
    from safetensors.torch import load_file

    run = _copy_run(tiny_run, tmp_path / "run")
    newest = list_checkpoints(run)[-1]
    original = {k: v.clone() for k, v in load_file(str(newest / "model.safetensors")).items()}  # not the mapped file
    _damage(newest / part, "truncated")
    result = _stage("t2a", run, workspace, "--resume", steps=4)
    assert result.exit_code == 0, result.output
    assert "damaged checkpoint(s) skipped: step_00000004" in result.stderr and part in result.stderr
    assert f"resuming from {list_checkpoints(run)[0]}" in result.stderr
    again = load_file(str(list_checkpoints(run)[-1] / "model.safetensors"))  # step 4 again, trained from step 2
    assert again.keys() == original.keys() and all(torch.equal(again[k], original[k]) for k in original)


def test_resume_with_every_checkpoint_damaged_is_one_line(tiny_run, workspace, tmp_path):
    run = _copy_run(tiny_run, tmp_path / "run")
    for checkpoint in list_checkpoints(run):
        _damage(checkpoint / "model.safetensors", "empty")
    result = _stage("t2a", run, workspace, "--resume", steps=4)
    line = _one_error_line(result)
    assert result.exit_code == 2 and "no older intact checkpoint" in line


def test_a_refused_pickle_is_one_line_that_does_not_suggest_unpickling_it(tmp_path):
    """Finding 8: a raw UnpicklingError whose text suggests weights_only=False."""
    import pickle

    from unified_vla.training.checkpoint import load_checkpoint
    from unified_vla.training.optim import build_optimizer, build_scheduler

    model = ToyModel()
    optimizer = build_optimizer(model, lr=1e-3)
    scheduler = build_scheduler(optimizer, 0, 10)
    path = CheckpointManager(tmp_path).save(1, model, optimizer, scheduler, _toy_lineage())
    torch.save({"optimizer": optimizer.state_dict(), "scheduler": scheduler.state_dict(), "rng": {"x": ToyModel()}},
               path / "training_state.pt")
    with pytest.raises(pickle.UnpicklingError) as err:
        load_checkpoint(path)
    message = str(err.value)
    assert isinstance(err.value, ConfigError) and "\n" not in message and "weights_only" not in message
    assert str(path / "training_state.pt") in message and "ToyModel" in message and "refused" in message


# ---- finding 6: DataLoader workers die with their trainer -------------------------------------------------------

_BUSY_WORKERS = """
import sys, time
from unified_vla.data.loader import MixtureLoader, open_mixture
from unified_vla.data.dataset import LeRobotSource

real = LeRobotSource.sample
def slow(self, index, draw=-1):
    if draw >= 4:  # the workers stay busy after the first batch: torch's watchdog cannot look
        time.sleep(120)
    return real(self, index, draw)
LeRobotSource.sample = slow
stream = MixtureLoader(open_mixture(sys.argv[1], with_images=False), batch_size=4, num_workers=2).stream()
next(stream)
print("ready", flush=True)
time.sleep(300)
"""


def _children(pid: int) -> set[int]:
    found: set[int] = set()
    for task in Path(f"/proc/{pid}/task").iterdir():
        found |= {int(c) for c in (task / "children").read_text().split()}
    return found


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (FileNotFoundError, ProcessLookupError):
        return False
    return state != "Z"


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="/proc and PR_SET_PDEATHSIG")
def test_dataloader_workers_die_with_a_sigkilled_trainer(workspace):
    """Finding 6: workers (~530 MB each) survived a SIGKILL of the trainer, some for minutes."""
    import signal

    trainer = subprocess.Popen([sys.executable, "-c", _BUSY_WORKERS, str(workspace / "mix.yaml")],
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=workspace)
    try:
        assert trainer.stdout.readline().strip() == "ready", trainer.stderr.read()[-2000:]
        workers = _children(trainer.pid)
        assert len(workers) >= 2
    finally:
        trainer.send_signal(signal.SIGKILL)
        trainer.wait()
    deadline = time.monotonic() + 3.0  # torch's watchdog alone would wait for the 120 s sample
    while any(_alive(w) for w in workers) and time.monotonic() < deadline:
        time.sleep(0.1)
    survivors = [w for w in workers if _alive(w)]
    for pid in survivors:
        os.kill(pid, signal.SIGKILL)
    assert not survivors, f"orphaned workers: {survivors}"


def test_env_subprocesses_die_with_a_sigkilled_eval(tiny_run):
    """Env workers (MuJoCo in a process each) exit when their parent dies: the pipe to it closes."""
    import signal

    evaluating = subprocess.Popen([str(Path(sys.executable).parent / "uvla"), "eval", str(tiny_run), "--env",
                                   "uvla/MobileNav-v0", "--episodes", "20", "--num-envs", "2", "--dataset", "nav"],  # nav: ground_robot, 3 waypoint channels as sim_base
                                  stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        _wait_for(lambda: len(_children(evaluating.pid)) >= 2 or evaluating.poll() is not None, timeout=180)
        assert evaluating.poll() is None, evaluating.stderr.read()[-2000:]
        time.sleep(2.0)  # stepping
        workers = _children(evaluating.pid)
    finally:
        evaluating.send_signal(signal.SIGKILL)
        evaluating.wait()
    deadline = time.monotonic() + 20.0
    while any(_alive(w) for w in workers) and time.monotonic() < deadline:
        time.sleep(0.2)
    survivors = [w for w in workers if _alive(w)]
    for pid in survivors:
        os.kill(pid, signal.SIGKILL)
    assert len(workers) >= 2 and not survivors, f"orphaned env workers: {survivors}"


# ---- finding 2: collect --append is transactional -----------------------------------------------------------------


def _dataset_state(root: Path) -> tuple[int | None, int]:
    """(episodes of the finished collection, frames LeRobot reads back) of a dataset."""
    from unified_vla.data.collect import collected_episodes
    from unified_vla.data.dataset import LeRobotSource

    return collected_episodes(root), len(LeRobotSource(root, with_images=False))


@pytest.mark.parametrize("delay", [0.0, 1.5])
def test_sigkill_during_collect_append_loses_nothing(tmp_path, delay):
    """Finding 2: SIGKILL during `collect --append` left a complete-looking dataset with a footer-less parquet."""
    import signal

    from unified_vla.data.collect import collect

    root = tmp_path / "nav"
    collect("uvla/MobileNav-v0", 2, root)
    before = _dataset_state(root)
    files = {p.relative_to(root): p.read_bytes() for p in root.rglob("*") if p.is_file()}
    appending = subprocess.Popen([str(Path(sys.executable).parent / "uvla"), "collect", "--env", "uvla/MobileNav-v0",
                                  "-n", "40", "--out", str(root), "--append"],
                                 stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    def stamps() -> dict:
        return {p: (p.stat().st_size, p.stat().st_mtime_ns) for p in root.rglob("*") if p.is_file()}

    untouched = stamps()
    try:  # kill once the append is writing, wherever it writes (the dataset itself, or a copy beside it)
        _wait_for(lambda: any(tmp_path.glob(".nav.uvla-append-*")) or stamps() != untouched, timeout=120)
        time.sleep(delay)
        assert appending.poll() is None, "killed while it runs"
    finally:
        appending.send_signal(signal.SIGKILL)
        appending.communicate()
    assert {p.relative_to(root): p.read_bytes() for p in root.rglob("*") if p.is_file()} == files, "not one byte changed"
    assert _dataset_state(root) == before
    summary = collect("uvla/MobileNav-v0", 1, root, append=True)  # rolls the dead append back, then appends
    assert not list(tmp_path.glob(".nav.uvla-*"))
    episodes, frames = _dataset_state(root)
    assert episodes == before[0] + 1 and frames == before[1] + summary.frames_written


def test_an_append_interrupted_between_its_renames_is_rolled_back(tmp_path):
    from unified_vla.data.collect import roll_back_interrupted_appends

    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    pid = int(dead.stdout)
    root = tmp_path / "data"
    (tmp_path / f".data.uvla-replaced-{pid}").mkdir()  # the old dataset, moved aside; the copy not yet in place
    (tmp_path / f".data.uvla-replaced-{pid}" / "marker").write_text("old")
    (tmp_path / f".data.uvla-append-{pid}").mkdir()
    running = tmp_path / f".data.uvla-append-{os.getppid()}"  # a live process's copy is left alone
    running.mkdir()
    roll_back_interrupted_appends(root)
    assert (root / "marker").read_text() == "old" and sorted(p.name for p in tmp_path.iterdir()) == sorted(
        ["data", running.name])


def test_sigkill_during_a_fresh_collect_leaves_no_half_dataset(tmp_path):
    """Finding 9: a folder left by a killed `uvla collect` said "name the embodiment", and doing so gave an
    ArrowInvalid traceback. A fresh collection now writes beside --out and is renamed into place at the end."""
    import signal

    from unified_vla.data.collect import collect

    root = tmp_path / "nav"
    process = subprocess.Popen([str(Path(sys.executable).parent / "uvla"), "collect", "--env", "uvla/MobileNav-v0",
                                "-n", "40", "--out", str(root)], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:  # kill once it writes frames
        _wait_for(lambda: any(tmp_path.glob(".nav.uvla-append-*/images/*/*")), timeout=180)
        assert process.poll() is None, "killed while it runs"
    finally:
        process.send_signal(signal.SIGKILL)
        process.wait()
    assert not root.exists()  # no dataset that looks like one
    summary = collect("uvla/MobileNav-v0", 1, root)  # the next collect removes the dead one's folder
    assert summary.episodes_written == 1 and _dataset_state(root)[0] == 1
    assert not list(tmp_path.glob(".nav.uvla-*"))


def test_overwrite_keeps_the_old_dataset_until_the_new_one_is_complete(tmp_path):
    from unified_vla.data.collect import collect

    root = tmp_path / "nav"
    collect("uvla/MobileNav-v0", 2, root)
    with pytest.raises(ConfigError):
        collect("uvla/MobileNav-v0", 1, root, overwrite=True, seed=0, split="nope")  # fails before writing
    assert _dataset_state(root)[0] == 2
    collect("uvla/MobileNav-v0", 1, root, overwrite=True)
    assert _dataset_state(root)[0] == 1 and not list(tmp_path.glob(".nav.uvla-*"))


def test_a_truncated_parquet_is_one_line_naming_the_dataset(tmp_path):
    """Finding 8: a truncated data file gave a pyarrow / datasets traceback from every reader."""
    from unified_vla.data.collect import collect
    from unified_vla.cli.main import app

    root = tmp_path / "nav"
    collect("uvla/MobileNav-v0", 1, root)
    data_file = next(root.glob("data/*/*.parquet"))
    data_file.write_bytes(data_file.read_bytes()[: data_file.stat().st_size // 2])
    mixture = tmp_path / "m.yaml"
    mixture.write_text(f"name: m\ndescription: x\ndatasets:\n  - {{path: {root}, weight: 1.0, stages: [sft]}}\n")
    result = CliRunner().invoke(app, ["data", "stats", str(mixture)])
    assert result.exit_code == 2 and "Traceback" not in result.output
    message = " ".join(result.stderr.split())
    assert f"field 'datasets[0].path' has value '{root}'" in message and "does not read" in message


def test_data_prepare_detects_a_file_torn_after_the_collection_finished(tmp_path):
    """The completeness mark covers the data: a manifest of every file's size, written last."""
    from unified_vla.data.collect import manifest_mismatch
    from unified_vla.cli.main import app

    mixture = tmp_path / "m.yaml"
    mixture.write_text("name: m\ndescription: x\ndatasets:\n  - {path: nav, weight: 1.0, stages: [sft], "
                       "create: {env: uvla/MobileNav-v0}}\n")
    runner = CliRunner()
    made = runner.invoke(app, ["data", "prepare", str(mixture), "--episodes", "1", "--data-root", str(tmp_path)])
    assert made.exit_code == 0, made.output
    root = tmp_path / "nav"
    _dataset_state(root)  # reading it changes no file
    assert manifest_mismatch(root) is None
    data_file = next(root.glob("data/*/*.parquet"))
    data_file.write_bytes(data_file.read_bytes()[:100])
    refused = runner.invoke(app, ["data", "prepare", str(mixture), "--data-root", str(tmp_path)])
    assert refused.exit_code == 2
    message = " ".join(refused.stderr.split())
    assert str(data_file.relative_to(root)) in message and "--redo-incomplete" in message
    redone = runner.invoke(app, ["data", "prepare", str(mixture), "--episodes", "1", "--data-root", str(tmp_path),
                                 "--redo-incomplete"])
    assert redone.exit_code == 0 and manifest_mismatch(root) is None and _dataset_state(root)[0] == 1


def test_a_broken_file_in_prompts_breaks_only_what_reads_it(tmp_path, monkeypatch):
    """Finding 9: an invalid ./prompts file broke unrelated commands with "preset qwen-vla-tiny: field ..."
    without naming the file. A preset is checked against the shipped prompts only."""
    from unified_vla.cli.main import app
    from unified_vla.embodiment import clear_embodiment_cache

    (tmp_path / "prompts").mkdir()
    (tmp_path / "prompts" / "broken.yaml").write_text("name: broken\nrobot_tag: x\n")
    monkeypatch.chdir(tmp_path)
    clear_embodiment_cache()
    runner = CliRunner()
    assert runner.invoke(app, ["presets", "show", "qwen-vla-tiny"]).exit_code == 0
    render = runner.invoke(app, ["prompt", "render", "--embodiment", "widowx", "--instruction", "pick"])
    assert render.exit_code == 0 and render.output.startswith("The robot is widowx")
    broken = runner.invoke(app, ["prompt", "validate", "prompts/broken.yaml"])
    assert broken.exit_code == 1 and "prompts/broken.yaml: field 'kind'" in broken.output  # validate: a ✗ line
    clear_embodiment_cache()


def test_collect_out_pointing_at_a_file_is_one_line(tmp_path):
    """Finding 8: `collect --out` naming a regular file gave a NotADirectoryError traceback."""
    from unified_vla.cli.main import app

    target = tmp_path / "notes.txt"
    target.write_text("mine")
    result = runner.invoke(app, ["collect", "--env", "uvla/MobileNav-v0", "-n", "1", "--out", str(target)])
    assert result.exit_code == 2 and "is a file" in _one_error_line(result) and target.read_text() == "mine"


# ---- fuzz: every bad --set value or YAML edit is a one-line ConfigError, never a traceback or a hang ---------------

from hypothesis import given  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

_SCALARS = st.one_of(
    st.integers(-10**12, 10**12).map(str), st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.sampled_from(["", "~", "null", "true", "no", "[]", "{}", "[1, 2]", "{a: 1}", "'x'", "&a [*a]", "!!binary AAAA",
                     "[", "}", ": :", "1e400", "-.inf", ".nan", "2026-01-01", "0x1F", "0o17", "&a [1]", "*b",
                     "!!python/object:os.system ls", "\x00", "\U0001f600"]),
    st.text(max_size=20),
)
_FIELDS = st.sampled_from(["steps", "lr", "batch_size", "preset", "mixture", "branch", "grad_clip", "ema_decay",
                           "keep_last", "divergence_factor", "distributed", "threads", "bogus", "stage", "", "a.b"])


@given(key=_FIELDS, raw=_SCALARS)
def test_fuzz_set_overrides_fail_only_as_one_line_errors(key, raw):
    """What `uvla stage cpt --set KEY=VALUE` does with the value: accept it or exit 2 with one line."""
    import click
    import typer

    from unified_vla.cli._common import user_errors
    from unified_vla.cli.stage import resolve_config

    start = time.perf_counter()
    try:
        with pytest.MonkeyPatch.context() as patch:
            lines: list[str] = []
            patch.setattr("unified_vla.cli._common.err_console.print", lambda text, **_: lines.append(str(text)))
            user_errors(resolve_config)("cpt", "qwen-vla-tiny", None, None, None, [f"{key}={raw}"])
    except (typer.Exit, click.exceptions.Exit) as done:
        assert done.exit_code == 2 and len(lines) == 1 and lines[0].count("\n") <= raw.count("\n"), lines
    assert time.perf_counter() - start < 2.0


def _loaders():
    from unified_vla.data.mixture import load_mixture
    from unified_vla.embodiment import load_embodiment_file
    from unified_vla.training.config import load_stage_config, shipped_config_files

    return {"franka.yaml": (ROOT / "prompts" / "franka.yaml", load_embodiment_file),
            "cpt.yaml": (shipped_config_files("cpt", "qwen-vla-tiny")[0],
                         lambda path: load_stage_config(path, preset="qwen-vla-tiny")),
            "cpt_mixture.yaml": (ROOT / "data_mixtures" / "cpt.yaml", load_mixture)}


@given(which=st.sampled_from(["franka.yaml", "cpt.yaml", "cpt_mixture.yaml"]), line=st.integers(0, 80), raw=_SCALARS,
       drop=st.booleans())
def test_fuzz_yaml_file_edits_fail_only_as_config_errors(tmp_path_factory, which, line, raw, drop):
    """A prompt, a stage config or a mixture with one line dropped or one value replaced: valid, or a ConfigError
    naming the file, within 2 s."""
    shipped, load = _loaders()[which]
    lines = shipped.read_text().splitlines()
    index = line % len(lines)
    if drop:
        del lines[index]
    elif ":" in lines[index]:
        head = lines[index].split(":", 1)[0]
        lines[index] = f"{head}: {raw}"
    path = tmp_path_factory.mktemp("fuzz") / shipped.name
    path.write_text("\n".join(lines) + "\n")
    start = time.perf_counter()
    try:
        load(path)
    except ConfigError as err:
        assert str(path) in str(err) or err.source == str(path), str(err)
    assert time.perf_counter() - start < 2.0
