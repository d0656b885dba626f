"""The readout regression auxiliary (``loss.lambda_readout``, ablation ``qwen-vla-tiny-readout-aux``).

A linear head on the spatial readout guesses each sample's mean normalised action over its supervised steps; its
squared error is added to the loss. What must hold: off by default (no head, the loss bit-identical to the parent's);
on, the loss is the parent's plus lambda x the error computed by hand; padded channels and steps never enter it, a
sample without images adds nothing, and the head's gradient reaches the readout gate.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from unified_vla.models.modeling import build_model
from unified_vla.models.processing import VLASample
from unified_vla.presets import get_preset

LAMBDA = 2.0


def _image(seed: int) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 255, (64, 64, 3), dtype=np.uint8)


def _samples():
    rng = np.random.default_rng(0)
    from unified_vla.action_space import pack_actions
    from unified_vla.embodiment import load_embodiment

    out = []
    for i, (name, views) in enumerate((("sim_base", ["ego"]), ("sim_base", ["ego"]), ("sim_base", []))):
        body = load_embodiment(name)
        actions, mask = pack_actions(rng.uniform(-1, 1, (body.chunk_size, body.num_action_channels)).astype(np.float32), 16, 32)
        out.append(VLASample(name, f"go to the red door {i}", [(v, _image(i)) for v in views], actions, mask))
    return out


def _draws(model, batch, seed=1):
    g = torch.Generator().manual_seed(seed)
    b, (h, k) = batch["actions"].shape[0], batch["actions"].shape[1:]
    d = model.preset.flow.noise_samples
    return torch.randn(d * b, h, k, generator=g), torch.rand(d * b, generator=g)


@pytest.fixture(scope="module")
def pair():
    torch.manual_seed(0)
    base = build_model(get_preset("qwen-vla-tiny"))
    torch.manual_seed(0)
    aux = build_model(get_preset("qwen-vla-tiny", {"loss.lambda_readout": LAMBDA}))
    aux.load_state_dict(base.state_dict(), strict=False)  # the same weights; the aux model has its head besides
    return base, aux


def test_off_by_default_and_the_ablation_turns_it_on():
    assert get_preset("qwen-vla-tiny").loss.lambda_readout == 0
    assert not hasattr(build_model(get_preset("qwen-vla-tiny")).expert, "readout_head")
    assert get_preset("qwen-vla-tiny-readout-aux").loss.lambda_readout == 1.0


def test_the_loss_is_the_parents_plus_lambda_times_the_hand_computed_error(pair):
    base, aux = pair
    batch = base.processor()(_samples())
    noise, tau = _draws(base, batch)
    with torch.no_grad():
        parent, _, _ = base.loss_terms(batch, noise, tau, with_vl=False)
        total, _, _ = aux.loss_terms(batch, noise, tau, with_vl=False)
        observation = aux.prepare_context(batch).observation  # [B, d]
        guess = aux.expert.readout_head(observation)  # [B, K]
    mask = batch["action_mask"].float()
    squared = []
    for row in range(2):  # the third sample has no images: it adds nothing
        active = mask[row].sum(0) > 0  # [K]
        target = (batch["actions"][row] * mask[row]).sum(0) / mask[row].sum(0).clamp(min=1)
        squared.append((guess[row] - target)[active].square())
    by_hand = torch.cat(squared).mean()
    torch.testing.assert_close(total, parent + LAMBDA * by_hand, atol=1e-5, rtol=1e-5)


def test_padding_never_enters_the_error_and_the_gradient_reaches_the_readout(pair):
    _, aux = pair
    batch = aux.processor()(_samples())
    with torch.no_grad():
        clean = aux.readout_regression_loss(aux.prepare_context(batch), batch)
        poisoned = dict(batch, actions=torch.where(batch["action_mask"], batch["actions"], torch.full_like(batch["actions"], 1e3)))
        assert torch.equal(aux.readout_regression_loss(aux.prepare_context(poisoned), poisoned), clean)
    aux.zero_grad()
    aux.readout_regression_loss(aux.prepare_context(batch), batch).backward()
    assert aux.expert.readout_gate.grad.abs().sum() > 0 and aux.expert.readout_head.weight.grad.abs().sum() > 0


def test_a_preset_without_a_spatial_readout_refuses_the_regression_naming_the_field():
    from unified_vla.errors import ConfigError

    for name, overrides in (("qwen-vla-tiny", {"expert.spatial_readout_views": 0}), ("pi0-tiny", {})):
        with pytest.raises(ConfigError, match="lambda_readout"):
            get_preset(name, {**overrides, "loss.lambda_readout": 1.0})
