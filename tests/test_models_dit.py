"""The single-stream DiT expert: adaLN-Zero init, context padding, the context-cached variant."""

from __future__ import annotations

import pytest
import torch

from unified_vla.models.dit_expert import DiTActionExpert, DiTBlock
from unified_vla.presets import get_preset




B, T, D_VLM = 3, 7, 24


def make_expert(context_cached: bool, randomize: bool = True, seed: int = 0) -> DiTActionExpert:
    torch.manual_seed(seed)
    preset = get_preset("qwen-vla-tiny", {"expert.context_cached": context_cached})
    expert = DiTActionExpert(preset, context_width=D_VLM).eval()
    if randomize:  # leave adaLN-Zero: otherwise every gate is 0 and the tests below are vacuous
        with torch.no_grad():
            for param in expert.parameters():
                param.add_(torch.randn_like(param) * 0.1)
    return expert


def context_inputs(seed: int = 1):
    g = torch.Generator().manual_seed(seed)
    hidden = torch.randn(B, T, D_VLM, generator=g)
    mask = torch.ones(B, T, dtype=torch.bool)
    mask[1, 5:] = False
    mask[2, 3:] = False
    return hidden, mask


def chunk(seed: int = 2):
    return torch.randn(B, 16, 32, generator=torch.Generator().manual_seed(seed))


@pytest.mark.parametrize("context_cached", [False, True])
def test_fresh_expert_outputs_a_constant_zero(context_cached):
    expert = make_expert(context_cached, randomize=False)
    hidden, mask = context_inputs()
    for tau in (0.1, 0.9):
        out = expert(expert.encode_context(hidden, mask), chunk(), torch.full((B,), tau))
        assert out.shape == (B, 16, 32)
        assert torch.count_nonzero(out) == 0


@pytest.mark.parametrize("context_cached", [False, True])
def test_context_padding_is_masked_out(context_cached):
    expert = make_expert(context_cached)
    hidden, mask = context_inputs()
    tau = torch.tensor([0.3, 0.6, 0.9])
    out = expert(expert.encode_context(hidden, mask, build_cache=False), chunk(), tau)
    garbage = torch.where(mask[..., None], hidden, torch.randn_like(hidden) * 100)
    out2 = expert(expert.encode_context(garbage, mask, build_cache=False), chunk(), tau)
    assert torch.allclose(out, out2, atol=1e-5)
    assert not torch.allclose(out[0], out[1])  # the test can fail: samples do differ


def capture_context_rows(expert, hidden, mask, noisy, tau):
    """Every block's input rows of the context tokens, from the joint (uncached) forward."""
    rows = []
    hooks = [block.register_forward_pre_hook(lambda mod, args: rows.append(args[0][:, :T].clone()))
             for block in expert.blocks]
    expert(expert.encode_context(hidden, mask, build_cache=False), noisy, tau)
    for hook in hooks:
        hook.remove()
    rows.append(None)
    return rows[:-1]


def test_context_cached_context_states_are_identical_across_tau_and_actions():
    expert = make_expert(context_cached=True)
    hidden, mask = context_inputs()
    a = capture_context_rows(expert, hidden, mask, chunk(2), torch.full((B,), 0.9))
    b = capture_context_rows(expert, hidden, mask, chunk(3), torch.full((B,), 0.2))
    for first, second in zip(a[1:], b[1:], strict=True):
        assert torch.equal(first, second)


def test_standard_variant_context_states_do_depend_on_tau():
    """Negative control for the test above: the paper's variant modulates context by tau."""
    expert = make_expert(context_cached=False)
    hidden, mask = context_inputs()
    a = capture_context_rows(expert, hidden, mask, chunk(2), torch.full((B,), 0.9))
    b = capture_context_rows(expert, hidden, mask, chunk(2), torch.full((B,), 0.2))
    assert not torch.allclose(a[-1], b[-1], atol=1e-3)


def test_cached_velocity_equals_joint_recomputation():
    expert = make_expert(context_cached=True)
    hidden, mask = context_inputs()
    cached = expert.encode_context(hidden, mask, build_cache=True)
    joint = expert.encode_context(hidden, mask, build_cache=False)
    assert cached.kv is not None and joint.kv is None
    for tau in (1.0, 0.55, 0.1):
        taus = torch.full((B,), tau)
        assert torch.allclose(expert(cached, chunk(), taus), expert(joint, chunk(), taus), atol=1e-5)


def test_full_size_block_is_thirty_d_squared():
    """SwiGLU hidden 10240 = 20 d / 3 at d = 1536: 4 d^2 + 3 d h + 6 d^2 (+ biases) = 70.8M."""
    d = 1536
    with torch.device("meta"):
        block = DiTBlock(d, num_heads=24, mlp_dim=10240)
    n = sum(p.numel() for p in block.parameters())
    assert n == 4 * d * d + 3 * d * 10240 + 6 * d * d + (3 * d + d + 6 * d)  # weights + biases
    assert n == pytest.approx(70.8e6, rel=2e-3)
    assert n / d**2 == pytest.approx(30.0, rel=1e-3)
