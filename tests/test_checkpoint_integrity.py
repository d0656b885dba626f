"""Checkpoint integrity (issue 38, must-fix 7): the sha256 of every checkpoint file is recorded at save and checked
at load, so a flipped bit, an edited lineage or a deleted digest is refused naming the file; ``--no-verify`` (Python:
``verify=False``) is the escape hatch, also for checkpoints written before the record existed.

Each test failed on the code before the change: there a flipped exponent bit in ``model.safetensors`` loaded,
predicted and resumed, and deleting ``lineage_sha256`` from ``trainer_state.json`` switched the lineage check off.
"""

from __future__ import annotations

import json
import math
import struct
from pathlib import Path

import pytest
import torch
from torch import nn
from conftest import invoke_stage, write_stage_workspace
from toy_training import toy_train
from typer.testing import CliRunner

from unified_vla.errors import ConfigError
from unified_vla.training.checkpoint import (
    LINEAGE_KEY,
    MANIFEST,
    CheckpointManager,
    ChecksumMismatch,
    DamagedCheckpoint,
    UnverifiedCheckpoint,
    list_checkpoints,
    load_checkpoint,
    verification,
    verify_lineage,
)
from unified_vla.training.ema import EMA
from unified_vla.training.lineage import Lineage, sha256_file
from unified_vla.training.optim import build_optimizer, build_scheduler

runner = CliRunner()


class Toy(nn.Module):
    def __init__(self, width: int = 16) -> None:
        super().__init__()
        self.net = nn.Sequential(nn.Linear(6, width), nn.GELU(), nn.Linear(width, 3))


def _lineage(stats: dict | None = None) -> Lineage:
    return Lineage(stage="t2a", preset="qwen-vla-tiny", family="qwen-vla", size="tiny", step=0, parent=None,
                   config={"lr": 1e-3}, mixture=None,
                   normalization_stats=stats if stats is not None else {"nav": {"action": {"mean": [0.5, 1.5]}}})


def _parts(width: int = 16):
    torch.manual_seed(0)
    model = Toy(width)
    optimizer = build_optimizer(model, lr=1e-2)
    return model, optimizer, build_scheduler(optimizer, warmup_steps=0, total_steps=10)


def _save(run: Path, step: int = 1, ema: bool = False, **kwargs) -> Path:
    model, optimizer, scheduler = _parts()
    return CheckpointManager(run, **kwargs).save(step, model, optimizer, scheduler, _lineage(),
                                                 trainer_state={"data": {"position": 8}},
                                                 ema=EMA(model) if ema else None)


def flip_exponent_bit(file: Path, mask: int = 0x40, byte: int = 3) -> str:
    """Flip the top exponent bit of the first float32 weight with 0 < |w| < 1 (it becomes ~1e38 x larger, still
    finite: it loads without any error); ``mask=1, byte=0`` flips its lowest mantissa bit instead. Returns the
    tensor's name."""
    data = bytearray(file.read_bytes())
    (size,) = struct.unpack("<Q", data[:8])
    header = json.loads(data[8:8 + size])
    for name, info in header.items():
        if name == "__metadata__" or info["dtype"] != "F32":
            continue
        start, end = (8 + size + offset for offset in info["data_offsets"])
        for at in range(start, end, 4):
            (value,) = struct.unpack("<f", data[at:at + 4])
            if 0 < abs(value) < 1:
                data[at + byte] ^= mask
                (flipped,) = struct.unpack("<f", data[at:at + 4])
                assert flipped != value and math.isfinite(flipped)
                file.write_bytes(bytes(data))
                return name
    raise AssertionError(f"no float32 weight in (0, 1) in {file}")


def _edit_json(file: Path, change) -> None:
    data = json.loads(file.read_text())
    change(data)
    file.write_text(json.dumps(data, indent=2))


def _one_line(err: pytest.ExceptionInfo) -> str:
    message = str(err.value)
    assert "\n" not in message, message
    return message


# ---- save: a manifest of every file ---------------------------------------------------------------------------


def test_save_records_the_sha256_and_size_of_every_file_it_wrote(tmp_path):
    path = _save(tmp_path, ema=True)
    manifest = json.loads((path / MANIFEST).read_text())
    written = {p.name for p in path.iterdir()} - {MANIFEST, "lineage.json"}  # lineage.json: by its content digest
    assert set(manifest["files"]) == written == {"model.safetensors", "ema.safetensors", "training_state.pt",
                                                 "trainer_state.json"}
    for name, record in manifest["files"].items():
        assert record == {"sha256": sha256_file(path / name), "bytes": (path / name).stat().st_size}
    assert not list(path.parent.glob(".tmp-*"))


