"""Fault injection, round 2 (issue 38): serve --device, bad stats in a lineage, a resume with another preset's
training state, a full disk under a checkpoint save and under collect, and a resume that repeated metrics rows.

Each test reproduces one finding of the issue: it failed before the fix and passes after. Checkpoints record the
sha256 of their files (``checksums.json``): a test that edits a file re-records the digests the way the save
computes them (``re_record_digests``), as an edit by someone who rewrote them too would, so the check under test is
the one that speaks, not the digest check.
"""

from __future__ import annotations

import errno
import hashlib
import json
import shutil
from pathlib import Path
from typing import ClassVar

import pytest
import torch
from conftest import invoke_stage, write_stage_workspace
from toy_training import ToyBatches, ToyModel
from typer.testing import CliRunner

from unified_vla.errors import ConfigError
from unified_vla.training.checkpoint import list_checkpoints, load_checkpoint

runner = CliRunner()
ENOSPC_TEXT = "No space left on device"


def _one_error_line(result) -> str:
    """The CLI's error: exit 2, exactly one line on stderr (warnings aside), no traceback."""
    lines = [line for line in result.stderr.splitlines() if line.strip() and not line.startswith("warning:")]
    assert result.exit_code == 2 and len(lines) == 1, (result.exit_code, result.output, repr(result.exception))
    assert "Traceback" not in result.output and lines[0].startswith("error:"), result.stderr
    return lines[0]


def re_record_digests(folder: Path, lineage: bool = True) -> None:
    """Re-sign an edited checkpoint as ``CheckpointManager.save`` signs it: ``lineage_sha256`` in
    ``trainer_state.json`` is the sha256 of the lineage's canonical JSON (sorted keys, no spaces; unless
    ``lineage=False``), then ``checksums.json`` lists the sha256 and size of every other file of the folder."""
    folder = Path(folder)
    if lineage:
        canonical = json.dumps(json.loads((folder / "lineage.json").read_text()), sort_keys=True, separators=(",", ":"))
        state_path = folder / "trainer_state.json"
        state = json.loads(state_path.read_text())
        state["lineage_sha256"] = hashlib.sha256(canonical.encode()).hexdigest()
        state_path.write_text(json.dumps(state, indent=2))
    files = {p.name: {"sha256": hashlib.sha256(p.read_bytes()).hexdigest(), "bytes": p.stat().st_size}
             for p in sorted(folder.iterdir()) if p.is_file() and p.name not in ("checksums.json", "lineage.json")}
    (folder / "checksums.json").write_text(json.dumps({"format": 1, "algorithm": "sha256", "files": files}, indent=2))


def _edit_json(file: Path, change) -> None:
    data = json.loads(file.read_text())
    change(data)
    file.write_text(json.dumps(data, indent=2))


class _Server:
    """Stands in for the websocket server: records the policies it was given, serves nothing."""

    served: ClassVar[list] = []

    def __init__(self, policy, **kwargs) -> None:
        _Server.served.append(policy)

    def serve_forever(self, ready) -> None:
        pass


@pytest.fixture
def no_server(monkeypatch):
    from unified_vla.serving import server

    _Server.served = []
    monkeypatch.setattr(server, "PolicyServer", _Server)
    return _Server.served


@pytest.fixture
def nav_checkpoint(tiny_nav_sft, tmp_path) -> Path:
    """A copy of the session's tiny SFT checkpoint (dataset "nav", embodiment sim_base: 3 action, 3 state channels)."""
    return Path(shutil.copytree(list_checkpoints(tiny_nav_sft)[-1], tmp_path / "step"))


# ---- serve --device --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("device, words", [
    ("foo", "not a torch device"), ("cuda", "no CUDA GPU"), ("cuda:1", "no CUDA GPU"), ("", "not a torch device"),
    ("meta", "cpu, cuda"), ("cuda:x", "not a torch device")])
def test_serve_with_a_device_this_machine_lacks_is_one_line_naming_device(tiny_nav_sft, no_server, monkeypatch,
                                                                          device, words):
    """Was a traceback from ``Policy.to`` after the checkpoint had loaded (AssertionError "Torch not compiled with
    CUDA enabled", RuntimeError "Expected one of cpu, cuda, ..." for foo)."""
    from unified_vla.cli.main import app

    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    monkeypatch.setattr(torch.cuda, "device_count", lambda: 0)
    line = _one_error_line(runner.invoke(app, ["serve", str(tiny_nav_sft), "--device", device]))
    assert "field '--device'" in line and repr(device) in line and words in line, line
    assert no_server == []


