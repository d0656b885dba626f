"""The single-stream DiT expert: adaLN-Zero init, context padding, the context-cached variant,
the spatial readout."""

from __future__ import annotations

import pytest
import torch

from unified_vla.errors import ConfigError
from unified_vla.models.dit_expert import DiTActionExpert, DiTBlock
from unified_vla.models.flow_vla import visual_token_index
from unified_vla.presets import get_preset

B, T, D_VLM = 3, 7, 24


def make_expert(context_cached: bool, randomize: bool = True, seed: int = 0, readout_views: int = 3) -> DiTActionExpert:
    torch.manual_seed(seed)
    preset = get_preset("qwen-vla-tiny", {"expert.context_cached": context_cached,
                                          "expert.spatial_readout_views": readout_views})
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


def test_cached_path_ignores_garbage_in_the_context_padding():
    """The context-cached variant's Euler steps attend to cached keys / values: padded positions
    hold keys too (computed from whatever the padding holds), so only the mask keeps them out."""
    expert = make_expert(context_cached=True)
    hidden, mask = context_inputs()
    tau = torch.tensor([0.3, 0.6, 0.9])
    context = expert.encode_context(hidden, mask, build_cache=True)
    assert context.kv is not None  # the cached path runs, not the joint one
    out = expert(context, chunk(), tau)
    garbage = torch.where(mask[..., None], hidden, torch.randn_like(hidden) * 100)
    out2 = expert(expert.encode_context(garbage, mask, build_cache=True), chunk(), tau)
    torch.testing.assert_close(out, out2, rtol=0, atol=1e-5)
    # the test can fail: the same change at valid positions moves the velocity of every sample
    moved = expert(expert.encode_context(hidden + 0.5 * torch.randn_like(hidden), mask, build_cache=True), chunk(), tau)
    assert all((moved[i] - out[i]).abs().max() > 1e-3 for i in range(B))
    assert out.abs().max() > 1e-2  # a randomised expert: a fresh adaLN-Zero one outputs exactly 0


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


# ---- spatial readout: one 16-cell view at context rows 2..17 of 20, then padding in sample 1 ------
CELLS, T_VIEW = 16, 20


def view_inputs(seed: int = 4):
    g = torch.Generator().manual_seed(seed)
    hidden = torch.randn(B, T_VIEW, D_VLM, generator=g)
    mask = torch.ones(B, T_VIEW, dtype=torch.bool)
    mask[1, 18:] = False
    index = torch.full((B, T_VIEW), -1, dtype=torch.long)
    index[:, 2:18] = torch.arange(CELLS)
    return hidden, mask, index


def swap_two_cells(hidden):
    swapped = hidden.clone()
    swapped[:, [3, 12]] = hidden[:, [12, 3]]  # the same tokens, at other grid cells
    return swapped


@pytest.mark.parametrize("context_cached", [False, True])
def test_the_spatial_readout_tells_where_a_visual_token_is(context_cached):
    expert = make_expert(context_cached)
    hidden, mask, index = view_inputs()
    tau = torch.full((B,), 0.5)
    out = expert(expert.encode_context(hidden, mask, visual_index=index), chunk(), tau)
    moved = expert(expert.encode_context(swap_two_cells(hidden), mask, visual_index=index), chunk(), tau)
    assert (out - moved).abs().max() > 1e-3


def test_without_the_readout_the_expert_cannot_tell_where_a_visual_token_is():
    """Why the readout exists: joint attention over context without positions is order-blind."""
    expert = make_expert(context_cached=False, readout_views=0)
    hidden, mask, index = view_inputs()
    tau = torch.full((B,), 0.5)
    out = expert(expert.encode_context(hidden, mask, visual_index=index), chunk(), tau)
    moved = expert(expert.encode_context(swap_two_cells(hidden), mask, visual_index=index), chunk(), tau)
    assert torch.allclose(out, moved, atol=1e-5)


def test_the_readout_is_zero_without_images_and_reads_only_visual_tokens():
    expert = make_expert(context_cached=False)
    hidden, mask, index = view_inputs()
    assert torch.count_nonzero(expert.encode_context(hidden, mask).observation) == 0  # T2A: no images
    seen = expert.encode_context(hidden, mask, visual_index=index).observation  # [B, d]
    assert seen.shape == (B, expert.width) and torch.count_nonzero(seen) > 0
    text_changed = hidden.clone()
    text_changed[:, :2] += 5.0
    text_changed[1, 18:] = 1e3  # padding
    assert torch.allclose(expert.encode_context(text_changed, mask, visual_index=index).observation, seen, atol=1e-6)


def test_the_cached_variant_equals_joint_recomputation_with_the_readout():
    expert = make_expert(context_cached=True)
    hidden, mask, index = view_inputs()
    cached = expert.encode_context(hidden, mask, build_cache=True, visual_index=index)
    joint = expert.encode_context(hidden, mask, build_cache=False, visual_index=index)
    for tau in (1.0, 0.3):
        taus = torch.full((B,), tau)
        assert torch.allclose(expert(cached, chunk(), taus), expert(joint, chunk(), taus), atol=1e-5)


def test_more_camera_views_than_readout_slots_is_refused():
    expert = make_expert(context_cached=False, readout_views=1)
    hidden, mask, index = view_inputs()
    index[:, 17] = CELLS  # a second view's first cell
    with pytest.raises(ConfigError, match="spatial_readout_views.*2 camera views"):
        expert.encode_context(hidden, mask, visual_index=index)


def test_visual_token_index_ranks_each_samples_visual_tokens():
    image = 9
    input_ids = torch.tensor([[1, 2, image, image, image, 3, 0],
                              [1, image, image, 4, image, 0, 0]])
    attention = torch.tensor([[1, 1, 1, 1, 1, 1, 0], [1, 1, 1, 1, 1, 0, 0]])
    batch = {"input_ids": input_ids, "attention_mask": attention, "mm_token_type_ids": (input_ids == image).int(),
             "pixel_values": torch.zeros(1)}
    assert visual_token_index(batch).tolist() == [[-1, -1, 0, 1, 2, -1, -1], [-1, 0, 1, -1, 2, -1, -1]]
    del batch["pixel_values"]
    assert visual_token_index(batch) is None
