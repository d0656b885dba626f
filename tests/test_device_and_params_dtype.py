"""Device and dtype as configuration (issue 37, part 1): ``--device`` on stages and eval, ``params_dtype`` per group.

What must hold on this CPU-only machine:
- ``--device cpu`` trains a stage and evaluates a checkpoint; ``--device cuda`` (no GPU here) and a typo are one
  ``error:`` line naming ``--device`` and the value, before any data, weights or run folder are touched;
- ``params_dtype`` is a stage-config field per module group (vlm / expert / heads), its bad values named;
- qwen-vla-tiny and pi0-tiny with their VLM in bf16 beside an fp32 expert: the loss on the same batch and weights
  is within ``BF16_VLM_RTOL`` of the all-fp32 loss, an AdamW step trains every group and keeps each dtype, and
  ``Policy.predict`` returns the fp32 chunk un-normalised (float64 native actions, the documented contract).
"""

from __future__ import annotations

import copy
import json

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from unified_vla.errors import ConfigError

runner = CliRunner()
PRESETS = ("qwen-vla-tiny", "pi0-tiny")
# A bf16 VLM rounds its weights and activations to 8 mantissa bits (~0.4% each); the flow loss is a mean over
# thousands of cells. Measured: 2.6e-5 (qwen-vla-tiny), 4.1e-6 (pi0-tiny) relative; the bound leaves room for
# real weights, whose VLM states matter more to the expert than a random-init tiny VLM's.
BF16_VLM_RTOL = 1e-2


def _no_gpu(monkeypatch):
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    monkeypatch.setattr(torch.cuda, "device_count", lambda: 0)


def _error_line(result) -> str:
    lines = [line for line in result.output.splitlines() if line.strip()]
    assert result.exit_code == 2, result.output
    assert len(lines) == 1 and lines[0].startswith("error:"), result.output
    return lines[0]


# ---- --device -------------------------------------------------------------------------------------------------
def test_resolve_device_picks_auto_and_refuses_what_is_not_here(monkeypatch):
    from unified_vla.devices import rank_device, resolve_device

    _no_gpu(monkeypatch)
    assert resolve_device(None) == resolve_device("auto") == "cpu"
    assert resolve_device("cpu") == "cpu"
    for device, words in (("cuda", "no CUDA GPU"), ("cuda:0", "no CUDA GPU"), ("gpu", "not a torch device"),
                          ("meta", "cpu, cuda")):
        with pytest.raises(ConfigError, match=words) as err:
            resolve_device(device)
        assert err.value.field == "--device" and err.value.value == device
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    monkeypatch.setattr(torch.cuda, "device_count", lambda: 2)
    assert resolve_device("auto") == "cuda" and resolve_device("cuda:1") == "cuda:1"
    with pytest.raises(ConfigError, match="2 CUDA devices"):
        resolve_device("cuda:2")
    assert rank_device("cuda", 1) == "cuda:1" and rank_device("cpu", 1) == "cpu"


@pytest.mark.parametrize("stage", ["t2a", "cpt", "sft"])
@pytest.mark.parametrize("device, words", [("cuda", "no CUDA GPU is available here"), ("tpu", "not a torch device")])
def test_a_stage_on_a_device_this_machine_lacks_is_one_line(stage, device, words, tmp_path, monkeypatch):
    from unified_vla.cli.main import app

    _no_gpu(monkeypatch)
    out = tmp_path / "run"
    line = _error_line(runner.invoke(app, ["stage", stage, "--out", str(out), "--device", device,
                                           "--mixture", str(tmp_path / "missing.yaml")]))
    assert "field '--device'" in line and repr(device) in line and words in line, line
    assert not out.exists()  # refused before the config, the mixture (missing here) or the run folder


def test_eval_on_a_device_this_machine_lacks_is_one_line(tmp_path, monkeypatch):
    from unified_vla.cli.main import app

    _no_gpu(monkeypatch)
    line = _error_line(runner.invoke(app, ["eval", str(tmp_path / "no-checkpoint"), "--env", "uvla/MobileNav-v0",
                                           "--device", "cuda"]))
    assert "field '--device'" in line and "'cuda'" in line and "no CUDA GPU" in line, line
    line = _error_line(runner.invoke(app, ["eval", str(tmp_path), "--env", "uvla/MobileNav-v0", "--device", "cpu",
                                           "--server", "ws://127.0.0.1:1"]))
    assert "field '--device'" in line and "server's own --device" in line, line


