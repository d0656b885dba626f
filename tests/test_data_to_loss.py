"""The 32-channel human-hands path end to end: dataset -> loader batch -> processor -> loss."""

from __future__ import annotations

import textwrap

import pytest
import torch

from unified_vla.models import modeling as models
from unified_vla.training import batches


@pytest.fixture(scope="module")
def hands_mixture(tmp_path_factory):
    from unified_vla.data.fake import write_fake_dataset
    from unified_vla.data.human_hands import generate_human_hands_dataset

    root = tmp_path_factory.mktemp("to_loss")
    generate_human_hands_dataset(root / "hands", episodes=2, frames=(18, 20), image_size=32, corpus_size=400)
    write_fake_dataset(root / "nav", "ground_robot", [12], image_size=32)
    (root / "m.yaml").write_text(textwrap.dedent("""\
        name: m
        datasets:
          - {path: hands, weight: 1, stages: [cpt]}
          - {path: nav, weight: 1, stages: [cpt]}
        """))
    return root / "m.yaml"


def test_human_hands_batch_reaches_the_masked_loss_with_gradients_on_all_32_channels(hands_mixture):
    from unified_vla.data.loader import MixtureLoader, open_mixture_for_preset
    from unified_vla.losses import masked_flow_matching_loss
    from unified_vla.presets import get_preset

    preset = get_preset("qwen-vla-tiny")
    opened = open_mixture_for_preset(hands_mixture, preset, data_root=hands_mixture.parent)
    batch = next(iter(MixtureLoader(opened, batch_size=6, seed=0)))
    hands = [i for i, name in enumerate(batch["embodiment"]) if name == "human_hands"]
    assert hands and len(hands) < 6  # both bodies in one batch
    assert all(int(batch["action_mask"][i].any(dim=0).sum()) == 32 for i in hands)

    torch.manual_seed(0)
    model = models.build_model(preset)
    model_batch = batches.batch_converter(model.processor(), 0)(batch)
    assert torch.equal(model_batch["action_mask"].bool(), batch["action_mask"])
    loss, metrics = model.compute_loss(model_batch)
    assert torch.isfinite(loss) and metrics["loss_act"] > 0
    # the loss sees the hands' last channels: perturbing the target there changes it, elsewhere (padding) not
    pred = torch.zeros_like(batch["actions"], requires_grad=True)
    masked_flow_matching_loss(pred, batch["actions"], batch["action_mask"]).backward()
    grad = pred.grad.abs().sum(dim=1)  # [B, K]
    for i in range(6):
        active = batch["action_mask"][i].any(dim=0)
        assert torch.all((grad[i] > 0) <= active) and (grad[i][active] > 0).sum() > 0
    assert all(bool((grad[i, 16:] > 0).any()) for i in hands)
