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
from toy_training import ToyBatches, ToyModel, toy_config, toy_train

from unified_vla.errors import ConfigError, TrainingDiverged
from unified_vla.training.checkpoint import CheckpointManager, list_checkpoints, weights_finite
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


_toy_config = toy_config


def _toy_train(run_dir: Path, batches: ToyBatches, **changes):
    return toy_train(run_dir, _toy_lineage(), batches, **changes)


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
    lineage["stage"] = "sft"  # pretend an SFT checkpoint (a parent SFT accepts: a continued SFT) ...
    lineage_path.write_text(json.dumps(lineage, indent=2))
    result = _stage("sft", tmp_path / "sft", workspace, "--branch", "multitask", "--init", str(run))
    assert result.exit_code == 2 and "was edited" in _one_error_line(result)  # the checksum catches it
    lineage["stage"] = "cpt"  # ... or edited to pass as a CPT one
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

from hypothesis import example, given  # noqa: E402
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


# ---- fuzz, round 2 (issue 38): numbers in every config field, edited info.json, safetensors headers and
# trainer_state.json. Each example is accepted, or refused with a one-line ConfigError, within 2 s; never another
# exception. With UVLA_FUZZ_COUNTS=FILE the examples run and their outcomes by kind are written there as JSON. -----

import collections
import shutil
import struct

FUZZ_COUNTS: collections.Counter = collections.Counter()  # (generator, outcome) -> examples
FUZZ_SLOWEST: dict[str, float] = {}  # generator -> the slowest example's seconds


@pytest.fixture(scope="module", autouse=True)
def fuzz_counts():
    yield
    target = os.environ.get("UVLA_FUZZ_COUNTS")
    if target and FUZZ_COUNTS:
        by_generator: dict = {}
        for (generator, outcome), count in sorted(FUZZ_COUNTS.items()):
            by_generator.setdefault(generator, {})[outcome] = count
        Path(target).write_text(json.dumps({"outcomes": by_generator, "slowest_s": FUZZ_SLOWEST}, indent=2))


def _fuzz(generator: str, action, source: str | tuple[str, ...] | None = None) -> str:
    """Run ``action``; record and return its outcome ("accepted" or the ConfigError's class and field). Anything but a
    one-line ConfigError naming ``source`` (when given; one of them, for a tuple), or more than 2 s, fails the
    example."""
    start = time.perf_counter()
    try:
        action()
        outcome = "accepted"
    except ConfigError as err:
        outcome = f"{type(err).__name__}: {err.field}"
        assert "\n" not in str(err), str(err)
        sources = (source,) if isinstance(source, str) else source or ()
        assert not sources or any(where in str(err) for where in sources), (source, str(err))
    except Exception as err:  # counted, then the example fails with it
        FUZZ_COUNTS[generator, f"TRACEBACK {type(err).__name__}"] += 1
        raise
    finally:
        elapsed = time.perf_counter() - start
        FUZZ_SLOWEST[generator] = max(FUZZ_SLOWEST.get(generator, 0.0), round(elapsed, 3))
    FUZZ_COUNTS[generator, outcome] += 1
    assert elapsed < 2.0, f"{generator}: {elapsed:.1f} s"
    return outcome


_HUGE = st.sampled_from([float("nan"), float("inf"), float("-inf"), 1e308, -1e308, 1.7976931348623157e308, 5e-324,
                         -5e-324, 2**31, 2**53 + 1, 2**63, 2**64, -2**63 - 1, 10**100, -10**100, 2**1024, 0, -1])
_NUMBERS = st.one_of(_HUGE, st.floats(allow_nan=True, allow_infinity=True), st.integers(-2**70, 2**70))


def _numeric_fields(schema) -> list[str]:
    """The fields of a config schema that take an int or a float (bools excepted)."""
    import typing

    found = []
    for name, info in schema.model_fields.items():
        kinds = set(typing.get_args(info.annotation)) or {info.annotation}
        if kinds & {int, float}:
            found.append(name)
    return found


@given(stage=st.sampled_from(["t2a", "cpt", "sft", "rl"]), preset=st.sampled_from(["qwen-vla-tiny", "pi0-tiny"]),
       data=st.data())
