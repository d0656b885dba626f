"""The bf16 precision policy (``unified_vla.models.precision``): fp32 islands inside bf16 autocast.

What must hold:
- without autocast the islands are the plain ops, bit for bit (fp32 training and the golden
  values do not move);
- under autocast every attention and convolution runs on fp32 inputs while the linears run in
  bf16 (autocast is really on);
- on a fixed batch the bf16 loss is within 2% of the fp32 one and the gradients point the same
  way (cosine > 0.99 over all trainable parameters, norm within 10%);
- (slow) 200 steps of qwen-vla-tiny on a fixed stream of small batches: the bf16 curve stays
  within a band of the fp32 one (mean of the last 20 losses within 10%, both below their start).
"""

from __future__ import annotations

import copy
import pickle

import pytest
import torch
import torch.nn as nn
import torch.nn.functional as F

from unified_vla.models import precision
from unified_vla.models.fake import fake_samples
from unified_vla.models.modeling import build_model
from unified_vla.presets import get_preset

PRESETS = ("qwen-vla-tiny", "pi0-tiny")
LOSS_RTOL = 0.02  # bf16 has 8 mantissa bits; the losses here are means over thousands of cells
GRAD_COSINE = 0.99
GRAD_NORM_RTOL = 0.10


def _model_and_batch(name: str, batch_size: int = 4, seed: int = 0):
    """A tiny model with its zero-init gates perturbed (else the expert's gradient is mostly 0) and a
    fixed batch carrying its own noise / tau, so two passes see the same draws."""
    torch.manual_seed(seed)
    model = build_model(get_preset(name)).train()
    g = torch.Generator().manual_seed(seed + 1)
    with torch.no_grad():
        for param_name, param in model.named_parameters():
            if not param_name.startswith("vlm."):
                param.add_(torch.randn(param.shape, generator=g) * 0.05)
    batch = model.processor()(fake_samples(model.preset, batch_size, seed=seed))
    draws = model.preset.flow.noise_samples
    batch["noise"] = torch.randn((draws * batch_size, *batch["actions"].shape[1:]), generator=g)
    batch["tau"] = torch.rand(draws * batch_size, generator=g)
    return model, batch


def _loss_and_grads(model: nn.Module, batch: dict, bf16: bool) -> tuple[float, dict[str, torch.Tensor]]:
    model.zero_grad(set_to_none=True)
    ctx = torch.autocast("cpu", dtype=torch.bfloat16) if bf16 else torch.autocast("cpu", enabled=False)
    with ctx:
        loss, _ = model.compute_loss(batch)
    loss.backward()
    grads = {n: p.grad.detach().clone() for n, p in model.named_parameters() if p.grad is not None}
    return float(loss.detach()), grads


@pytest.mark.parametrize("name", PRESETS)
def test_islands_are_the_plain_ops_without_autocast(name, monkeypatch):
    model, batch = _model_and_batch(name)
    islands = [m for m in model.modules() if type(m).__module__ == precision.__name__]
    assert islands, "the policy put no module in fp32"
    loss, grads = _loss_and_grads(model, batch, bf16=False)
    for module in islands:  # back to the plain classes and the plain attention call
        module.__class__ = type(module).__mro__[1]
    monkeypatch.setattr(precision, "attention", F.scaled_dot_product_attention)
    monkeypatch.setattr("unified_vla.models.dit_expert.attention", F.scaled_dot_product_attention)
    monkeypatch.setattr("unified_vla.models.pi0_model.attention", F.scaled_dot_product_attention)
    from transformers.modeling_utils import ALL_ATTENTION_FUNCTIONS
    from transformers.integrations.sdpa_attention import sdpa_attention_forward

    monkeypatch.setitem(ALL_ATTENTION_FUNCTIONS, "sdpa", sdpa_attention_forward)
    plain_loss, plain_grads = _loss_and_grads(model, batch, bf16=False)
    assert loss == plain_loss
    assert grads.keys() == plain_grads.keys()
    for key in grads:
        assert torch.equal(grads[key], plain_grads[key]), key