def test_serve_names_the_gpus_there_are_and_still_serves_on_cpu(tiny_nav_sft, no_server, monkeypatch):
    from unified_vla.cli.main import app

    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)  # a one-GPU machine (never touched: refused first)
    monkeypatch.setattr(torch.cuda, "device_count", lambda: 1)
    line = _one_error_line(runner.invoke(app, ["serve", str(tiny_nav_sft), "--device", "cuda:1"]))
    assert "'cuda:1'" in line and "1 CUDA device" in line and "cuda:0" in line, line
    result = runner.invoke(app, ["serve", str(tiny_nav_sft), "--device", "cpu"])
    assert result.exit_code == 0, result.output
    assert len(no_server) == 1 and no_server[0].device == torch.device("cpu")


# ---- stats in lineage.json: checked when the lineage is read ---------------------------------------------------


def _set_stat(part: str, key: str, index: int, value):
    def change(lineage):
        lineage["normalization_stats"]["nav"][part][key][index] = value
    return change


def _drop_last_channel(part: str):
    def change(lineage):
        stats = lineage["normalization_stats"]["nav"][part]
        for key in ("mean", "std", "q01", "q99", "min", "max"):
            stats[key] = stats[key][:-1]
    return change


STATS_EDITS = {
    "a string": (_set_stat("action", "q99", 0, "abc"), "action.q99[0]", "not a number"),
    "a list in a list": (_set_stat("state", "mean", 1, [0.5]), "state.mean[1]", "not a number"),
    "a boolean": (_set_stat("action", "std", 2, True), "action.std[2]", "not a number"),
    "a string count": (lambda lineage: lineage["normalization_stats"]["nav"]["action"].update(count="many"),
                       "action.count", "an integer"),
    "a string frames": (lambda lineage: lineage["normalization_stats"]["nav"].update(frames="x"), "frames", "an integer"),
    "two action channels": (_drop_last_channel("action"), "2 action channels", "declares 3"),
    "two state channels": (_drop_last_channel("state"), "2 state channels", "declares 3"),
    "a ragged statistic": (lambda lineage: lineage["normalization_stats"]["nav"]["action"]["q01"].append(0.0),
                           "action.q01", "4 channels"),
}


@pytest.mark.parametrize("case", list(STATS_EDITS))
def test_bad_stats_in_a_lineage_are_one_line_naming_the_dataset_before_any_tensor_loads(nav_checkpoint, no_server,
                                                                                        monkeypatch, case):
    """A non-numeric stat gave a ValueError traceback from numpy; stats of another width than the embodiment's channels
    loaded, and ``uvla serve`` started, then refused every request ("these stats describe 2 channels")."""
    from unified_vla.cli.main import app
    from unified_vla.training import checkpoint
    from unified_vla.training.lineage import Lineage

    change, where, words = STATS_EDITS[case]
    _edit_json(nav_checkpoint / "lineage.json", change)
    re_record_digests(nav_checkpoint)
    with pytest.raises(ConfigError) as err:
        Lineage.from_file(nav_checkpoint / "lineage.json")
    message = str(err.value)
    assert "\n" not in message and err.value.field == "lineage.normalization_stats" and err.value.value == "nav"
    assert where in message and words in message and str(nav_checkpoint / "lineage.json") in message, message
    read = []
    monkeypatch.setattr(checkpoint, "_safetensors", lambda *args, **kwargs: read.append(args))
    line = _one_error_line(runner.invoke(app, ["serve", str(nav_checkpoint), "--device", "cpu"]))
    assert "'nav'" in line and where in line, line
    assert read == [] and no_server == [], "refused before any tensor was read"


# ---- --resume with another preset's training_state.pt ----------------------------------------------------------


@pytest.fixture(scope="module")
def workspace(tmp_path_factory) -> Path:
    return write_stage_workspace(tmp_path_factory.mktemp("faults2"))


def _stage(stage: str, out: Path, workspace: Path, *extra: str, **sets):
    return invoke_stage(runner, stage, out, workspace, *extra, **{"steps": 2, **sets})


