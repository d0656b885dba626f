"""The instruction-conditioned spatial readout (``expert.readout_conditioning: instruction``).

It FiLMs each visual token's VLM state by a pool of the instruction's own tokens before the readout pools
them by grid cell. What must hold: the processor marks exactly the instruction's tokens; padding and the
other samples of a batch never change a sample's readout; the instruction reaches the readout through the
FiLM (another instruction, same image: another condition) once the FiLM is not the identity; the parameters
are image-only (no gradient without images, as T2A trains) and off by default.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from unified_vla.errors import ConfigError
from unified_vla.models.flow_vla import visual_token_index
from unified_vla.models.modeling import build_model
from unified_vla.models.processing import VLASample
from unified_vla.presets import get_preset


@pytest.fixture(scope="module")
def model():
    torch.manual_seed(0)
    return build_model(get_preset("qwen-vla-tiny-film")).eval()


def _image(seed: int) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 255, (64, 64, 3), dtype=np.uint8)


def test_processor_marks_exactly_the_instruction_tokens(model):
    processor = model.processor()
    instructions = ["go to the red doorway please", "drive to the blue box", "now park next to the green column"]
    batch = processor([VLASample("sim_base", text, [("ego", _image(0))]) for text in instructions])
    for row, text in enumerate(instructions):
        marked = batch["input_ids"][row][batch["instruction_mask"][row]]
        assert processor.tokenizer.decode(marked).strip() == text
    assert not (batch["instruction_mask"] & ~batch["attention_mask"].bool()).any()  # never a pad token
    assert "instruction_mask" not in build_model(get_preset("qwen-vla-tiny")).processor()(
        [VLASample("sim_base", instructions[0], [("ego", _image(0))])])  # other presets' batches unchanged


def test_padding_and_batch_mates_never_change_a_samples_readout(model):
    processor = model.processor()
    short = VLASample("sim_base", "go to the red door", [("ego", _image(1))])
    long = VLASample("sim_base", "i want you to make your way to the yellow column, please", [("ego", _image(2))])
    with torch.no_grad():
        alone = model.prepare_context(processor([short])).observation  # [1, d]
        together = model.prepare_context(processor([short, long])).observation  # [2, d], the short one padded
    torch.testing.assert_close(together[:1], alone, atol=1e-5, rtol=1e-5)


def test_the_instruction_reaches_the_readout_through_the_film(model):
    processor = model.processor()
    samples = [VLASample("sim_base", text, [("ego", _image(3))]) for text in ("go to the red door", "go to the blue door")]
    batch = processor(samples)
    expert = model.expert
    with torch.no_grad():
        hidden = model.encode(batch)
        text = batch["instruction_mask"]
        index = visual_token_index(batch)
        film_off = expert.spatial_readout(hidden, index, text)
        # the same visual states under the two instructions: only the FiLM can tell them apart
        same_visual = hidden.clone()
        is_visual = index >= 0
        same_visual[1][is_visual[1]] = hidden[0][is_visual[0]]
        identity = expert.spatial_readout(same_visual, index, text)
        torch.testing.assert_close(identity[0], identity[1])  # FiLM at its identity init: the text is not read
        torch.nn.init.normal_(expert.readout_film.weight, std=0.5)
        try:
            conditioned = expert.spatial_readout(same_visual, index, text)
        finally:
            torch.nn.init.zeros_(expert.readout_film.weight)
    assert (conditioned[0] - conditioned[1]).abs().max() > 1e-3
    assert film_off.shape == (2, expert.width)


def test_film_parameters_are_image_only_and_need_the_readout():
    model = build_model(get_preset("qwen-vla-tiny-film"))
    names = {id(p) for p in model.image_only_parameters()}
    film = [model.expert.instruction_query, *model.expert.readout_film.parameters(), *model.expert.readout_mix.parameters()]
    assert all(id(p) in names for p in film)
    processor = model.processor()
    text_only = processor([VLASample("sim_base", "go to the red door", [])])
    text_only["actions"] = torch.zeros(1, 16, 32)
    loss, _ = model.compute_loss(text_only)
    loss.backward()
    assert all(p.grad is None or not p.grad.any() for p in film)  # T2A-style text-only batches never train them
    with pytest.raises(ConfigError, match="expert.readout_conditioning"):
        get_preset("qwen-vla-tiny", {"expert.spatial_readout_views": 0, "expert.readout_conditioning": "instruction"})
    assert get_preset("qwen-vla-tiny").expert.readout_conditioning == "none"
