"""Ready for the GPU (issue 37): bf16 weights load without an fp32 copy, the memory plan of a training
stage, and ``bench/gpu.py`` on a machine without one.

The load's memory is measured in a fresh process (so nothing else of the test session is in it): its
peak resident set (``VmHWM``, reset through ``/proc/self/clear_refs`` right before the load) minus its
resident set just before, with every weight read once after the load, against the bytes of the bf16
``model.safetensors``. The same process then loads the same file as fp32, which must exceed the bound:
the probe sees a copy when there is one.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from typer.testing import CliRunner

from unified_vla.errors import ConfigError
from unified_vla.models.backbone import build_backbone, resolve_params_dtype
from unified_vla.models.configuration import backbone_config
from unified_vla.models.modeling import build_model
from unified_vla.models.param_report import count
from unified_vla.models.tokenizer import load_tokenizer, special_token_ids
from unified_vla.presets import get_preset
from unified_vla.training.memory_plan import memory_plan, saved_bytes

ROOT = Path(__file__).resolve().parents[1]
MIB = 2**20
ALLOWANCE = 32 * MIB  # the tokenizer, transformers' loading bookkeeping, allocator slack (measured ~16 MiB)

# The full presets' layer pattern at tiny widths: Qwen3.5's 3 Gated-DeltaNet + 1 full-attention layers
# (twice), tied embeddings and the 48 x 48 vision position table; PaliGemma's MQA Gemma (1 KV head) and
# SigLIP with pi0-full's 257152-token vocabulary. ~55-70M parameters: a full fp32 copy (2x the bf16
# bytes) stands well clear of the bound at this size.
FULL_PATTERN = {
    "qwen-vla-full": {
        "backbone.text_hidden_size": 512, "backbone.text_layers": 8, "backbone.text_heads": 4, "backbone.text_kv_heads": 1,
        "backbone.text_head_dim": 64, "backbone.text_intermediate_size": 1536, "backbone.vision_hidden_size": 64,
        "backbone.vision_layers": 2, "backbone.vision_heads": 4, "backbone.vision_intermediate_size": 128,
        "backbone.image_size": 64, "backbone.vocab_size": 65536,
        "expert.width": 64, "expert.depth": 2, "expert.num_heads": 4, "expert.head_dim": 16, "expert.mlp_dim": 128},
    "pi0-full": {
        "backbone.text_hidden_size": 256, "backbone.text_layers": 4, "backbone.text_heads": 8, "backbone.text_kv_heads": 1,
        "backbone.text_head_dim": 32, "backbone.text_intermediate_size": 1024, "backbone.vision_hidden_size": 64,
        "backbone.vision_layers": 2, "backbone.vision_heads": 4, "backbone.vision_intermediate_size": 128,
        "backbone.image_size": 56,
        "expert.width": 128, "expert.depth": 4, "expert.num_heads": 8, "expert.head_dim": 32, "expert.mlp_dim": 256},
}

# Run in a fresh interpreter: load FOLDER through the project's loader as bf16, then as fp32; per load the
# peak RSS over it (every weight read, so a lazily mapped page counts) and a checksum of what was loaded.
LOAD = r"""
import json, sys, warnings
warnings.filterwarnings("ignore")
import torch
from unified_vla.models.backbone import backbone_class, build_backbone
from unified_vla.presets import get_preset
from unified_vla.training.memory_plan import process_memory as status

name, overrides, folder = sys.argv[1], json.loads(sys.argv[2]), sys.argv[3]
preset = get_preset(name, overrides)
backbone_class(preset)  # transformers' lazy import of the model code, outside the measured window

def checksum(vlm):  # reads every page of every weight (a 4 KiB page holds 2048 bf16 values)
    import hashlib
    digest = hashlib.sha256()
    for p in vlm.parameters():
        digest.update(p.detach().flatten()[::1024].float().numpy().tobytes())
    return digest.hexdigest()

results = {}
for dtype in ("bf16", "fp32"):
    try:
        with open("/proc/self/clear_refs", "w") as f:
            f.write("5")
        reset = True
    except OSError:
        reset = False
    before = status()["VmRSS"]
    vlm, _ = build_backbone(preset, folder, params_dtype=dtype)
    total = checksum(vlm)
    results[dtype] = {"peak": status()["VmHWM"] - before, "reset": reset, "checksum": total,
                      "dtypes": sorted({str(p.dtype) for p in vlm.parameters()})}
    del vlm
print(json.dumps(results))
"""


def _checksum(vlm) -> str:
    """What LOAD's ``checksum`` computes (exact: a hash of every 1024th value, read as fp32)."""
    import hashlib

    digest = hashlib.sha256()
    for p in vlm.parameters():
        digest.update(p.detach().flatten()[::1024].float().numpy().tobytes())
    return digest.hexdigest()