def test_resume_with_another_presets_training_state_is_one_line_naming_both(workspace, tmp_path):
    """Was a ValueError traceback from ``optimizer.load_state_dict`` ("loaded state dict contains a parameter group
    that doesn't match the size of optimizer's group"); with --no-verify just the same."""
    ours, theirs = tmp_path / "qwen", tmp_path / "pi0"
    for out, preset in ((ours, "qwen-vla-tiny"), (theirs, "pi0-tiny")):
        made = _stage("t2a", out, workspace, "--preset", preset)
        assert made.exit_code == 0, made.output
    shutil.rmtree(list_checkpoints(ours)[-1])  # as if killed during its second save
    first = list_checkpoints(ours)[-1]
    shutil.copy(list_checkpoints(theirs)[0] / "training_state.pt", first / "training_state.pt")
    re_record_digests(first)
    for extra in ((), ("--no-verify",)):
        line = _one_error_line(_stage("t2a", ours, workspace, "--resume", *extra))
        assert str(first / "training_state.pt") in line and "'pi0-tiny'" in line and "'qwen-vla-tiny'" in line, line
    # a training state written before it recorded its preset: told apart by its parameter groups
    state = torch.load(first / "training_state.pt", weights_only=True)
    del state["preset"]
    torch.save(state, first / "training_state.pt")
    re_record_digests(first)
    line = _one_error_line(_stage("t2a", ours, workspace, "--resume"))
    assert str(first / "training_state.pt") in line and "another model" in line and "'qwen-vla-tiny'" in line, line
    assert [p.name for p in list_checkpoints(ours)] == ["step_00000001"]


def test_a_training_state_of_other_parameter_shapes_is_refused_before_anything_loads(tmp_path):
    """Same parameter count, other shapes (a wider layer): ``load_state_dict`` took it silently and the first
    optimiser step failed with a size-mismatch RuntimeError."""
    from unified_vla.training.checkpoint import CheckpointManager
    from unified_vla.training.lineage import Lineage
    from unified_vla.training.optim import build_optimizer, build_scheduler

    def parts(width: int):
        torch.manual_seed(0)
        model = torch.nn.Sequential(torch.nn.Linear(4, width), torch.nn.Linear(width, 1))
        optimizer = build_optimizer(model, lr=1e-2)
        model(torch.randn(2, 4)).sum().backward()
        optimizer.step()
        return model, optimizer, build_scheduler(optimizer, 0, 10)

    lineage = Lineage(stage="t2a", preset="qwen-vla-tiny", family="qwen-vla", size="tiny", step=0, parent=None,
                      config={}, mixture=None, normalization_stats={})
    wide, narrow = CheckpointManager(tmp_path / "wide").save(1, *parts(8), lineage), \
        CheckpointManager(tmp_path / "narrow").save(1, *parts(4), lineage)
    shutil.copy(wide / "training_state.pt", narrow / "training_state.pt")
    re_record_digests(narrow)
    model, optimizer, scheduler = parts(4)
    before = [v.clone() for state in optimizer.state.values() for v in state.values()]
    with pytest.raises(ConfigError) as err:
        load_checkpoint(narrow, model, optimizer, scheduler)
    message = str(err.value)
    assert "\n" not in message and str(narrow / "training_state.pt") in message and "[8, 4]" in message, message
    after = [v for state in optimizer.state.values() for v in state.values()]
    assert all(torch.equal(a, b) for a, b in zip(before, after, strict=True)), "nothing was loaded"


# ---- a full disk: checkpoint saves -----------------------------------------------------------------------------


def _toy_config(**changes):
    from unified_vla.training.config import validate_stage_config

    data = {"stage": "t2a", "preset": "qwen-vla-tiny", "mixture": "unused.yaml", "steps": 4, "batch_size": 4,
            "lr": 1e-2, "log_every": 1, "save_every": 2, "keep_last": 2, **changes}
    return validate_stage_config(data, source="test")


def _toy_train(run_dir: Path, resume: bool = False, **changes):
    from unified_vla.training.distributed import DistContext
    from unified_vla.training.lineage import Lineage
    from unified_vla.training.run import train_supervised

    model = ToyModel()
    run_dir.mkdir(parents=True, exist_ok=True)
    lineage = Lineage(stage="t2a", preset="qwen-vla-tiny", family="qwen-vla", size="tiny", step=0, parent=None,
                      config={}, mixture=None, normalization_stats={})
    return train_supervised(stage="t2a", config=_toy_config(**changes), run_dir=run_dir, model=model, wrapped=model,
                            batches=ToyBatches(), to_model_batch=lambda b: b, lineage=lineage, ctx=DistContext(),
                            resume=resume, progress=False)