def test_a_stage_trains_and_a_checkpoint_evaluates_with_device_cpu(tmp_path, tiny_nav_sft, monkeypatch):
    from conftest import invoke_stage, write_stage_workspace

    from unified_vla.cli.main import app
    from unified_vla.training.checkpoint import list_checkpoints

    _no_gpu(monkeypatch)  # what --device auto would pick here anyway; cuda never enters
    workspace = write_stage_workspace(tmp_path / "ws")
    result = invoke_stage(runner, "t2a", tmp_path / "t2a", workspace, "--device", "cpu", "--set", "params_dtype.vlm=bf16")
    assert result.exit_code == 0, result.output
    assert "t2a done: step 1" in result.output
    with open(list_checkpoints(tmp_path / "t2a")[-1] / "model.safetensors", "rb") as f:  # the frozen VLM stored bf16
        header = json.loads(f.read(int.from_bytes(f.read(8), "little")))
    dtypes: dict[str, set[str]] = {}
    for key, value in header.items():
        if key != "__metadata__":
            dtypes.setdefault("vlm" if key.startswith("vlm.") else "rest", set()).add(value["dtype"])
    assert dtypes == {"vlm": {"BF16"}, "rest": {"F32"}}
    out = tmp_path / "eval.json"
    result = runner.invoke(app, ["eval", str(tiny_nav_sft), "--env", "uvla/MobileNav-v0", "--episodes", "1",
                                 "--device", "cpu", "--out", str(out)])
    assert result.exit_code == 0, result.output
    assert out.is_file()


def test_batches_follow_the_device_the_model_is_on():
    from unified_vla.training.run import to_device

    batch = {"actions": torch.zeros(2, 3), "names": ["a", "b"]}
    assert to_device(batch, torch.device("cpu")) is batch  # the loader's CPU batches: nothing to move
    moved = to_device(batch, torch.device("meta"))  # (any other device: meta stands for cuda here)
    assert moved["actions"].device.type == "meta" and moved["names"] == ["a", "b"]


# ---- params_dtype per module group -----------------------------------------------------------------------------
def test_params_dtype_is_a_stage_config_field_per_group():
    from unified_vla.training.config import shipped_stage_config

    config = shipped_stage_config("cpt", "qwen-vla-tiny")
    assert config.params_dtype.model_dump() == {"vlm": "fp32", "expert": "fp32", "heads": "fp32"}
    changed = shipped_stage_config("t2a", "pi0-tiny", {"params_dtype.vlm": "bf16"})
    assert changed.params_dtype.model_dump() == {"vlm": "bf16", "expert": "fp32", "heads": "fp32"}
    whole = shipped_stage_config("t2a", "pi0-tiny", {"params_dtype": {"vlm": "bf16", "heads": "bf16"}})
    assert whole.params_dtype.heads == "bf16" and whole.params_dtype.expert == "fp32"
    with pytest.raises(ConfigError, match="params_dtype.vlm") as err:
        shipped_stage_config("t2a", "pi0-tiny", {"params_dtype.vlm": "fp16"})
    assert err.value.value == "fp16"
    with pytest.raises(ConfigError, match="params_dtype.value"):
        shipped_stage_config("t2a", "pi0-tiny", {"params_dtype.value": "bf16"})


def _model_and_batch(name: str, batch_size: int = 3):
    """An fp32 model (expert gates perturbed: adaLN-Zero would leave most expert gradients 0) and a batch carrying
    its own noise / tau, so every pass sees the same draws."""
    from unified_vla.models.fake import fake_samples
    from unified_vla.models.modeling import build_model
    from unified_vla.presets import get_preset

    torch.manual_seed(0)
    model = build_model(get_preset(name)).train()
    g = torch.Generator().manual_seed(1)
    with torch.no_grad():
        for param_name, param in model.named_parameters():
            if not param_name.startswith("vlm."):
                param.add_(torch.randn(param.shape, generator=g) * 0.05)
    batch = model.processor()(fake_samples(model.preset, batch_size, seed=0))
    draws = model.preset.flow.noise_samples
    batch["noise"] = torch.randn((draws * batch_size, *batch["actions"].shape[1:]), generator=g)
    batch["tau"] = torch.rand(draws * batch_size, generator=g)
    return model, batch


