"""Whole-model behaviour: padding invariance, the T2A switch, L_vl, save / load, the policy, overfitting."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from unified_vla.action_space import ChannelStats
from unified_vla.embodiment import load_embodiment
from unified_vla.errors import ConfigError
from unified_vla.models.fake import fake_samples
from unified_vla.models.flow_vla import FlowVLA
from unified_vla.models.modeling import build_model, from_pretrained
from unified_vla.policy import Policy
from unified_vla.models.processing import VLASample
from unified_vla.presets import get_preset




PRESETS = ["qwen-vla-tiny", "pi0-tiny"]


def model_and_batch(name, batch_size=5, images=True, seed=0, overrides=None):
    torch.manual_seed(seed)
    model = build_model(get_preset(name, overrides))
    batch = model.processor()(fake_samples(model.preset, batch_size, seed=seed, images=images))
    g = torch.Generator().manual_seed(seed + 1)
    draws = model.preset.flow.noise_samples  # training noise: D (noise, tau) rows per sample, draw-major
    batch["noise"] = torch.randn((draws * batch_size, *batch["actions"].shape[1:]), generator=g)
    batch["tau"] = torch.rand(draws * batch_size, generator=g)
    return model, batch


def first_draw(batch):
    """Sampling noise ``[B, H, K]``: the first of the training draws."""
    return batch["noise"][: batch["actions"].shape[0]]


def randomize_expert_(model):
    """Leave adaLN-Zero so that gradients reach every expert weight (not only the last layer)."""
    with torch.no_grad():
        for name, param in model.named_parameters():
            if not name.startswith("vlm."):
                param.add_(torch.randn_like(param) * 0.05)


def loss_and_grads(model, batch):
    model.zero_grad()
    loss, _ = model.compute_loss(batch)
    loss.backward()
    return loss.detach(), {n: p.grad.clone() for n, p in model.named_parameters() if p.grad is not None}


@pytest.mark.parametrize("name", PRESETS)
def test_padding_changes_neither_loss_nor_any_gradient(name):
    model, batch = model_and_batch(name, overrides={"expert.depth": 2} if name.startswith("qwen") else None)
    randomize_expert_(model)
    loss, grads = loss_and_grads(model, batch)
    mask = batch["action_mask"]
    garbage = dict(batch)
    garbage["actions"] = torch.where(mask, batch["actions"], torch.randn(mask.shape) * 50)
    draws_mask = mask.repeat(model.preset.flow.noise_samples, 1, 1)  # the noise has D rows per sample
    garbage["noise"] = torch.where(draws_mask, batch["noise"], torch.randn(draws_mask.shape) * 50)
    if "state" in batch:
        garbage["state"] = torch.where(batch["state_mask"], batch["state"], torch.randn(batch["state"].shape) * 50)
    loss2, grads2 = loss_and_grads(model, garbage)
    assert torch.equal(loss, loss2)
    assert grads.keys() == grads2.keys() and len(grads) > 10
    for key in grads:
        assert torch.allclose(grads[key], grads2[key], atol=1e-6, rtol=1e-5), key
    # the test can fail: a change inside the mask does move the loss
    moved = dict(batch, actions=batch["actions"] + 0.5 * mask)
    assert not torch.allclose(model.compute_loss(moved)[0], loss)


@pytest.mark.parametrize("name", PRESETS)
def test_t2a_switch_freezes_the_vlm_and_never_calls_the_vision_tower(name):
    model, batch = model_and_batch(name, images=False)
    randomize_expert_(model)  # a zero-init expert passes no gradient back to the VLM at all
    vision = model.vlm.model.visual if name.startswith("qwen") else model.vlm.model.vision_tower
    calls = []
    vision.register_forward_hook(lambda *args: calls.append(1))
    model.configure_stage(freeze_backbone=True, text_only=True)
    model.train()
    assert not model.vlm.training and model.expert.training
    loss, metrics = model.compute_loss(batch)
    loss.backward()
    assert calls == []
    assert all(p.grad is None for p in model.vlm.parameters())
    # the spatial readout reads visual tokens only: without images it is exactly 0 and learns nothing
    readout = {n for n, _ in model.named_parameters() if ".readout_" in n}
    assert readout == ({"expert.readout_gate", "expert.readout_proj.weight", "expert.readout_proj.bias"}
                       if model.preset.expert.spatial_readout_views else set())
    expert_grads = [p.grad for n, p in model.named_parameters() if not n.startswith("vlm.") and n not in readout]
    assert expert_grads and all(g is not None for g in expert_grads)
    assert all(p.grad is None and not p.requires_grad for n, p in model.named_parameters() if n in readout)
    with_images = model.processor()(fake_samples(model.preset, 2, images=True))
    with pytest.raises(ConfigError, match="text-only"):
        model.compute_loss(with_images)
    # unfreezing (CPT) brings gradients back to the VLM and calls the vision tower
    model.configure_stage(freeze_backbone=False, text_only=False)
    model.zero_grad()
    model.compute_loss(with_images)[0].backward()
    assert calls and any(p.grad is not None and p.grad.abs().sum() > 0 for p in model.vlm.parameters())
    assert all(p.requires_grad and p.grad is not None for n, p in model.named_parameters() if n in readout)


def test_frozen_backbone_training_loss_equals_the_joint_path():
    """pi0 with a frozen VLM trains through the prefix KV cache: same loss as the joint pass."""
    model, batch = model_and_batch("pi0-tiny")
    joint, _ = model.compute_loss(batch)
    model.configure_stage(freeze_backbone=True, text_only=False)
    cached, _ = model.compute_loss(batch)
    assert torch.allclose(joint, cached, atol=1e-5)


def test_vl_loss_enters_the_total_and_reaches_the_lm_head():
    torch.manual_seed(0)
    model = build_model(get_preset("qwen-vla-tiny"))
    samples = fake_samples(model.preset, 3, images=True)
    samples.append(VLASample(None, "What colour is the cup?", [("ego", np.zeros((32, 32, 3), np.uint8))],
                             actions=np.zeros((16, 32), np.float32), answer="The cup is red."))
    batch = model.processor()(samples)
    loss, metrics = model.compute_loss(batch, generator=torch.Generator().manual_seed(0))
    assert metrics["loss"] == pytest.approx(metrics["loss_act"] + 0.1 * metrics["loss_vl"], rel=1e-5)
    assert metrics["loss_vl"] == pytest.approx(np.log(len(model.tokenizer)), rel=0.1)  # random init ~ uniform
    loss.backward()
    assert model.vlm.lm_head.weight.grad is not None and model.vlm.lm_head.weight.grad.abs().sum() > 0


@pytest.mark.parametrize("name", PRESETS)
def test_save_and_from_pretrained_give_identical_outputs(name, tmp_path):
    model, batch = model_and_batch(name)
    randomize_expert_(model)
    model.eval()
    model.save_pretrained(tmp_path / "ckpt")
    again = from_pretrained(tmp_path / "ckpt").eval()
    assert type(again) is type(model) and again.preset == model.preset
    with torch.no_grad():
        assert torch.equal(model.compute_loss(batch)[0], again.compute_loss(batch)[0])
        assert torch.equal(model.sample_actions(batch, noise=first_draw(batch)),
                           again.sample_actions(batch, noise=first_draw(batch)))
    assert again.processor()(fake_samples(again.preset, 2))["input_ids"].equal(
        model.processor()(fake_samples(model.preset, 2))["input_ids"])


@pytest.mark.parametrize("name", PRESETS)
def test_backbone_loads_with_transformers_from_pretrained(name, tmp_path):
    """The full-size path (``backbone.pretrained_path``) on a tiny VLM we save ourselves."""
    model, batch = model_and_batch(name)
    model.vlm.save_pretrained(str(tmp_path))
    model.tokenizer.save_pretrained(str(tmp_path))
    loaded = build_model(model.preset, backbone_path=str(tmp_path))
    mine, theirs = model.vlm.state_dict(), loaded.vlm.state_dict()
    assert mine.keys() == theirs.keys()
    assert all(torch.equal(mine[k], theirs[k]) for k in mine)
    model.eval(), loaded.eval()
    with torch.no_grad():
        if name.startswith("qwen"):
            assert torch.equal(model.encode(batch), loaded.encode(batch))
        else:
            assert torch.equal(model.prefix_hidden_states(batch), loaded.prefix_hidden_states(batch))
    with pytest.raises(ConfigError, match="pretrained_path"):
        build_model(model.preset, backbone_path=str(tmp_path / "missing"))


@pytest.mark.parametrize("name", PRESETS)
def test_policy_predicts_a_native_chunk_unnormalised_with_the_stats(name):
    torch.manual_seed(0)
    model = build_model(get_preset(name))
    randomize_expert_(model)
    body = load_embodiment("widowx")
    rng = np.random.default_rng(0)
    stats = ChannelStats.from_array(rng.normal(size=(200, body.num_action_channels)) * 3 + 1)
    state_stats = ChannelStats.from_array(rng.normal(size=(200, body.num_state_channels)))
    policy = Policy(model, {"widowx": stats}, {"widowx": state_stats}, clip="none")  # the un-normalisation alone
    obs = {"embodiment": "widowx", "instruction": "put the spoon on the towel",
           "images": {"third_person": rng.integers(0, 256, (40, 50, 3), dtype=np.uint8)},
           "state": rng.normal(size=body.num_state_channels)}
    noise = torch.randn(model.preset.action.horizon, model.preset.action.action_dim)
    chunk = policy.predict(obs, noise=noise)
    steps = min(body.chunk_size, model.preset.action.horizon)
    assert chunk.shape == (steps, body.num_action_channels)
    batch = model.processor()([policy.sample(obs)])
    normalised = model.sample_actions(batch, noise=noise[None])[0].numpy()[:steps, : body.num_action_channels]
    # the inverse of docs/design.md, "The unified action space"'s formulas, written out (not the normaliser under test)
    if model.preset.action.normalization == "quantile":  # a = (x + 1) / 2 (q99 - q01) + q01
        expected = (normalised + 1) / 2 * (stats.q99 - stats.q01) + stats.q01
    else:  # z-score: a = x std + mean
        expected = normalised * stats.std + stats.mean
    assert np.allclose(chunk, expected, atol=1e-5)
    assert np.abs(chunk - normalised).max() > 0.1
    with pytest.raises(ConfigError, match="no action stats"):
        policy.predict({**obs, "dataset": "bridge"})


def test_policy_feeds_views_in_the_prompts_camera_order_whatever_the_dict_order():
    """A vector env's Dict space sorts view names (cam_wrist before third_person); the policy
    must still feed the views in the order the data pipeline trained on (the prompt's cameras)."""
    torch.manual_seed(0)
    model = build_model(get_preset("qwen-vla-tiny"))
    randomize_expert_(model)
    body = load_embodiment("sim_arm")
    assert list(body.cameras) == ["third_person", "cam_wrist"]
    rng = np.random.default_rng(0)
    stats = ChannelStats.from_array(rng.normal(size=(200, body.num_action_channels)))
    policy = Policy(model, {"sim_arm": stats})
    third, wrist = (rng.integers(0, 256, (64, 64, 3), dtype=np.uint8) for _ in range(2))
    obs = {"embodiment": "sim_arm", "instruction": "put the red cube on the green square"}
    camera_order = {**obs, "images": {"third_person": third, "cam_wrist": wrist}}
    sorted_order = {**obs, "images": {"cam_wrist": wrist, "third_person": third}}
    assert [view for view, _ in policy.sample(sorted_order).images] == ["third_person", "cam_wrist"]
    noise = torch.randn(model.preset.action.horizon, model.preset.action.action_dim)
    assert np.array_equal(policy.predict(camera_order, noise=noise), policy.predict(sorted_order, noise=noise))
    swapped = {**obs, "images": {"third_person": wrist, "cam_wrist": third}}
    assert not np.allclose(policy.predict(camera_order, noise=noise), policy.predict(swapped, noise=noise))
    with pytest.raises(ConfigError, match="'ego'"):
        policy.sample({**obs, "images": {"ego": third}})


def train_fixed_batch(name, steps, lr=3e-3, images=True, seed=0):
    torch.manual_seed(seed)
    model = build_model(get_preset(name))
    batch = model.processor()(fake_samples(model.preset, 5, seed=seed, images=images))
    optimizer = torch.optim.AdamW(model.parameters(), lr=lr, weight_decay=0.0)
    generator = torch.Generator().manual_seed(seed)
    losses = []
    model.train()
    for _ in range(steps):
        loss, metrics = model.compute_loss(batch, generator=generator)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
        optimizer.step()
        optimizer.zero_grad()
        losses.append(metrics["loss"])
    model.eval()
    noise = torch.randn(batch["actions"].shape, generator=torch.Generator().manual_seed(seed + 1))
    sampled = model.sample_actions(batch, noise=noise)
    return losses, per_sample_error(sampled, batch), per_sample_error(torch.zeros_like(sampled), batch)


def per_sample_error(sampled, batch) -> float:
    """Mean |error| over each sample's valid cells, then over samples: every body counts the same,
    as in the loss (a 32-channel body learns each channel ~10x slower than a 3-channel one)."""
    mask = batch["action_mask"]
    errors = [(sampled[i] - batch["actions"][i]).abs()[mask[i]].mean() for i in range(len(mask))]
    return float(torch.stack(errors).mean())


@pytest.mark.parametrize("name", PRESETS)
def test_a_few_steps_on_one_batch_reduce_the_loss(name):
    losses, _, _ = train_fixed_batch(name, steps=20, images=False)
    assert np.mean(losses[-5:]) < 0.8 * np.mean(losses[:5])


@pytest.mark.slow
@pytest.mark.parametrize("name", PRESETS)
def test_overfit_one_mixed_batch(name):
    """400 steps on one fixed batch of 5 embodiments (with images): loss < 0.3 and the chunk
    sampled from fixed noise lands within 0.25 mean |error| of the target (predicting zeros: 0.39).

    Measured (2 CPU cores, seed 0): pi0-tiny error 0.18, qwen-vla-tiny error 0.12; both losses ~0.15-0.25."""
    losses, error, baseline = train_fixed_batch(name, steps=400)
    assert np.mean(losses[-20:]) < 0.3
    assert error < 0.25 < baseline


@pytest.mark.parametrize("name", ["qwen-vla-tiny", "pi0-tiny-qwen-stream", "pi0-tiny"])
def test_a_pretrained_tokenizer_without_camera_tags_gets_them(name, tmp_path):
    """Released tokenizers lack our view tags: loading adds them and grows the embeddings. pi0's
    openpi prefix never uses them: only image tokens and BOS, which a PaliGemma tokenizer has."""
    from unified_vla.embodiment import TAG_END, TAG_START
    from unified_vla.models.backbone import backbone_class
    from unified_vla.models.configuration import backbone_config
    from unified_vla.models.tokenizer import SPECIAL_TOKENS, build_tokenizer, special_token_ids

    preset = get_preset(name)
    plain = tuple(t for t in SPECIAL_TOKENS if t not in (TAG_START, TAG_END))
    tokenizer = build_tokenizer(plain)
    assert TAG_START not in tokenizer.get_vocab()
    vlm = backbone_class(preset)(backbone_config(preset, len(tokenizer), special_token_ids(tokenizer, plain)))
    vlm.save_pretrained(str(tmp_path))
    tokenizer.save_pretrained(str(tmp_path))
    model = build_model(preset, backbone_path=str(tmp_path))
    assert model.vlm.get_input_embeddings().num_embeddings == len(tokenizer) + 2 == len(model.tokenizer)
    batch = model.processor()(fake_samples(preset, 3))
    tag_id = model.tokenizer.convert_tokens_to_ids(TAG_START)
    tags = 0 if preset.backbone.prompt_format == "openpi" else 6  # one single-token tag per view
    assert batch["num_views"].sum() == 6 and (batch["input_ids"] == tag_id).sum() == tags
    loss, _ = model.compute_loss(batch)
    assert torch.isfinite(loss)


def test_context_cached_qwen_vla_sampling_equals_uncached_recomputation():
    model, batch = model_and_batch("qwen-vla-tiny", overrides={"expert.context_cached": True})
    randomize_expert_(model)
    model.eval()
    cached = model.sample_actions(batch, noise=first_draw(batch), use_cache=True)
    uncached = model.sample_actions(batch, noise=first_draw(batch), use_cache=False)
    assert torch.allclose(cached, uncached, atol=1e-5)
    # the expert moved the chunk away from its noise (noise alone would pass a "not zero" guard)
    assert (cached - first_draw(batch) * batch["action_mask"]).abs().max() > 0.1
    # and the cached variant trains through the same code path
    loss, _ = model.compute_loss(batch)
    loss.backward()
    assert model.expert.blocks[0].qkv.weight.grad.abs().sum() > 0


@pytest.mark.parametrize("name", PRESETS)
def test_pooled_context_is_the_mean_of_valid_vlm_states(name):
    model, batch = model_and_batch(name)
    model.eval()
    with torch.no_grad():
        context = model.prepare_context(batch, use_cache=True)
        hidden, valid = model.context_states(context)
        pooled = model.pooled_context(context)
    assert pooled.shape == (5, model.preset.backbone.text_hidden_size)
    for i in range(5):
        assert torch.allclose(pooled[i], hidden[i][valid[i]].mean(0), atol=1e-5)
    assert not torch.allclose(pooled[0], pooled[1])


@pytest.mark.parametrize("name", PRESETS)
def test_several_noise_draws_per_observation_average_the_single_draw_losses(name):
    """flow.noise_samples = 3: one context encoding, the loss is the mean of the 3 one-draw losses."""
    model, batch = model_and_batch(name, batch_size=4, overrides={"flow.noise_samples": 3})
    randomize_expert_(model)
    g = torch.Generator().manual_seed(7)
    noise = torch.randn((3 * 4, *batch["actions"].shape[1:]), generator=g)  # draw-major
    tau = torch.rand(12, generator=g)
    loss, _ = model.compute_loss(dict(batch, noise=noise, tau=tau))
    single = FlowVLA.__new__(type(model))  # the same weights, one draw per observation
    single.__dict__ = dict(model.__dict__, preset=get_preset(name, {"flow.noise_samples": 1}))
    singles = [single.compute_loss(dict(batch, noise=noise[4 * d : 4 * d + 4], tau=tau[4 * d : 4 * d + 4]))[0]
               for d in range(3)]
    assert torch.allclose(loss, torch.stack(singles).mean(), atol=1e-5)
    assert not torch.allclose(singles[0], singles[1])  # the draws do differ
    with pytest.raises(ConfigError, match=r"noise\.shape"):
        model.compute_loss(dict(batch, noise=noise[:4], tau=tau[:4]))
