"""pi0 preset: block-causal mask (prefix / state / actions), prefix KV cache, time sampling."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from unified_vla.models.fake import fake_samples
from unified_vla.models.modeling import build_model
from unified_vla.models.pi0_model import Pi0Model, posemb_sincos
from unified_vla.models.sampling import sample_time
from unified_vla.presets import get_preset




@pytest.fixture(scope="module")
def pi0():
    torch.manual_seed(0)
    model = build_model(get_preset("pi0-tiny")).eval()
    batch = model.processor()(fake_samples(model.preset, 5, seed=0))
    return model, batch


def joint_outputs(model: Pi0Model, batch, noisy, tau):
    """Final-norm (prefix, suffix) states of the uncached joint pass."""
    ctx = model.prepare_context(batch, use_cache=False)
    b, p = ctx.prefix_valid.shape
    suffix = model.embed_suffix(ctx.state, noisy, tau)
    blocks = torch.cat([torch.zeros(b, p, dtype=torch.long), model.suffix_blocks(b, "cpu")], 1)
    valid = torch.cat([ctx.prefix_valid, ctx.prefix_valid.new_ones(b, suffix.shape[1])], 1)
    prefix_out, suffix_out, _ = model.run_layers(
        ctx.prefix_embs, suffix, model.block_causal_mask(blocks, valid), valid.long().cumsum(-1) - 1)
    return prefix_out, suffix_out


@torch.no_grad()
def test_prefix_states_are_bit_identical_whatever_the_actions(pi0):
    model, batch = pi0
    shape = batch["actions"].shape
    p1, s1 = joint_outputs(model, batch, torch.randn(shape), torch.full((shape[0],), 0.9))
    p2, s2 = joint_outputs(model, batch, torch.randn(shape) * 5, torch.full((shape[0],), 0.1))
    assert torch.equal(p1, p2)
    assert not torch.allclose(s1[:, 1:], s2[:, 1:])  # the action tokens did change


@torch.no_grad()
def test_state_token_does_not_see_actions_but_actions_see_state(pi0):
    model, batch = pi0
    shape = batch["actions"].shape
    tau = torch.full((shape[0],), 0.5)
    _, s1 = joint_outputs(model, batch, torch.randn(shape), tau)
    _, s2 = joint_outputs(model, batch, torch.randn(shape), tau)
    assert torch.equal(s1[:, 0], s2[:, 0])  # the state token (block 1) is blind to block 2
    other = dict(batch, state=batch["state"] + 1.0, state_mask=torch.ones_like(batch["state_mask"]))
    _, s3 = joint_outputs(model, other, torch.zeros(shape), tau)
    _, s4 = joint_outputs(model, batch, torch.zeros(shape), tau)
    assert not torch.allclose(s3[:, 1:], s4[:, 1:])


def test_block_causal_mask_layout():
    blocks = torch.tensor([[0, 0, 0, 1, 2, 2]])
    valid = torch.tensor([[True, True, False, True, True, True]])
    mask = Pi0Model.block_causal_mask(blocks, valid)[0, 0].int()
    expected = torch.tensor([
        [1, 1, 0, 0, 0, 0],
        [1, 1, 0, 0, 0, 0],
        [1, 1, 0, 0, 0, 0],  # a padded query row still sees the valid prefix (no empty softmax)
        [1, 1, 0, 1, 0, 0],
        [1, 1, 0, 1, 1, 1],
        [1, 1, 0, 1, 1, 1],
    ])
    assert torch.equal(mask, expected)


@torch.no_grad()
def test_kv_cached_sampling_equals_uncached_recomputation(pi0):
    model, batch = pi0
    noise = torch.randn(batch["actions"].shape, generator=torch.Generator().manual_seed(3))
    cached = model.sample_actions(batch, noise=noise, use_cache=True)
    uncached = model.sample_actions(batch, noise=noise, use_cache=False)
    assert torch.allclose(cached, uncached, atol=1e-5)
    # the expert moved the chunk: noise alone (a zero velocity) would also pass "not zero"
    assert (cached - noise * batch["action_mask"]).abs().max() > 0.1


def test_beta_time_distribution_matches_openpi():
    """tau = 0.999 Beta(1.5, 1) + 0.001: mean 0.001 + 0.999 * 0.6, within [0.001, 1)."""
    flow = get_preset("pi0-tiny").flow
    tau = sample_time(flow, 200_000, generator=torch.Generator().manual_seed(0)).numpy()
    assert tau.min() >= 0.001 and tau.max() < 1.0
    assert tau.mean() == pytest.approx(0.001 + 0.999 * 0.6, abs=3e-3)
    # Beta(1.5, 1) has CDF x^1.5: P(unit < 0.5) = 0.3536
    assert np.mean((tau - 0.001) / 0.999 < 0.5) == pytest.approx(0.5**1.5, abs=3e-3)


def test_posemb_sincos_matches_openpi_formula():
    tau = torch.tensor([0.0, 0.25, 1.0])
    emb = posemb_sincos(tau, 8)
    period = 4e-3 * (4.0 / 4e-3) ** np.linspace(0, 1, 4)
    t = tau.numpy().astype(np.float64)[:, None]
    expected = np.concatenate([np.sin(t * 2 * np.pi / period), np.cos(t * 2 * np.pi / period)], axis=1)
    assert np.allclose(emb.numpy(), expected, atol=1e-6)


def test_pi0_refuses_a_vl_loss_weight():
    from unified_vla.errors import ConfigError

    with pytest.raises(ConfigError, match="lambda_vl"):
        build_model(get_preset("pi0-tiny", {"loss.lambda_vl": 0.1}))


def test_pi0_loss_is_openpis_plain_mse_over_every_cell():
    """openpi ``Pi0.compute_loss``: ``x_t = t * noise + (1 - t) * actions``, ``u_t = noise - actions``,
    ``mean(square(v_t - u_t))`` over all H x K cells of every sample (padded steps and action dims
    included, the noisy chunk fed unmasked). Written out here, not through our loss function."""
    torch.manual_seed(0)
    model = build_model(get_preset("pi0-tiny")).eval()
    with torch.no_grad():
        for name, param in model.named_parameters():
            if not name.startswith("vlm."):
                param.add_(torch.randn_like(param) * 0.05)
    samples = fake_samples(model.preset, 3, seed=0)
    batch = model.processor()(samples)
    assert batch["action_mask"].all()  # the processor feeds every cell
    g = torch.Generator().manual_seed(3)
    noise = torch.randn(batch["actions"].shape, generator=g)
    tau = torch.rand(3, generator=g)
    batch.update(noise=noise, tau=tau)
    with torch.no_grad():
        ours, _ = model.compute_loss(batch)
        t = tau[:, None, None]
        x_t = t * noise + (1 - t) * batch["actions"]
        v_t = model.velocity(model.prepare_context(batch), x_t, tau)
        theirs = ((v_t - (noise - batch["actions"])) ** 2).mean()
        data_cells = torch.from_numpy(np.stack([s.action_mask for s in samples]))
        masked_only = (((v_t - (noise - batch["actions"])) ** 2) * data_cells).sum() / data_cells.sum()
    assert float(ours) == pytest.approx(float(theirs), rel=1e-5)
    assert abs(float(ours) - float(masked_only)) > 1e-3  # padding counts: not the masked loss


def test_pi0_label_covers_all_50_steps_with_the_last_action_repeated_past_the_end(tmp_path):
    """openpi supervises the next 50 recorded actions; past the episode end LeRobot repeats the last one.
    Qwen-VLA's label is the embodiment's chunk (16 steps here), zero and masked after the end."""
    from unified_vla.data.dataset import LeRobotSource
    from unified_vla.data.fake import fake_action_value, write_fake_dataset

    root = write_fake_dataset(tmp_path / "arm", "widowx", [30], image_size=8)
    frame = 10  # 20 frames left in the episode: 20 valid steps of 50
    pi0 = LeRobotSource(root, horizon=50, normalization="zscore", supervised_horizon="horizon", with_images=False)
    qwen = LeRobotSource(root, horizon=16, normalization="quantile", supervised_horizon="chunk", with_images=False)
    label = pi0.sample(frame)
    native = pi0.action_normalizer.unnormalize(label["actions"][:, :7].astype(np.float64))  # [50, 7]
    recorded = np.array([[fake_action_value(0, min(frame + h, 29), k) for k in range(7)] for h in range(50)])
    np.testing.assert_allclose(native, recorded, atol=1e-3)  # steps 20..49 repeat frame 29's action
    assert label["action_mask"][:20, :7].all() and not label["action_mask"][20:].any()
    short = qwen.sample(frame)
    assert short["action_mask"][:16, :7].all() and not short["action_mask"][16:].any()
    assert pi0.steps == 50 and qwen.steps == 16
