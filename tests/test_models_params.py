"""Parameter counts on the meta device: the paper's breakdown for the full sizes, cheap tiny sizes."""

from __future__ import annotations

import pytest
import torch

from unified_vla.models.modeling import build_model
from unified_vla.models.param_report import count, parameter_breakdown
from unified_vla.presets import get_preset




@pytest.fixture(scope="module")
def qwen_full_rows():
    return {row.component: row for row in parameter_breakdown(get_preset("qwen-vla-full"))}


def test_qwen_vla_full_dit_reproduces_the_paper_breakdown(qwen_full_rows):
    rows = qwen_full_rows
    assert rows["DiT expert total"].ours == pytest.approx(1.15e9, rel=0.03)
    assert rows["DiT block (one)"].ours == pytest.approx(70.8e6, rel=0.01)
    assert rows["DiT blocks (x16)"].ours == 16 * rows["DiT block (one)"].ours
    for component, paper in (("action MLPs (in K->d->d, out d->d->K)", 4.9e6), ("adapter (VLM width -> DiT width)", 3.9e6),
                             ("timestep embedding (256 -> d -> d)", 2.8e6), ("output AdaLN (d -> 2d)", 4.7e6)):
        assert rows[component].ours == pytest.approx(paper, rel=0.03), component
        assert rows[component].paper == paper
    # exact formulas at d = 1536, K = 32, VLM width 2560
    d, k = 1536, 32
    assert rows["adapter (VLM width -> DiT width)"].ours == 2560 * d + d
    assert rows["output AdaLN (d -> 2d)"].ours == d * 2 * d + 2 * d
    assert rows["timestep embedding (256 -> d -> d)"].ours == 256 * d + d + d * d + d
    dit_parts = ["DiT blocks (x16)", "action MLPs (in K->d->d, out d->d->K)", "adapter (VLM width -> DiT width)",
                 "timestep embedding (256 -> d -> d)", "output AdaLN (d -> 2d)"]
    assert sum(rows[c].ours for c in dit_parts) == rows["DiT expert total"].ours
    assert rows["model total"].ours == rows["VLM total"].ours + rows["DiT expert total"].ours


def test_pi0_full_is_about_3_3b():
    rows = {row.component: row for row in parameter_breakdown(get_preset("pi0-full"))}
    assert rows["model total"].ours == pytest.approx(3.3e9, rel=0.05)
    assert rows["VLM total (PaliGemma)"].ours == pytest.approx(3.0e9, rel=0.05)
    assert rows["action expert total"].ours == pytest.approx(300e6, rel=0.08)
    assert rows["VLM total (PaliGemma)"].ours + rows["action expert total"].ours == rows["model total"].ours


def test_full_models_live_on_the_meta_device():
    model = build_model(get_preset("pi0-full"), device="meta")
    assert all(p.device.type == "meta" for p in model.parameters())
    assert model.tokenizer is None


@pytest.mark.parametrize("name", ["qwen-vla-tiny", "pi0-tiny"])
def test_tiny_models_stay_tiny(name):
    model = build_model(get_preset(name))
    assert count([model]) < 2_000_000
    assert all(p.device.type == "cpu" and p.dtype == torch.float32 for p in model.parameters())


def test_full_attention_interval_sets_the_qwen_layer_pattern():
    from unified_vla.models.configuration import backbone_config
    from unified_vla.models.backbone import placeholder_special_ids

    def layer_types(name: str) -> list[str]:
        preset = get_preset(name)
        config = backbone_config(preset, 1024, placeholder_special_ids(1024))
        return list(config.text_config.layer_types)

    published = layer_types("qwen-vla-full")  # the released hybrid: 3 Gated-DeltaNet, then full attention
    assert published[:4] == ["linear_attention"] * 3 + ["full_attention"] and len(published) == 32
    assert published.count("full_attention") == 8
    assert layer_types("qwen-vla-tiny") == ["full_attention"] * 4  # the CPU-sized choice


def test_qwen_rotary_keeps_the_release_and_gives_tiny_heads_width_positions():
    from unified_vla.models.configuration import qwen_rope_parameters

    released = qwen_rope_parameters(256)  # Qwen3.5 as published: 64 of 256 dims, 11 / 11 / 10 frequencies
    assert released["partial_rotary_factor"] == 0.25 and released["mrope_section"] == [11, 11, 10]
    tiny = qwen_rope_parameters(get_preset("qwen-vla-tiny").backbone.text_head_dim)
    assert tiny["mrope_section"] == [3, 3, 2] and tiny["partial_rotary_factor"] == 1.0
    model = build_model(get_preset("qwen-vla-tiny"))
    rotary = model.vlm.model.language_model.rotary_emb
    assert len(rotary.inv_freq) == sum(rotary.mrope_section) == 8  # every grid axis has frequencies of its own
    cos, _ = rotary(torch.zeros(1), torch.tensor([[[0, 0]], [[0, 0]], [[0, 1]]]))  # two tokens, columns 0 and 1
    width_dims = [2, 5]  # interleaved t / h / w: the width frequencies sit at 2, 5 (mod 3 == 2)
    assert not torch.allclose(cos[0, 0, width_dims], cos[0, 1, width_dims])