def _fail_on_call(real, number: int, error: BaseException):
    """``real``, except that its ``number``-th call raises ``error`` after writing part of what it writes."""
    calls = []

    def write(*args, **kwargs):
        calls.append(args)
        if len(calls) == number:
            target = next((a for a in args if isinstance(a, (str, Path))), None)
            if target is not None:
                Path(target).write_bytes(b"\0" * 100)  # the part written before the disk filled up
            raise error
        return real(*args, **kwargs)

    return write


def _safetensor_error():
    from safetensors import SafetensorError

    return SafetensorError(f"Error while serializing: I/O error: {ENOSPC_TEXT} (os error 28)")


@pytest.mark.parametrize("where, error, free", [
    ("save_model", OSError(errno.ENOSPC, ENOSPC_TEXT), None),
    ("save_model", "safetensors", None),  # what safetensors raises on a full disk (measured on a 2 MB tmpfs)
    ("torch.save", RuntimeError("[enforce fail at inline_container.cc:672] . unexpected pos 704 vs 662"), 0),  # torch's
])
def test_a_checkpoint_save_on_a_full_disk_is_one_line_and_keeps_the_previous_checkpoint(tmp_path, monkeypatch, where,
                                                                                        error, free):
    """Was a SafetensorError traceback, with the half-written ``.tmp-step_*`` folder left in checkpoints/."""
    from unified_vla.training import checkpoint

    error = _safetensor_error() if error == "safetensors" else error
    if where == "save_model":
        monkeypatch.setattr(checkpoint, "save_model", _fail_on_call(checkpoint.save_model, 2, error))
    else:
        monkeypatch.setattr(checkpoint.torch, "save", _fail_on_call(torch.save, 2, error))
    if free is not None:  # torch.save says nothing of the disk: the free space left tells
        usage = shutil.disk_usage(tmp_path)
        monkeypatch.setattr(checkpoint.shutil, "disk_usage", lambda path: usage._replace(free=free))
    with pytest.raises(ConfigError) as err:
        _toy_train(tmp_path / "run")
    message = str(err.value)
    assert "\n" not in message and "step_00000004" in message and "free" in message, message
    assert ENOSPC_TEXT.lower() in message.lower() and "step_00000002" in message, message
    assert [p.name for p in list_checkpoints(tmp_path / "run")] == ["step_00000002"]
    assert not list((tmp_path / "run" / "checkpoints").glob(".tmp-*"))
    monkeypatch.undo()
    assert _toy_train(tmp_path / "run", resume=True).step == 4  # the kept checkpoint resumes


def test_another_error_during_a_save_keeps_its_traceback_but_leaves_no_temporary_folder(tmp_path, monkeypatch):
    from unified_vla.training import checkpoint

    monkeypatch.setattr(checkpoint, "save_model", _fail_on_call(checkpoint.save_model, 2, RuntimeError("a bug")))
    with pytest.raises(RuntimeError, match="a bug"):
        _toy_train(tmp_path / "run")
    assert not list((tmp_path / "run" / "checkpoints").glob(".tmp-*"))


def test_sft_checkpoint_save_on_a_full_disk_through_the_cli(workspace, tmp_path, monkeypatch):
    """The issue's case: ``uvla stage sft`` whose second checkpoint hits ENOSPC in safetensors."""
    from unified_vla.training import checkpoint

    monkeypatch.setattr(checkpoint, "save_model", _fail_on_call(checkpoint.save_model, 2, _safetensor_error()))
    out = tmp_path / "sft"
    line = _one_error_line(_stage("sft", out, workspace, "--branch", "teleop"))
    assert str(out / "checkpoints" / "step_00000002") in line and "free on" in line, line
    assert [p.name for p in list_checkpoints(out)] == ["step_00000001"]
    assert not list((out / "checkpoints").glob(".tmp-*"))
    load_checkpoint(list_checkpoints(out)[-1], training_state=False)  # intact: it verifies