@pytest.mark.parametrize("name", PRESETS)
def test_attention_and_convolutions_run_in_fp32_under_autocast(name, monkeypatch):
    model, batch = _model_and_batch(name, batch_size=2)
    seen: dict[str, list[torch.dtype]] = {"sdpa": [], "conv": [], "linear": []}
    plain_sdpa = F.scaled_dot_product_attention

    def recording_sdpa(q, k, v, *args, **kwargs):
        seen["sdpa"].append(q.dtype)
        return plain_sdpa(q, k, v, *args, **kwargs)

    monkeypatch.setattr(torch.nn.functional, "scaled_dot_product_attention", recording_sdpa)
    for module in model.modules():
        if isinstance(module, (nn.Conv1d, nn.Conv2d, nn.Conv3d)):
            module.register_forward_hook(lambda m, args, out: seen["conv"].append(out.dtype))
        elif isinstance(module, nn.Linear):
            module.register_forward_hook(lambda m, args, out: seen["linear"].append(out.dtype))
    with torch.autocast("cpu", dtype=torch.bfloat16):
        loss, _ = model.compute_loss(batch)
    assert loss.dtype == torch.float32
    assert seen["sdpa"] and set(seen["sdpa"]) == {torch.float32}, seen["sdpa"]
    assert seen["conv"] and set(seen["conv"]) == {torch.float32}, seen["conv"]
    assert torch.bfloat16 in seen["linear"]  # autocast is really on for the linears


@pytest.mark.parametrize("name", PRESETS)
def test_bf16_loss_and_gradients_match_fp32_on_a_fixed_batch(name):
    model, batch = _model_and_batch(name)
    fp32_loss, fp32_grads = _loss_and_grads(model, batch, bf16=False)
    bf16_loss, bf16_grads = _loss_and_grads(model, batch, bf16=True)
    assert bf16_loss == pytest.approx(fp32_loss, rel=LOSS_RTOL)
    assert bf16_loss != fp32_loss  # bf16 really ran
    assert fp32_grads.keys() == bf16_grads.keys()
    a = torch.cat([fp32_grads[k].flatten() for k in fp32_grads])
    b = torch.cat([bf16_grads[k].float().flatten() for k in fp32_grads])
    assert all(g.dtype == torch.float32 for g in bf16_grads.values())  # weights and grads stay fp32
    assert float(F.cosine_similarity(a, b, dim=0)) > GRAD_COSINE
    assert float(b.norm()) == pytest.approx(float(a.norm()), rel=GRAD_NORM_RTOL)


def test_island_classes_survive_deepcopy_and_pickle():
    conv = nn.Conv2d(3, 4, 2)
    precision.keep_fp32(conv)
    assert type(conv).__name__ == "Fp32Conv2d" and isinstance(conv, nn.Conv2d)
    x = torch.randn(1, 3, 5, 5)
    for clone in (copy.deepcopy(conv), pickle.loads(pickle.dumps(conv))):
        assert type(clone) is type(conv)
        assert torch.equal(clone(x), conv(x))
    assert set(conv.state_dict()) == {"weight", "bias"}


def test_the_trainer_warns_when_bf16_has_no_native_support(monkeypatch):
    from unified_vla.training.run import precision_warning

    monkeypatch.setattr(precision, "native_bf16", lambda: False)
    assert "bf16" in precision_warning(True)
    assert precision_warning(False) is None
    monkeypatch.setattr(precision, "native_bf16", lambda: True)
    assert precision_warning(True) is None


def _curve(bf16: bool, steps: int, batch_size: int = 4) -> list[float]:
    """Losses of ``steps`` AdamW steps of qwen-vla-tiny on a fixed stream of 4 fake batches."""
    torch.manual_seed(0)
    model = build_model(get_preset("qwen-vla-tiny")).train()
    processor = model.processor()
    batches = [processor(fake_samples(model.preset, batch_size, seed=s)) for s in range(4)]
    optimizer = torch.optim.AdamW([p for p in model.parameters() if p.requires_grad], lr=5e-4)
    g = torch.Generator().manual_seed(1)
    losses = []
    for step in range(steps):
        optimizer.zero_grad(set_to_none=True)
        ctx = torch.autocast("cpu", dtype=torch.bfloat16) if bf16 else torch.autocast("cpu", enabled=False)
        with ctx:
            loss, _ = model.compute_loss(batches[step % len(batches)], generator=g)
        loss.backward()
        optimizer.step()
        losses.append(float(loss.detach()))
    return losses


@pytest.mark.slow
def test_bf16_curve_stays_in_a_band_of_the_fp32_curve():
    steps = 200
    fp32, bf16 = _curve(False, steps), _curve(True, steps)
    tail_fp32, tail_bf16 = sum(fp32[-20:]) / 20, sum(bf16[-20:]) / 20
    assert tail_bf16 == pytest.approx(tail_fp32, rel=0.10), (tail_fp32, tail_bf16)
    assert tail_fp32 < 0.8 * sum(fp32[:10]) / 10 and tail_bf16 < 0.8 * sum(bf16[:10]) / 10  # both learned
