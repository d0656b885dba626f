"""``compile: true`` (``FlowVLA.enable_compile``): the compiled loss and sampler are the eager ones.

Fast: our own code puts no graph break into the compiled region (``loss_terms``): every data-
dependent check and the metric floats run eagerly in ``compute_loss`` first; the breaks that remain
are inside transformers' Qwen3.5 (vision grid / M-RoPE index code), none in pi0; the stage-config
field is validated. Slow (inductor compiles for a minute or more on CPU): compiled and eager losses
and gradients agree on fixed batches, a second batch with another prompt length included, and a
compiled velocity samples the same chunk.
"""

from __future__ import annotations

import pytest
import torch

from unified_vla.errors import ConfigError
from unified_vla.models.fake import fake_samples
from unified_vla.models.modeling import build_model
from unified_vla.presets import get_preset

PRESETS = ("qwen-vla-tiny", "pi0-tiny")
LOSS_RTOL = 1e-5  # fused kernels reorder float sums: not bit for bit
GRAD_ATOL = 1e-5


def _model_and_batches(name: str, sizes=(3, 2)):
    torch.manual_seed(0)
    model = build_model(get_preset(name)).train()
    g = torch.Generator().manual_seed(1)
    with torch.no_grad():  # leave adaLN-Zero so the expert's gradients are not mostly 0
        for param_name, param in model.named_parameters():
            if not param_name.startswith("vlm."):
                param.add_(torch.randn(param.shape, generator=g) * 0.05)
    batches = []
    for seed, size in enumerate(sizes):
        batch = model.processor()(fake_samples(model.preset, size, seed=seed))
        draws = model.preset.flow.noise_samples
        batch["noise"] = torch.randn((draws * size, *batch["actions"].shape[1:]), generator=g)
        batch["tau"] = torch.rand(draws * size, generator=g)
        batches.append(batch)
    return model, batches


def _loss_and_grads(model, batch):
    model.zero_grad(set_to_none=True)
    loss, metrics = model.compute_loss(batch)
    loss.backward()
    return float(loss.detach()), metrics, {n: p.grad.clone() for n, p in model.named_parameters() if p.grad is not None}


@pytest.mark.parametrize("name", ["pi0-tiny", pytest.param("qwen-vla-tiny", marks=pytest.mark.slow)])
def test_no_graph_break_in_our_code(name):  # qwen: ~80 s of tracing through transformers' 33 breaks
    model, (batch, _) = _model_and_batches(name)
    noise, tau = model.flow_draws(batch)
    explanation = torch._dynamo.explain(type(model).loss_terms)(model, batch, noise, tau, False)
    ours = [reason for reason in explanation.break_reasons
            if any("unified_vla" in frame.filename for frame in reason.user_stack[-1:])]
    assert ours == [], [r.reason for r in ours]
    if name.startswith("pi0"):
        assert explanation.graph_break_count == 0


def test_compile_is_a_validated_stage_config_field():
    from unified_vla.training.config import shipped_stage_config

    assert shipped_stage_config("t2a", "qwen-vla-tiny").compile is False
    assert shipped_stage_config("t2a", "qwen-vla-tiny", {"compile": True}).compile is True
    with pytest.raises(ConfigError) as err:
        shipped_stage_config("t2a", "qwen-vla-tiny", {"compile": "yes"})
    assert err.value.field == "compile"


@pytest.mark.slow
@pytest.mark.parametrize("name", PRESETS)
def test_compiled_loss_and_gradients_match_eager(name):
    model, batches = _model_and_batches(name)
    eager = [_loss_and_grads(model, batch) for batch in batches]
    model.enable_compile(training=True, sampling=False)
    compiled = [_loss_and_grads(model, batch) for batch in batches]  # the second batch: other shapes
    for (loss, metrics, grads), (c_loss, c_metrics, c_grads) in zip(eager, compiled, strict=True):
        assert c_loss == pytest.approx(loss, rel=LOSS_RTOL)
        assert c_metrics.keys() == metrics.keys()
        assert c_grads.keys() == grads.keys()
        for key in grads:
            torch.testing.assert_close(c_grads[key], grads[key], rtol=1e-4, atol=GRAD_ATOL, msg=key)
    model.disable_compile()
    assert _loss_and_grads(model, batches[0])[0] == eager[0][0]  # eager again, bit for bit


@pytest.mark.slow
def test_compiled_velocity_samples_the_eager_chunk():
    model, (batch, _) = _model_and_batches("pi0-tiny")
    model.eval()
    noise = torch.randn(3, model.preset.action.horizon, model.preset.action.action_dim,
                        generator=torch.Generator().manual_seed(2))
    eager = model.sample_actions(batch, noise=noise, num_steps=4)
    model.enable_compile(training=False, sampling=True)
    compiled = model.sample_actions(batch, noise=noise, num_steps=4)
    torch.testing.assert_close(compiled, eager, rtol=1e-4, atol=1e-5)