def test_a_full_disk_anywhere_in_a_command_is_one_line_naming_the_file():
    """A write the library does not wrap (a metrics line, an eval result JSON) on a full disk: one line, not a
    traceback, naming the file and the free space."""
    import click
    import typer

    from unified_vla.cli._common import user_errors

    def command():
        raise OSError(errno.ENOSPC, ENOSPC_TEXT, "/tmp/run/metrics.jsonl")

    lines: list[str] = []
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr("unified_vla.cli._common.err_console.print", lambda text, **_: lines.append(str(text)))
        with pytest.raises((typer.Exit, click.exceptions.Exit)) as done:
            user_errors(command)()
    assert done.value.exit_code == 2 and len(lines) == 1, lines
    assert "/tmp/run/metrics.jsonl" in lines[0] and ENOSPC_TEXT in lines[0] and "free" in lines[0], lines


def test_ctrl_c_in_a_command_is_one_line_saying_what_is_kept():
    """Was a KeyboardInterrupt traceback (and, from `uvla stage rl`, one BrokenPipe per env worker)."""
    import click
    import typer

    from unified_vla.cli._common import EXIT_INTERRUPTED, user_errors

    def command():
        raise KeyboardInterrupt

    lines: list[str] = []
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr("unified_vla.cli._common.err_console.print", lambda text, **_: lines.append(str(text)))
        with pytest.raises((typer.Exit, click.exceptions.Exit)) as done:
            user_errors(command)()
    assert done.value.exit_code == EXIT_INTERRUPTED == 130 and len(lines) == 1, lines
    assert "interrupted" in lines[0] and "--resume" in lines[0], lines


# ---- a full disk: collect --------------------------------------------------------------------------------------


def _files(root: Path) -> dict:
    return {p.relative_to(root): p.read_bytes() for p in root.rglob("*") if p.is_file()}


def _enospc(path: Path) -> OSError:
    return OSError(errno.ENOSPC, ENOSPC_TEXT, str(path))


def test_collect_on_a_full_disk_is_one_line_and_leaves_nothing_behind(tmp_path, monkeypatch):
    """Was an OSError traceback; the fresh collection's folder is removed, the free space named."""
    from unified_vla.data import collect as collect_module

    root = tmp_path / "nav"
    monkeypatch.setattr(collect_module, "_write_episode",
                        _fail_on_call(collect_module._write_episode, 2, _enospc(tmp_path / "x.png")))
    with pytest.raises(ConfigError) as err:
        collect_module.collect("uvla/MobileNav-v0", 2, root)
    message = str(err.value)
    assert "\n" not in message and str(root) in message and "free on" in message and ENOSPC_TEXT in message, message
    assert not root.exists() and not list(tmp_path.glob(".nav.uvla-*"))


def test_collect_append_on_a_full_disk_keeps_the_episodes(tmp_path, monkeypatch):
    from unified_vla.cli.main import app
    from unified_vla.data import collect as collect_module

    root = tmp_path / "nav"
    collect_module.collect("uvla/MobileNav-v0", 1, root)
    before = _files(root)
    monkeypatch.setattr(collect_module, "_write_episode",
                        _fail_on_call(collect_module._write_episode, 1, _enospc(tmp_path / "x.parquet")))
    line = _one_error_line(runner.invoke(app, ["collect", "--env", "uvla/MobileNav-v0", "-n", "2", "--out", str(root),
                                               "--append"]))
    assert str(root) in line and "free on" in line and "unchanged" in line, line
    assert _files(root) == before and not list(tmp_path.glob(".nav.uvla-*"))


def test_collect_append_whose_copy_fills_the_disk_removes_the_copy(tmp_path, monkeypatch):
    """The append's copy of the dataset was made outside the clean-up: a full disk left ``.nav.uvla-append-*``."""
    from unified_vla.data import collect as collect_module

    root = tmp_path / "nav"
    collect_module.collect("uvla/MobileNav-v0", 1, root)
    before = _files(root)
    real, depth = shutil.copytree, []

    def copy_then_fill(source, target, *args, **kwargs):  # copytree calls itself for each sub-folder
        depth.append(source)
        try:
            real(source, target, *args, **kwargs)
        finally:
            depth.pop()
        if not depth:  # the whole copy made, then the disk is full: what copytree raises
            raise shutil.Error([(str(source), str(target), f"[Errno 28] {ENOSPC_TEXT}")])

    monkeypatch.setattr(collect_module.shutil, "copytree", copy_then_fill)
    with pytest.raises(ConfigError) as err:
        collect_module.collect("uvla/MobileNav-v0", 1, root, append=True)
    assert str(root) in str(err.value) and "free on" in str(err.value), str(err.value)
    assert _files(root) == before and not list(tmp_path.glob(".nav.uvla-*"))