def test_fuzz_non_finite_and_huge_numbers_in_every_numeric_config_field(stage, preset, data):
    from unified_vla.rl.config import RLConfig, shipped_rl_config
    from unified_vla.training.config import StageConfig, shipped_stage_config

    schema = RLConfig if stage == "rl" else StageConfig
    field = data.draw(st.sampled_from(_numeric_fields(schema)), label="field")
    value = data.draw(_NUMBERS, label="value")
    if stage == "rl":
        _fuzz("config numbers", lambda: shipped_rl_config(preset, {field: value}))
    else:
        _fuzz("config numbers", lambda: shipped_stage_config(stage, preset, {field: value}))


def test_every_numeric_config_field_is_fuzzed():
    from unified_vla.rl.config import RLConfig
    from unified_vla.training.config import StageConfig

    assert {"steps", "lr", "max_seconds", "seed", "divergence_factor", "threads"} <= set(_numeric_fields(StageConfig))
    assert {"iterations", "noise_level", "gamma", "clip_eps", "target_kl"} <= set(_numeric_fields(RLConfig))


_JSON_VALUES = st.one_of(
    st.none(), st.booleans(), st.integers(-2**70, 2**70), st.floats(allow_nan=True, allow_infinity=True),
    _HUGE, st.text(max_size=12),
    st.sampled_from(["v2.1", "v3.0", "3", "image", "video", "float32", "bogus", "{episode_index}", "data/{x}.parquet",
                     "../../../etc/passwd", "/abs/path", "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"]),
    st.lists(st.integers(-3, 10**12), max_size=4), st.dictionaries(st.text(max_size=5), st.integers(), max_size=2),
)


def _key_paths(data: dict, prefix: str = "", depth: int = 2) -> list[str]:
    paths = []
    for key, value in data.items():
        path = f"{prefix}{key}"
        paths.append(path)
        if isinstance(value, dict) and depth > 1:
            paths += _key_paths(value, f"{path}\x1f", depth - 1)  # \x1f: feature names hold dots
    return paths


def _edit_key_path(data: dict, path: str, value, delete: bool) -> None:
    *parents, last = path.split("\x1f")
    for key in parents:
        data = data[key]
    if delete:
        del data[last]
    else:
        data[last] = value


@pytest.fixture(scope="module")
def info_dataset(workspace) -> Path:
    """The fake navigation dataset, opened once first: the first open imports LeRobot and ``datasets`` (seconds),
    which is no part of what an example's 2 s bound measures."""
    from unified_vla.data.loader import open_mixture

    open_mixture(workspace / "mix.yaml", with_images=True).sources[0].sample(0)
    return workspace / "nav"


@given(data=st.data(), delete=st.booleans(), value=_JSON_VALUES)
def test_fuzz_edited_info_json_fields_fail_only_as_config_errors(info_dataset, tmp_path_factory, data, delete, value):
    """One field of ``meta/info.json`` (top level, a feature, or a feature's dtype / shape / names) replaced or
    deleted: the dataset opens and a sample decodes, or a ConfigError names the dataset."""
    from unified_vla.data.loader import open_mixture

    root = tmp_path_factory.mktemp("info") / "nav"
    shutil.copytree(info_dataset, root)
    info_path = root / "meta" / "info.json"
    info = json.loads(info_path.read_text())
    path = data.draw(st.sampled_from(sorted(_key_paths({**info, "features": info["features"]}, depth=3))),
                     label="field")
    _edit_key_path(info, path, value, delete)
    info_path.write_text(json.dumps(info))
    mixture = root.parent / "m.yaml"
    mixture.write_text(f"name: m\ndescription: x\ndatasets:\n  - {{path: {root}, weight: 1.0, stages: [sft]}}\n")

    def read():
        source = open_mixture(mixture, with_images=True).sources[0]
        source.sample(0)
        source.sample(len(source) - 1)  # the last frame the sampler may draw

    _fuzz("info.json", read, source=(str(root), str(mixture)))  # the dataset, or the mixture entry naming it


