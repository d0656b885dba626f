"""Golden values per preset (tiny, fixed seeds): the loss and the first sampled values.

Why goldens here: nothing independent gives these exact numbers (a random-init network's output
has no closed form). They only say *that* something moved -- initialisation, tokenizer, prompt
layout, masking or sampling -- never whether it is right. The properties that say what is right
are elsewhere and do not depend on goldens: the flow maths in closed form
(``test_flow_closed_form.py``), padding invariance with randomised experts (``test_models_dit.py``,
``test_models_training.py``), train/inference parity (``test_policy_parity.py``).

A failure here is a question, not a chore: first find which change moved the numbers and check the
property tests agree it is intended. Regenerating is never the first response to a failure. Only
after that, regenerate with

    .venv/bin/python tests/test_models_golden.py

and paste the printed dictionary over ``GOLDEN`` below, saying in the commit what moved them.
"""

from __future__ import annotations

import pytest
import torch

from unified_vla.models.fake import fake_samples
from unified_vla.models.modeling import build_model
from unified_vla.presets import get_preset




GOLDEN = {
    'pi0-tiny': {'loss': 1.411913, 'sample': [-1.040768, 0.365844, -0.244487, -0.469219, -0.081548, 1.263876, -1.816327, -0.725479, 0.867516, -1.320664, 1.856785]},
    'qwen-vla-tiny': {'loss': 1.28823, 'sample': [0.272628, 0.97883, -0.586263, -1.303109, -0.05439, -1.116049, -0.413086, -2.282776, 2.355036, -1.042767, -0.933208]},
}


def golden_values(name: str) -> dict:
    torch.manual_seed(0)
    model = build_model(get_preset(name)).eval()
    g = torch.Generator().manual_seed(1)
    with torch.no_grad():  # leave adaLN-Zero so the DiT's output is not identically zero
        for param_name, param in model.named_parameters():
            if not param_name.startswith("vlm."):
                param.add_(torch.randn(param.shape, generator=g) * 0.05)
    batch = model.processor()(fake_samples(model.preset, 4, seed=0))
    draws = model.preset.flow.noise_samples
    batch["noise"] = torch.randn((draws * 4, *batch["actions"].shape[1:]), generator=g)
    batch["tau"] = torch.rand(draws * 4, generator=g)
    with torch.no_grad():
        loss, _ = model.compute_loss(batch)
        sample = model.sample_actions(batch, noise=batch["noise"][:4])
    first = torch.cat([sample[0, 0, :4], sample[1, 0, :3], sample[3, 1, 28:32]])
    return {"loss": round(float(loss), 6), "sample": [round(float(x), 6) for x in first]}


@pytest.mark.parametrize("name", sorted(GOLDEN))
def test_golden_values(name):
    values = golden_values(name)
    assert values["loss"] == pytest.approx(GOLDEN[name]["loss"], rel=1e-4, abs=1e-6)
    assert values["sample"] == pytest.approx(GOLDEN[name]["sample"], rel=1e-3, abs=1e-5)


if __name__ == "__main__":
    print("GOLDEN = {")
    for preset_name in sorted(GOLDEN):
        print(f"    {preset_name!r}: {golden_values(preset_name)!r},")
    print("}")