# ---- real weights, low memory -------------------------------------------------------------------------
def test_params_dtype_accepts_fp32_and_bf16_and_names_anything_else():
    assert resolve_params_dtype(None) is torch.float32
    assert resolve_params_dtype("bf16") is resolve_params_dtype(torch.bfloat16) is torch.bfloat16
    assert resolve_params_dtype("FP32") is torch.float32
    with pytest.raises(ConfigError, match="params_dtype.*'fp16'"):
        resolve_params_dtype("fp16")
    with pytest.raises(ConfigError, match="params_dtype"):
        build_backbone(get_preset("qwen-vla-tiny"), params_dtype=torch.float16)


@pytest.mark.parametrize("name", ["qwen-vla-tiny", "pi0-tiny"])
def test_a_bf16_vlm_sits_beside_an_fp32_rest_and_trains(name):
    model = build_model(get_preset(name), params_dtype="bf16")
    assert {p.dtype for p in model.vlm.parameters()} == {torch.bfloat16}
    rest = [p for n, p in model.named_parameters() if not n.startswith("vlm.")]
    assert rest and {p.dtype for p in rest} == {torch.float32}
    assert {p.dtype for p in build_model(get_preset(name)).parameters()} == {torch.float32}  # the default is unchanged
    from unified_vla.models.fake import fake_samples

    loss, _ = model.compute_loss(model.processor()(fake_samples(model.preset, 3)))
    loss.backward()  # without autocast: each side casts what it reads to its own weights' dtype
    assert torch.isfinite(loss) and all(torch.isfinite(p.grad).all() for p in rest if p.grad is not None)


@pytest.mark.skipif(not Path("/proc/self/status").exists(), reason="the probe reads Linux's /proc/self/status")
@pytest.mark.parametrize("name", list(FULL_PATTERN))
def test_a_bf16_checkpoint_loads_in_bf16_without_an_fp32_copy(name, tmp_path):
    preset = get_preset(name, FULL_PATTERN[name])
    full = get_preset(name)
    tokenizer = load_tokenizer()
    vlm, _ = build_backbone(preset, tokenizer=tokenizer, params_dtype="bf16")  # built in bf16, no fp32 model first
    if preset.family == "qwen-vla":  # the released hybrid pattern, at 8 layers
        ours = vlm.config.text_config.layer_types
        released = backbone_config(full, 1024, special_token_ids(tokenizer)).text_config.layer_types
        assert ours == released[:8] and ours.count("full_attention") == 2
        assert vlm.config.tie_word_embeddings
    else:
        assert vlm.config.text_config.num_key_value_heads == full.backbone.text_kv_heads == 1
    vlm.save_pretrained(str(tmp_path))
    tokenizer.save_pretrained(str(tmp_path))
    weights = (tmp_path / "model.safetensors").stat().st_size
    with open(tmp_path / "model.safetensors", "rb") as f:  # the file is bf16 (safetensors' JSON header)
        header = json.loads(f.read(int.from_bytes(f.read(8), "little")))
    assert {v["dtype"] for k, v in header.items() if k != "__metadata__"} == {"BF16"}
    assert weights > 100 * MIB  # big enough that 1.5x + the allowance is far below an fp32 copy

    done = subprocess.run([sys.executable, "-c", LOAD, name, json.dumps(FULL_PATTERN[name]), str(tmp_path)],
                          capture_output=True, text=True, cwd=ROOT, timeout=600, check=False)
    assert done.returncode == 0, done.stderr[-2000:]
    measured = json.loads(done.stdout.strip().splitlines()[-1])
    bound = 1.5 * weights + ALLOWANCE
    bf16, fp32 = measured["bf16"], measured["fp32"]
    assert bf16["dtypes"] == ["torch.bfloat16"] and fp32["dtypes"] == ["torch.float32"]
    assert bf16["peak"] < bound, f"bf16 load peaked at {bf16['peak'] / MIB:.0f} MiB for {weights / MIB:.0f} MiB of weights"
    assert fp32["peak"] > bound  # the probe does see a full copy (fp32: 2x the bytes, converted from the file)
    assert bf16["checksum"] == fp32["checksum"] == _checksum(vlm)  # the weights that were saved

    model = build_model(preset, backbone_path=str(tmp_path), params_dtype="bf16")  # the whole model's path
    assert {p.dtype for p in model.vlm.parameters()} == {torch.bfloat16}
    assert {p.dtype for n, p in model.named_parameters() if not n.startswith("vlm.")} == {torch.float32}
    saved = vlm.state_dict()
    assert all(torch.equal(saved[k], v) for k, v in model.vlm.state_dict().items())