@pytest.fixture(scope="module")
def toy_checkpoint(tmp_path_factory) -> Path:
    """A checkpoint of a small two-layer model after one optimiser step."""
    from unified_vla.training.optim import build_optimizer, build_scheduler

    torch.manual_seed(0)
    model = torch.nn.Sequential(torch.nn.Linear(4, 6), torch.nn.Linear(6, 2))
    optimizer = build_optimizer(model, lr=1e-2)
    model(torch.randn(3, 4)).sum().backward()
    optimizer.step()
    return CheckpointManager(tmp_path_factory.mktemp("toy-ckpt")).save(1, model, optimizer,
                                                                        build_scheduler(optimizer, 0, 10), _toy_lineage())


def _toy_parts():
    from unified_vla.training.optim import build_optimizer, build_scheduler

    model = torch.nn.Sequential(torch.nn.Linear(4, 6), torch.nn.Linear(6, 2))
    optimizer = build_optimizer(model, lr=1e-2)
    return model, optimizer, build_scheduler(optimizer, 0, 10)


_HEADER_EDITS = st.sampled_from(["dtype", "shape", "data_offsets", "delete", "add", "metadata", "length", "json",
                                 "rename"])


@given(edit=_HEADER_EDITS, which=st.integers(0, 3), value=_JSON_VALUES, length=st.one_of(
    st.integers(0, 2**64 - 1), st.sampled_from([0, 1, 7, 8, 2**63, 2**64 - 1])), junk=st.binary(max_size=40))
def test_fuzz_edited_safetensors_headers_fail_only_as_config_errors(toy_checkpoint, tmp_path_factory, edit, which,
                                                                   value, length, junk):
    """``model.safetensors`` with one header field edited (a tensor's dtype, shape or offsets, a tensor dropped, added
    or renamed, the metadata, the 8-byte header length, the JSON itself) and the digests re-recorded: the load refuses
    it in one line naming the file, or the weights still fit the model."""
    from test_faults_round2 import re_record_digests

    from unified_vla.training.checkpoint import load_checkpoint, read_safetensors

    folder = tmp_path_factory.mktemp("header") / "step"
    shutil.copytree(toy_checkpoint, folder)
    file = folder / "model.safetensors"
    raw = file.read_bytes()
    (size,) = struct.unpack("<Q", raw[:8])
    header, body = json.loads(raw[8:8 + size]), raw[8 + size:]
    names = sorted(k for k in header if k != "__metadata__")
    name = names[which % len(names)]
    prefix = None
    if edit in ("dtype", "shape", "data_offsets"):
        header[name][edit] = value
    elif edit == "delete":
        del header[name]
    elif edit == "add":
        header["extra.weight"] = value if isinstance(value, dict) else {"dtype": "F32", "shape": [1], "data_offsets": [0, 4]}
    elif edit == "rename":
        header[f"{name}.renamed"] = header.pop(name)
    elif edit == "metadata":
        header["__metadata__"] = value
    encoded = json.dumps(header).encode()
    if edit == "json":
        encoded = junk
    if edit == "length":
        prefix = struct.pack("<Q", length)
    file.write_bytes((prefix or struct.pack("<Q", len(encoded))) + encoded + body)
    re_record_digests(folder)

    def load():
        model, optimizer, scheduler = _toy_parts()
        assert weights_finite(folder) in (True, False)
        load_checkpoint(folder, model, optimizer, scheduler)
        read_safetensors(file)

    _fuzz("safetensors header", load, source=str(file))


class _RealLoaderState(ToyBatches):
    """Toy batches whose saved / loaded state is a real ``MixtureLoader``'s (what a resume hands the edited
    ``data`` field to)."""

    def __init__(self, loader) -> None:
        super().__init__()
        self.loader = loader

    def state_dict(self) -> dict:
        return self.loader.state_dict()

    def load_state_dict(self, state: dict) -> None:
        self.loader.load_state_dict(state)


@pytest.fixture(scope="module")
def real_loader(workspace):
    from unified_vla.data.loader import MixtureLoader, open_mixture

    return MixtureLoader(open_mixture(workspace / "mix.yaml", with_images=False), batch_size=4)