@pytest.mark.parametrize("name", PRESETS)
def test_a_bf16_vlm_beside_an_fp32_expert_trains_near_the_fp32_loss(name):
    from unified_vla.training.optim import build_optimizer

    fp32, batch = _model_and_batch(name)
    mixed = copy.deepcopy(fp32)
    mixed.set_params_dtype({"vlm": torch.bfloat16})  # the same weights, the VLM's rounded to bf16
    assert mixed.group_dtypes() == {"vlm": torch.bfloat16, "expert": torch.float32, "heads": torch.float32}
    with torch.no_grad():
        reference = float(fp32.compute_loss(batch)[0])
        with torch.autocast("cpu", dtype=torch.bfloat16):  # under autocast too (its fp32 islands meet bf16 weights)
            assert float(mixed.compute_loss(batch)[0]) == pytest.approx(reference, rel=2 * BF16_VLM_RTOL)
    optimizer = build_optimizer(mixed, 1e-3, 0.01)
    before = {n: p.detach().clone() for n, p in mixed.named_parameters()}
    loss, _ = mixed.compute_loss(batch)  # no autocast: every boundary cast is the model's own
    assert loss.dtype == torch.float32
    assert float(loss.detach()) == pytest.approx(reference, rel=BF16_VLM_RTOL)
    loss.backward()
    grads = {n: p.grad for n, p in mixed.named_parameters() if p.grad is not None}
    assert all(torch.isfinite(g).all() for g in grads.values())
    assert {mixed.module_group(n) for n in grads} == {"vlm", "expert", "heads"}  # gradients cross the boundary
    optimizer.step()
    moved = {mixed.module_group(n) for n, p in mixed.named_parameters() if not torch.equal(p, before[n])}
    assert moved == {"vlm", "expert", "heads"}
    assert mixed.group_dtypes() == {"vlm": torch.bfloat16, "expert": torch.float32, "heads": torch.float32}
    with torch.no_grad():
        assert float(mixed.compute_loss(batch)[0]) < float(loss)  # the step trained


@pytest.mark.parametrize("name", PRESETS)
def test_each_group_alone_in_bf16_runs(name):
    fp32, batch = _model_and_batch(name, batch_size=2)
    with torch.no_grad():
        reference = float(fp32.compute_loss(batch)[0])
        for group in ("expert", "heads"):
            model = copy.deepcopy(fp32)
            model.set_params_dtype({group: torch.bfloat16})
            assert model.group_dtype(group) == torch.bfloat16
            assert float(model.compute_loss(batch)[0]) == pytest.approx(reference, rel=2e-2), group
    with pytest.raises(ConfigError, match="module groups"):
        fp32.set_params_dtype({"decoder": torch.bfloat16})


@pytest.mark.parametrize("name", PRESETS)
def test_policy_predict_of_a_bf16_vlm_returns_the_fp32_chunk_unnormalised(name):
    from unified_vla.action_space import ChannelStats
    from unified_vla.embodiment import load_embodiment
    from unified_vla.policy import Policy

    fp32, _ = _model_and_batch(name)
    mixed = copy.deepcopy(fp32)
    mixed.set_params_dtype({"vlm": torch.bfloat16})
    body = load_embodiment("widowx")
    rng = np.random.default_rng(0)
    stats = ChannelStats.from_array(rng.normal(size=(200, body.num_action_channels)) * 3 + 1)
    state_stats = ChannelStats.from_array(rng.normal(size=(200, body.num_state_channels)))
    obs = {"embodiment": "widowx", "instruction": "put the spoon on the towel",
           "images": {"third_person": rng.integers(0, 256, (40, 50, 3), dtype=np.uint8)},
           "state": rng.normal(size=body.num_state_channels)}
    noise = torch.randn(fp32.preset.action.horizon, fp32.preset.action.action_dim)
    policies = [Policy(model, {"widowx": stats}, {"widowx": state_stats}, clip="none") for model in (fp32, mixed)]
    batch = policies[1].model_batch([obs])[0]
    assert mixed.sample_actions(batch, noise=noise[None]).dtype == torch.float32  # never a bf16 chunk
    reference, chunk = (policy.predict(obs, noise=noise) for policy in policies)
    assert chunk.dtype == np.float64 and np.isfinite(chunk).all()  # Policy.predict's float64[steps, c]
    assert chunk.shape == reference.shape
    np.testing.assert_allclose(chunk, reference, atol=0.05 * float(np.abs(reference).max()))


def test_build_model_takes_params_dtype_per_group():
    from unified_vla.models.modeling import build_model
    from unified_vla.presets import get_preset

    model = build_model(get_preset("pi0-tiny"), params_dtype={"vlm": "bf16", "heads": "bf16"})
    assert model.group_dtypes() == {"vlm": torch.bfloat16, "expert": torch.float32, "heads": torch.bfloat16}
    rope = {name: b.dtype for name, b in model.named_buffers() if "inv_freq" in name}
    assert rope and set(rope.values()) == {torch.float32}, rope  # parameters are cast, RoPE tables are not
    with pytest.raises(ConfigError, match="module groups"):
        build_model(get_preset("pi0-tiny"), params_dtype={"encoder": "bf16"})