def test_a_normal_round_trip_verifies_and_a_reindented_lineage_still_passes(tmp_path):
    path = _save(tmp_path)
    model, optimizer, scheduler = _parts()
    meta, _ = load_checkpoint(tmp_path, model, optimizer, scheduler)
    assert meta.step == 1 and meta.trainer_state["data"] == {"position": 8}
    _edit_json(path / "lineage.json", lambda data: None)  # the same content, another layout
    load_checkpoint(path, Toy(), training_state=False)
    verify_lineage(path)


# ---- load: refused, naming the file ----------------------------------------------------------------------------


def test_a_flipped_bit_in_the_weights_is_refused_naming_the_file(tmp_path):
    path = _save(tmp_path)
    flip_exponent_bit(path / "model.safetensors")
    model = Toy()
    before = {k: v.clone() for k, v in model.state_dict().items()}
    with pytest.raises(ChecksumMismatch) as err:
        load_checkpoint(path, model, training_state=False)
    line = _one_line(err)
    assert str(path / "model.safetensors") in line and "sha256" in line and "--no-verify" in line
    assert all(torch.equal(before[k], v) for k, v in model.state_dict().items()), "nothing was loaded"


def test_a_deleted_lineage_digest_is_refused(tmp_path):
    """The issue: without ``lineage_sha256`` the lineage edit check was off (stats x10 changed predictions)."""
    path = _save(tmp_path)

    def tenfold(data):
        data["normalization_stats"]["nav"]["action"]["mean"] = [10 * v for v in data["normalization_stats"]["nav"]["action"]["mean"]]

    _edit_json(path / "lineage.json", tenfold)
    _edit_json(path / "trainer_state.json", lambda data: data.pop(LINEAGE_KEY))
    with pytest.raises(ChecksumMismatch) as err:
        load_checkpoint(path, training_state=False)
    assert str(path / "trainer_state.json") in _one_line(err)
    with pytest.raises(ConfigError) as err:  # the lineage check alone: a missing digest counts as a mismatch
        verify_lineage(path)
    assert LINEAGE_KEY in _one_line(err) and str(path / "trainer_state.json") in str(err.value)


def test_edited_stats_in_the_lineage_are_refused(tmp_path):
    path = _save(tmp_path)
    _edit_json(path / "lineage.json", lambda data: data["normalization_stats"]["nav"]["action"].update(mean=[5.0, 15.0]))
    with pytest.raises(ChecksumMismatch) as err:
        load_checkpoint(path, Toy(), training_state=False)
    line = _one_line(err)
    assert "was edited" in line and str(path / "lineage.json") in line


def test_a_checkpoint_without_a_manifest_is_refused_saying_how_to_proceed(tmp_path, capsys):
    """What every checkpoint written before this change looks like."""
    path = _save(tmp_path)
    (path / MANIFEST).unlink()
    with pytest.raises(UnverifiedCheckpoint) as err:
        load_checkpoint(path, Toy(), training_state=False)
    line = _one_line(err)
    assert str(path / MANIFEST) in line and "--no-verify" in line and "verify=False" in line
    model = Toy()
    meta, _ = load_checkpoint(path, model, training_state=False, verify=False)
    assert meta.step == 1
    with verification(False):
        load_checkpoint(path, Toy(), training_state=False)
    assert f"{path}: loaded without verifying" in capsys.readouterr().err


def test_no_verify_loads_a_changed_checkpoint(tmp_path):
    path = _save(tmp_path)
    name = flip_exponent_bit(path / "model.safetensors")
    model = Toy()
    with verification(False):
        load_checkpoint(path, model, training_state=False)
    assert dict(model.named_parameters())[name].abs().max() > 1e30  # the changed weights, loaded as asked
    with pytest.raises(ChecksumMismatch):  # the setting ends with its block
        load_checkpoint(path, Toy(), training_state=False)


def test_a_weights_file_the_save_did_not_write_or_a_missing_one_is_refused(tmp_path):
    """An ``ema.safetensors`` copied in switches ``load_policy`` to other weights; one deleted switches it back."""
    plain = _save(tmp_path / "plain")
    with_ema = _save(tmp_path / "ema", ema=True)
    (plain / "ema.safetensors").write_bytes((with_ema / "ema.safetensors").read_bytes())
    with pytest.raises(ChecksumMismatch) as err:
        load_checkpoint(plain, Toy(), training_state=False)
    assert str(plain / "ema.safetensors") in _one_line(err) and "not written" in str(err.value)
    (with_ema / "ema.safetensors").unlink()
    with pytest.raises(ChecksumMismatch) as err:
        load_checkpoint(with_ema, Toy(), training_state=False)
    assert str(with_ema / "ema.safetensors") in _one_line(err) and "missing" in str(err.value)