def _resume_toy(run: Path, loader, resume: bool):
    from unified_vla.training.run import train_supervised

    model = ToyModel()
    return train_supervised(stage="t2a", config=_toy_config(steps=3, save_every=2), run_dir=run, model=model,
                            wrapped=model, batches=_RealLoaderState(loader), to_model_batch=lambda b: b,
                            lineage=_toy_lineage(), ctx=DistContext(), resume=resume, progress=False)


@pytest.fixture(scope="module")
def toy_run(real_loader, tmp_path_factory) -> Path:
    """A toy run killed after its step-2 checkpoint (step 3 not reached)."""
    run = tmp_path_factory.mktemp("state") / "run"
    run.mkdir()
    _resume_toy(run, real_loader, resume=False)
    shutil.rmtree(list_checkpoints(run)[-1])
    return run


_STATE_KEYS = st.sampled_from(["step", "data", "data\x1fseed", "data\x1fposition", "data\x1fworld_size",
                               "data\x1fsizes", "data\x1fshares", "loss", "train_seconds", "stopped_at_time_limit",
                               "weights_finite", "lineage_sha256", "bogus"])


@given(key=_STATE_KEYS, value=_JSON_VALUES, delete=st.booleans())
@example(key="loss", value=2**1024, delete=False)  # found: an OverflowError in float() of the resume
@example(key="data\x1fseed", value=float("nan"), delete=False)  # found: ValueError in the loader's int()
@example(key="data\x1fsizes", value=None, delete=True)  # found: KeyError 'sizes'
@example(key="step", value=True, delete=False)  # taken as step 1 of a step-2 checkpoint
def test_fuzz_edited_trainer_state_fails_only_as_config_errors(toy_run, real_loader, tmp_path_factory, key, value,
                                                               delete):
    """``trainer_state.json`` of the checkpoint a resume starts from with one field replaced or deleted, its digests
    re-recorded (but for ``lineage_sha256`` itself, whose edit is the point): the run resumes, or a ConfigError names
    the file."""
    from test_faults_round2 import re_record_digests

    run = tmp_path_factory.mktemp("resume") / "run"
    shutil.copytree(toy_run, run)
    checkpoint = list_checkpoints(run)[-1]
    state_path = checkpoint / "trainer_state.json"
    state = json.loads(state_path.read_text())
    if key == "bogus" or key.rpartition("\x1f")[0] in ("", *state):
        try:
            _edit_key_path(state, key, value, delete and key != "bogus")
        except (KeyError, TypeError):
            pass
    state_path.write_text(json.dumps(state))
    re_record_digests(checkpoint, lineage=key != "lineage_sha256")
    _fuzz("trainer_state.json", lambda: _resume_toy(run, real_loader, resume=True))


def test_ctrl_c_reaches_the_parent_not_the_env_workers():
    """Ctrl-C goes to the whole process group: async env workers ignore it, so the parent's KeyboardInterrupt closes
    them cleanly instead of meeting a dead worker's broken pipe (a BrokenPipe / EOFError traceback per env, seen on
    `uvla stage rl` interrupted). Fails before the fix: the signalled worker dies and the next step raises."""
    import signal

    from unified_vla.envs.vector import make_vector_env

    # the parent, which makes one env for the spaces, must still take Ctrl-C (a pytest-xdist worker starts with it
    # ignored: arm it here, as a console process has it)
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    envs = make_vector_env("uvla/MobileNav-v0", 2, mode="async")
    try:
        assert signal.getsignal(signal.SIGINT) is signal.default_int_handler
        envs.reset(seed=[0, 1])
        for process in envs.processes:
            os.kill(process.pid, signal.SIGINT)
        time.sleep(1.0)
        assert all(process.is_alive() for process in envs.processes)
        _, _, terminated, truncated, _ = envs.step(np.zeros((2, *envs.single_action_space.shape), np.float32))
        assert terminated.shape == truncated.shape == (2,)
    finally:
        envs.close()
        signal.signal(signal.SIGINT, previous)