# ---- the memory plan ----------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def full_plan():
    return memory_plan(get_preset("qwen-vla-full"), 8, 80)


def test_the_plan_counts_parameters_on_the_meta_device(full_plan):
    meta = build_model(get_preset("qwen-vla-full"), device="meta")
    assert full_plan.params == count([meta]) and full_plan.param_bytes == count([meta]) * 4  # fp32
    for stage in full_plan.stages:
        assert stage.ddp.rows["params"] == full_plan.param_bytes
        assert stage.fsdp2.rows["params"] == math.ceil(full_plan.param_bytes / 8)
    tiny = get_preset("qwen-vla-tiny")
    model = build_model(tiny, device="meta")
    vlm, rest = count([model.vlm]), count([model]) - count([model.vlm])
    assert memory_plan(tiny, 2, 80, params_dtype="bf16").param_bytes == vlm * 2 + rest * 4  # the loader's bf16


def test_the_plan_follows_the_stage_freeze_rules_and_config_batch(full_plan):
    from unified_vla.training.config import shipped_stage_config

    meta = build_model(get_preset("qwen-vla-full"), device="meta")
    stages = {s.stage: s for s in full_plan.stages}
    assert list(stages) == ["t2a", "cpt", "sft"]
    assert stages["t2a"].trainable_params == count([meta]) - count([meta.vlm])  # T2A: the VLM is frozen
    assert stages["cpt"].trainable_params == count([meta])
    assert stages["cpt"].ddp.rows["optimizer"] == 8 * count([meta])  # AdamW: two fp32 moments
    for stage in stages.values():
        config = shipped_stage_config(stage.stage, "qwen-vla-full")
        assert stage.batch_size == config.batch_size
        assert stage.ddp.rows["activations"] == config.batch_size * stage.activation_bytes_per_sample
        assert stage.activation_bytes == (2 if config.bf16 else 4)
        assert stage.ddp.rows["ema"] == (4 * stage.trainable_params if config.ema_decay else 0)
    assert not any(t.component.startswith("vision") for t in stages["t2a"].activations_per_sample)  # text only
    assert [t.source.split(":")[0] for t in stages["cpt"].activations_per_sample] == ["counted"] * 3 + ["formula"]


def test_pi0_plans_its_own_chain():
    plan = memory_plan(get_preset("pi0-tiny"), 1, 8)
    assert [s.stage for s in plan.stages] == ["cpt", "sft"]  # openpi's recipe has no T2A


def test_ddp_needs_more_per_gpu_than_fsdp2_sharding(full_plan):
    for stage in full_plan.stages:
        assert stage.ddp.total > stage.fsdp2.total
        assert stage.ddp.rows["grad_buckets"] == stage.ddp.rows["grads"] > 0
        assert stage.fsdp2.max_batch >= stage.ddp.max_batch
    one = memory_plan(get_preset("qwen-vla-tiny"), 1, 80)
    assert all(s.ddp.total == s.fsdp2.total for s in one.stages)  # one GPU: nothing to shard, no buckets
    cpt = next(s for s in full_plan.stages if s.stage == "cpt")
    assert not cpt.fsdp2.fits and cpt.fsdp2.max_batch < cpt.batch_size  # the shipped batch 32 does not fit 80 GiB


@pytest.mark.parametrize("name", ["qwen-vla-tiny", "pi0-tiny", "qwen-vla-tiny-uncached"])
def test_the_meta_count_is_what_a_real_forward_keeps(name):
    """The factor's source: each stack's count on the meta device is the same count over a real CPU forward
    (fused attention included: the meta stand-in keeps what the CPU's flash kernel keeps), or at most 10% more:
    a few CPU kernels hand back a view where meta allocates (measured 0-5.2% more on meta), never less."""
    from unified_vla.training import memory_plan as plan

    preset, tokens = get_preset(name), 40
    if preset.family == "qwen-vla":
        stacks = {"vision": lambda m, d: plan._qwen_vision(m, 2, torch.float32, device=d),
                  "language": lambda m, d: plan._qwen_language(m, tokens, torch.float32, device=d),
                  "expert": lambda m, d: plan._dit(m, tokens, 2, False, torch.float32, device=d),
                  "expert, frozen VLM": lambda m, d: plan._dit(m, tokens, 0, True, torch.float32, device=d)}
    else:
        stacks = {"vision": lambda m, d: plan._siglip(m, 2, torch.float32, device=d),
                  "layers": lambda m, d: plan._pi0_layers(m, tokens, False, torch.float32, device=d),
                  "layers, frozen VLM": lambda m, d: plan._pi0_layers(m, tokens, True, torch.float32, device=d)}
    models = {"meta": build_model(preset, device="meta"), "cpu": build_model(preset)}
    for stack, run in stacks.items():
        counts = {d: saved_bytes(lambda: run(m, d), m.parameters()) for d, m in models.items()}  # noqa: B023
        # within 1% below: in a full suite run a CPU forward once kept 0.04% more than meta (2304 of 5.95M bytes,
        # the expert with a frozen VLM), which the plan's 10-15% over-count dwarfs
        assert counts["cpu"] > 0 and 0.99 * counts["cpu"] <= counts["meta"] <= 1.1 * counts["cpu"], (stack, counts)