def test_training_state_is_checked_when_it_is_loaded_and_only_then(tmp_path):
    path = _save(tmp_path)
    with open(path / "training_state.pt", "r+b") as handle:  # same size, one byte changed
        handle.seek(-1, 2)
        last = handle.read(1)
        handle.seek(-1, 2)
        handle.write(bytes([last[0] ^ 1]))
    load_checkpoint(path, Toy(), training_state=False)  # eval and --init never open it
    model, optimizer, scheduler = _parts()
    with pytest.raises(DamagedCheckpoint) as err:
        load_checkpoint(path, model, optimizer, scheduler)
    assert str(path / "training_state.pt") in _one_line(err)


def test_resume_falls_back_past_a_changed_checkpoint_and_refuses_when_none_is_left(tmp_path, capsys):
    for step in (1, 2):
        _save(tmp_path, step=step)
    newest = list_checkpoints(tmp_path)[-1]
    flip_exponent_bit(newest / "model.safetensors")
    meta, _ = load_checkpoint(tmp_path, *_parts())
    assert meta.step == 1
    err = capsys.readouterr().err
    assert "skipped: step_00000002 (model.safetensors" in err and "sha256" in err
    flip_exponent_bit(list_checkpoints(tmp_path)[0] / "model.safetensors")
    with pytest.raises(DamagedCheckpoint, match="no older intact checkpoint"):
        load_checkpoint(tmp_path, *_parts())


# ---- checked before any tensor is loaded (also with --no-verify) --------------------------------------------------


def test_weights_of_another_model_are_one_line_before_any_tensor_is_loaded(tmp_path):
    model, optimizer, scheduler = _parts(width=32)  # another "preset": other shapes
    path = CheckpointManager(tmp_path).save(1, model, optimizer, scheduler, _lineage())
    target = Toy()
    before = {k: v.clone() for k, v in target.state_dict().items()}
    with pytest.raises(ConfigError) as err:
        load_checkpoint(path, target, training_state=False, verify=False)
    line = _one_line(err)
    assert str(path / "model.safetensors") in line and "3 tensors of other shapes" in line
    assert "'net.0.bias' [32] here, [16] in the model" in line
    assert all(torch.equal(before[k], v) for k, v in target.state_dict().items())


def test_an_ema_file_of_another_model_is_one_line(tmp_path):
    """Before: ``load_policy`` raised a bare ``KeyError`` copying its tensors into the model."""
    path = _save(tmp_path / "a", ema=True)
    other, optimizer, scheduler = _parts(width=32)
    theirs = CheckpointManager(tmp_path / "b").save(1, other, optimizer, scheduler, _lineage(), ema=EMA(other))
    from safetensors.torch import load_file, save_file

    renamed = {f"other.{k}": v for k, v in load_file(str(theirs / "ema.safetensors")).items()}
    save_file(renamed, str(path / "ema.safetensors"))
    with pytest.raises(ConfigError) as err:
        load_checkpoint(path, Toy(), training_state=False, verify=False)
    assert str(path / "ema.safetensors") in _one_line(err) and "other.net.0.weight" in str(err.value)


def _toy_train(run_dir: Path, resume: bool, **changes):
    return toy_train(run_dir, _lineage({}), resume=resume, **{"steps": 4, **changes})


@pytest.mark.parametrize("field, change", [("data", lambda d: d.pop("data")),
                                           ("train_seconds", lambda d: d.update(train_seconds="fast"))])
def test_resume_with_a_bad_trainer_state_field_is_one_line_naming_it(tmp_path, field, change):
    _toy_train(tmp_path, resume=False, steps=2)
    state = list_checkpoints(tmp_path)[-1] / "trainer_state.json"
    _edit_json(state, change)
    with pytest.raises(ChecksumMismatch):
        _toy_train(tmp_path, resume=True)
    with verification(False), pytest.raises(ConfigError) as err:
        _toy_train(tmp_path, resume=True)
    line = _one_line(err)
    assert field in line and str(state) in line


# ---- the commands: eval, serve, stage --init / --resume refuse, and take --no-verify -----------------------------


@pytest.fixture(scope="module")
def workspace(tmp_path_factory) -> Path:
    return write_stage_workspace(tmp_path_factory.mktemp("integrity"))


def _stage(stage: str, out: Path, workspace: Path, *extra: str, **sets):
    return invoke_stage(runner, stage, out, workspace, *extra, **{"steps": 1, **sets})


def _error_line(result) -> str:
    lines = [line for line in result.stderr.splitlines() if line.strip() and not line.startswith("warning:")]
    assert result.exit_code == 2 and len(lines) == 1 and lines[0].startswith("error:"), result.output
    return lines[0]