# ---- resume: metrics.jsonl holds each step once ----------------------------------------------------------------


def _metric_steps(run: Path) -> list[int]:
    return [json.loads(line)["step"] for line in (run / "metrics.jsonl").read_text().splitlines()]


def test_a_supervised_resume_drops_the_metrics_rows_past_its_checkpoint(tmp_path):
    """Killed after logging steps 3 and 4 but before step 4's checkpoint was in place: the resume from step 2 logged
    3 and 4 again (``metrics.jsonl`` read 1, 2, 3, 4, 3, 4)."""
    run = tmp_path / "run"
    _toy_train(run)
    shutil.rmtree(list_checkpoints(run)[-1])
    _toy_train(run, resume=True)
    assert _metric_steps(run) == [1, 2, 3, 4]


def test_truncate_metrics_keeps_the_rows_up_to_the_step_and_drops_a_torn_line(tmp_path):
    from unified_vla.training.metrics import truncate_metrics

    rows = [json.dumps({"step": s, "loss": 0.5}) for s in (0, 1, 2, 3)]
    (tmp_path / "metrics.jsonl").write_text("\n".join(rows) + '\n{"step": 4, "lo')
    assert truncate_metrics(tmp_path, 2) == 2
    assert (tmp_path / "metrics.jsonl").read_text() == "\n".join(rows[:3]) + "\n"
    assert truncate_metrics(tmp_path, 2) == 0 and truncate_metrics(tmp_path / "none", 2) == 0


def test_an_rl_resume_logs_each_iteration_once(tiny_nav_sft, tmp_path):
    """The issue: RL ``--resume`` after a SIGKILL during iteration 3's save logged iteration 3 twice."""
    from unified_vla.rl.config import shipped_rl_config
    from unified_vla.training.stage_scripts import load_stage_module

    config = shipped_rl_config("qwen-vla-tiny", {
        "env": "uvla/MobileNav-v0", "num_envs": 2, "iterations": 3, "rollout_chunks": 2, "epochs": 1,
        "minibatch_size": 4, "eval_episodes": 1, "eval_num_envs": 1, "eval_every": 10, "save_every": 2,
        "value_warmup_iterations": 1})
    rl = load_stage_module("rl").main
    run = tmp_path / "rl"
    rl(config, run, init=str(tiny_nav_sft), progress=False)
    assert _metric_steps(run) == [0, 1, 2, 3]
    shutil.rmtree(list_checkpoints(run)[-1])  # killed while iteration 3's checkpoint was written
    rl(config, run, init=str(tiny_nav_sft), resume=True, progress=False)
    assert _metric_steps(run) == [0, 1, 2, 3]


# ---- found by the config fuzz (tests/test_faults.py), outside this change ------------------------------------------


@pytest.mark.parametrize("stage", ["t2a", "rl"])
def test_a_thread_count_torch_cannot_take_is_refused_by_the_config(stage):
    from unified_vla.rl.config import shipped_rl_config
    from unified_vla.training.config import shipped_stage_config

    with pytest.raises(ConfigError) as err:
        if stage == "rl":
            shipped_rl_config("qwen-vla-tiny", {"threads": 2**31})
        else:
            shipped_stage_config(stage, "qwen-vla-tiny", {"threads": 2**31})
    assert err.value.field == "threads"


@pytest.mark.parametrize("total_frames", [10**16, 1000, 3])  # MemoryError (416 PiB) / IndexError / 5 frames unused
def test_a_total_frames_that_disagrees_with_the_data_is_refused_naming_it(workspace, tmp_path, total_frames):
    from unified_vla.data.loader import open_mixture

    root = Path(shutil.copytree(workspace / "base", tmp_path / "base"))
    _edit_json(root / "meta" / "info.json", lambda info: info.update(total_frames=total_frames))
    (tmp_path / "m.yaml").write_text(f"name: m\ndescription: x\ndatasets:\n  - {{path: {root}, weight: 1.0, "
                                     "stages: [sft]}\n")
    with pytest.raises(ConfigError) as err:
        source = open_mixture(tmp_path / "m.yaml", with_images=False).sources[0]
        source.sample(len(source) - 1)
    assert "total_frames" in str(err.value)