# ---- the CLI ------------------------------------------------------------------------------------------
runner = CliRunner()


def _presets_app():
    from unified_vla.cli.presets import app

    return app


@pytest.mark.parametrize("args, field", [(["--gpus", "0"], "--gpus"), (["--gpu-memory", "0"], "--gpu-memory"),
                                         (["--params-dtype", "fp16"], "--params-dtype")])
def test_a_bad_plan_option_is_one_line_naming_it(args, field):
    result = runner.invoke(_presets_app(), ["show", "qwen-vla-tiny", "--plan", *args])
    assert result.exit_code == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and f"'{field}'" in lines[0] and "error:" in lines[0], result.stderr


def test_the_plan_prints_as_tables_and_as_json():
    result = runner.invoke(_presets_app(), ["show", "qwen-vla-tiny", "--plan", "--gpus", "2", "--gpu-memory", "16",
                                            "--no-params"])
    assert result.exit_code == 0, result.output
    assert "FSDP2 full shard" in result.stdout and "fits in 16 GiB" in result.stdout and "counted" in result.stdout
    result = runner.invoke(_presets_app(), ["show", "qwen-vla-tiny", "--plan", "--gpus", "2", "--json"])
    assert result.exit_code == 0, result.output
    document = json.loads(result.stdout)
    plan = document["plan"]
    assert plan["gpus"] == 2 and [s["stage"] for s in plan["stages"]] == ["t2a", "cpt", "sft"]
    assert plan["param_bytes"] == 4 * sum(row["ours"] for row in document["parameters"] if row["component"] == "model total")
    cpt = plan["stages"][1]
    assert cpt["ddp"]["total"] > cpt["fsdp2"]["total"] and cpt["activation_bytes_per_sample"] > 0


# ---- bench/gpu.py -------------------------------------------------------------------------------------
def _bench(*args: str, timeout: int = 600) -> tuple[subprocess.CompletedProcess, dict]:
    env = {**os.environ, "CUDA_VISIBLE_DEVICES": ""}  # no GPU, even on a machine that has one
    done = subprocess.run([sys.executable, str(ROOT / "bench" / "gpu.py"), *args], capture_output=True, text=True,
                          cwd=ROOT, env=env, timeout=timeout, check=False)
    lines = done.stdout.strip().splitlines()
    return done, json.loads(lines[-1]) if lines else {}


def test_bench_gpu_says_there_is_no_gpu_and_exits_cleanly():
    done, result = _bench()
    assert done.returncode == 0, done.stderr[-2000:]
    assert len(done.stdout.strip().splitlines()) == 1  # one JSON line, nothing else on stdout
    assert result["gpu"] is False and "cuda" in result["reason"].lower() and "presets" not in result


def test_bench_gpu_runs_every_section_on_the_cpu(tmp_path):
    """Its sections on the CPU with the tiny preset: the script a GPU session gets has run end to end."""
    done, result = _bench("--device", "cpu", "--presets", "qwen-vla-tiny", "--batches", "1", "--steps", "1",
                          "--chunks", "1", "--requests", "1", "--out", str(tmp_path / "gpu.json"))
    assert done.returncode == 0, done.stderr[-3000:]
    assert json.loads((tmp_path / "gpu.json").read_text()) == result  # rewritten after every section, whole at the end
    (preset,) = result["presets"]
    for precision in ("fp32-weights+autocast", "bf16-weights"):
        (row,) = preset["train"][precision]["rows"]
        assert row["batch"] == 1 and row["step_ms"] > 0 and row["plan_activations_gib"] > 0
    for precision, dtype in (("fp32-weights", "float32"), ("bf16-weights", "bfloat16")):
        sampled = preset["sampling"][precision]
        assert sampled["chunk"]["n"] == 1 and sampled["steps"] == 10 and sampled["dtype"] == dtype
    serving = preset["serving"]
    assert serving["round_trip"]["n"] == 1 and serving["cpu_noise_failed"] is None, serving