@pytest.fixture(scope="module")
def flipped_run(workspace, tmp_path_factory) -> Path:
    """A 2-step T2A run of qwen-vla-tiny (checkpoints at steps 1 and 2), each with one flipped bit in its weights
    (the lowest mantissa bit: the weights still train and evaluate)."""
    out = tmp_path_factory.mktemp("flipped") / "t2a"
    result = _stage("t2a", out, workspace, steps=2)
    assert result.exit_code == 0, result.output
    for checkpoint in list_checkpoints(out):
        flip_exponent_bit(checkpoint / "model.safetensors", mask=1, byte=0)
    return out


def test_eval_refuses_a_changed_checkpoint_and_no_verify_evaluates_it(flipped_run, tmp_path, monkeypatch):
    from unified_vla.cli.main import app
    from unified_vla.evaluation import runner as eval_runner

    weights = list_checkpoints(flipped_run)[-1] / "model.safetensors"
    args = ["eval", str(flipped_run), "--env", "uvla/MobileNav-v0", "--episodes", "1", "--out", str(tmp_path / "r.json")]
    assert str(weights) in _error_line(runner.invoke(app, args))
    seen = []

    def evaluate(policy, env, episodes, **kwargs):  # the episodes themselves are not what this tests
        seen.append(policy)
        return {"env": env, "split": "train", "episodes": 0, "success_rate": 0.0, "ci95": [0.0, 1.0],
                "per_instruction": {}}

    monkeypatch.setattr(eval_runner, "evaluate", evaluate)
    result = runner.invoke(app, [*args, "--no-verify"])
    assert result.exit_code == 0, result.output
    assert len(seen) == 1 and "loaded without verifying" in result.stderr


def test_serve_refuses_a_changed_checkpoint_and_no_verify_serves_it(flipped_run, monkeypatch):
    from unified_vla.cli.main import app
    from unified_vla.serving import server

    weights = list_checkpoints(flipped_run)[-1] / "model.safetensors"
    served = []

    class Server:
        def __init__(self, policy, **kwargs):
            served.append(policy)

        def serve_forever(self, ready):
            pass

    monkeypatch.setattr(server, "PolicyServer", Server)
    assert str(weights) in _error_line(runner.invoke(app, ["serve", str(flipped_run), "--device", "cpu"]))
    assert served == []
    result = runner.invoke(app, ["serve", str(flipped_run), "--device", "cpu", "--no-verify"])
    assert result.exit_code == 0, result.output
    assert len(served) == 1


def test_stage_init_and_resume_refuse_a_changed_checkpoint_and_take_no_verify(flipped_run, workspace, tmp_path):
    import shutil

    weights = list_checkpoints(flipped_run)[-1] / "model.safetensors"
    assert str(weights) in _error_line(_stage("cpt", tmp_path / "cpt", workspace, "--init", str(flipped_run)))
    assert not list_checkpoints(tmp_path / "cpt")
    result = _stage("cpt", tmp_path / "cpt", workspace, "--init", str(flipped_run), "--no-verify")
    assert result.exit_code == 0, result.output
    assert [p.name for p in list_checkpoints(tmp_path / "cpt")] == ["step_00000001"]

    run = tmp_path / "t2a"  # killed after its first checkpoint, which has a flipped bit
    shutil.copytree(flipped_run, run)
    shutil.rmtree(list_checkpoints(run)[-1])
    assert "no older intact checkpoint" in _error_line(_stage("t2a", run, workspace, "--resume", steps=2))
    result = _stage("t2a", run, workspace, "--resume", "--no-verify", steps=2)
    assert result.exit_code == 0, result.output
    assert [p.name for p in list_checkpoints(run)] == ["step_00000001", "step_00000002"]
    load_checkpoint(list_checkpoints(run)[-1], training_state=False)  # what it saved is verified again


def test_a_lineage_edited_to_another_preset_is_refused_before_any_tensor_is_loaded(flipped_run, tmp_path):
    """Verified: the edit is refused; with ``verify=False``: the weights' header is refused against the model the
    edited preset builds (before: a multi-line RuntimeError from safetensors)."""
    import shutil

    from unified_vla.policy import Policy

    checkpoint = tmp_path / "step"
    shutil.copytree(list_checkpoints(flipped_run)[-1], checkpoint)
    _edit_json(checkpoint / "lineage.json", lambda data: data.update(preset="pi0-tiny", family="pi0"))
    with pytest.raises(ChecksumMismatch, match="was edited"):
        Policy.from_checkpoint(checkpoint)
    with pytest.raises(ConfigError) as err:
        Policy.from_checkpoint(checkpoint, verify=False)
    line = _one_line(err)
    assert str(checkpoint / "model.safetensors") in line and "preset 'pi0-tiny'" in line and "nothing was loaded" in line
