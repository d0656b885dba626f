"""Presets are validated data: every shipped one validates; bad values name preset, field and value."""

from __future__ import annotations

import pytest
from pydantic import ValidationError

from unified_vla.embodiment import max_channels
from unified_vla.errors import ConfigError
from unified_vla.presets import (
    ABLATIONS,
    DEFAULT_PRESET,
    Preset,
    base_preset_names,
    get_preset,
    preset_names,
    validate_preset,
)

EXPECTED = {f"{family}-{size}" for family in ("qwen-vla", "pi0") for size in ("tiny", "small", "full")}


def test_the_six_presets_ship_and_validate():
    assert set(base_preset_names()) == EXPECTED and set(preset_names()) == EXPECTED | set(ABLATIONS)
    assert DEFAULT_PRESET == "qwen-vla-tiny"
    for name in preset_names():
        preset = get_preset(name)
        assert isinstance(preset, Preset) and preset.name == name
        assert preset.action.action_dim >= max_channels()


def test_the_two_designs_differ_where_the_papers_do():
    qwen, pi0 = get_preset("qwen-vla-full"), get_preset("pi0-full")
    assert (qwen.action.horizon, qwen.action.normalization, qwen.expert.architecture) == (16, "quantile", "dit")
    assert (pi0.action.horizon, pi0.action.normalization, pi0.expert.architecture) == (50, "zscore", "gemma_expert")
    assert (pi0.flow.time_distribution, pi0.flow.beta_alpha, pi0.flow.beta_beta) == ("beta", 1.5, 1.0)
    assert pi0.backbone.text_hidden_size == 2048 and pi0.backbone.text_layers == 18
    assert (pi0.expert.width, pi0.expert.mlp_dim) == (1024, 4096)
    assert qwen.expert.width == 1536 and qwen.expert.depth == 16
    assert qwen.flow.num_inference_steps == pi0.flow.num_inference_steps == 10


def test_pi0_presets_make_openpis_choices_and_the_ablation_keeps_qwen_vlas():
    for size in ("tiny", "small", "full"):
        pi0 = get_preset(f"pi0-{size}")
        assert (pi0.backbone.prompt_format, pi0.action.supervised_horizon, pi0.loss.reduction) == ("openpi", "horizon", "mean")
        qwen = get_preset(f"qwen-vla-{size}")
        assert (qwen.backbone.prompt_format, qwen.action.supervised_horizon, qwen.loss.reduction) == ("qwen_vla", "chunk", "masked")
    ablation = get_preset("pi0-tiny-qwen-stream")
    assert (ablation.backbone.prompt_format, ablation.action.supervised_horizon, ablation.loss.reduction) == (
        "qwen_vla", "chunk", "masked")
    assert ablation.model_dump(exclude={"name", "parent", "description", "backbone", "action", "loss"}) == \
        get_preset("pi0-tiny").model_dump(exclude={"name", "parent", "description", "backbone", "action", "loss"})


@pytest.mark.parametrize("name", sorted(ABLATIONS))
def test_each_ablation_differs_from_its_parent_in_exactly_its_overrides(name):
    spec = ABLATIONS[name]
    child, parent = get_preset(name), get_preset(spec["parent"])
    assert child.parent == spec["parent"] and child.name == name and child.description
    def flat(preset):
        out = {}
        for group, fields in preset.model_dump(exclude={"name", "parent", "description"}).items():
            if isinstance(fields, dict):
                out.update({f"{group}.{k}": v for k, v in fields.items()})
        return out
    differs = {k for k, v in flat(child).items() if flat(parent)[k] != v}
    assert differs == set(spec["overrides"])


def test_qwen_vla_full_uses_the_released_rotary_base():
    from unified_vla.models.backbone import placeholder_special_ids
    from unified_vla.models.configuration import backbone_config

    full = get_preset("qwen-vla-full")
    assert full.backbone.rope_theta == 1e7 and get_preset("qwen-vla-tiny").backbone.rope_theta == 1e4
    config = backbone_config(full, 1000, placeholder_special_ids(1000))
    assert config.text_config.rope_parameters["rope_theta"] == 1e7


def test_openpi_prompt_format_needs_paligemma():
    with pytest.raises(ConfigError) as err:
        get_preset("qwen-vla-tiny", {"backbone.prompt_format": "openpi"})
    assert err.value.field == "backbone.prompt_format"


def test_presets_are_frozen():
    preset = get_preset("qwen-vla-tiny")
    with pytest.raises(ValidationError, match="frozen"):
        preset.expert.depth = 99  # type: ignore[misc]
    with pytest.raises(ValidationError, match="frozen"):
        preset.name = "other"  # type: ignore[misc]


def test_overrides_revalidate():
    preset = get_preset("qwen-vla-tiny", {"expert.depth": 2, "flow.num_inference_steps": 4})
    assert preset.expert.depth == 2 and preset.flow.num_inference_steps == 4
    assert get_preset("qwen-vla-tiny").expert.depth != 2, "overrides must not leak into the registry"


BAD_OVERRIDES = {
    "K below the widest embodiment": ({"action.action_dim": 16}, "action.action_dim", 16),
    "wrong type": ({"expert.width": "big"}, "expert.width", "big"),
    "bool for int": ({"expert.depth": True}, "expert.depth", True),
    "out of range": ({"flow.num_inference_steps": 0}, "flow.num_inference_steps", 0),
    "unknown choice": ({"action.normalization": "minmax"}, "action.normalization", "minmax"),
    "heads do not divide": ({"backbone.text_kv_heads": 3}, "backbone.text_kv_heads", 3),
    "no full-attention layer": ({"backbone.full_attention_interval": 0}, "backbone.full_attention_interval", 0),
    "image not a patch multiple": ({"backbone.image_size": 40}, "backbone.image_size", 40),
    "dit width != heads x head_dim": ({"expert.width": 96}, "expert.head_dim", 16),
    "time range inverted": ({"flow.time_min": 0.5, "flow.time_max": 0.4}, "flow.time_min", 0.5),
    "pretrained path on a tiny size": ({"backbone.pretrained_path": "/models/x"}, "backbone.pretrained_path", "/models/x"),
    "wrong expert for the family": ({"expert.architecture": "gemma_expert"}, "expert.architecture", "gemma_expert"),
}


@pytest.mark.parametrize("case", list(BAD_OVERRIDES), ids=list(BAD_OVERRIDES))
def test_bad_values_name_preset_field_and_value(case):
    overrides, field, value = BAD_OVERRIDES[case]
    with pytest.raises(ConfigError) as err:
        get_preset("qwen-vla-tiny", overrides)
    assert err.value.field == field
    assert err.value.value == value
    assert "qwen-vla-tiny" in str(err.value) and field in str(err.value)


def test_pi0_expert_must_share_the_backbone_attention_geometry():
    with pytest.raises(ConfigError) as err:
        get_preset("pi0-tiny", {"expert.depth": 3})
    assert err.value.field == "expert.depth" and "backbone.text_layers" in err.value.allowed
    with pytest.raises(ConfigError) as err:
        get_preset("pi0-tiny", {"expert.context_cached": True})
    assert err.value.field == "expert.context_cached"
    with pytest.raises(ConfigError) as err:
        get_preset("pi0-tiny", {"expert.spatial_readout_views": 2})
    assert err.value.field == "expert.spatial_readout_views" and err.value.value == 2


def test_unknown_names():
    with pytest.raises(ConfigError) as err:
        get_preset("qwen-vla-tiyn")
    assert err.value.suggestions[0] == "qwen-vla-tiny"
    with pytest.raises(ConfigError) as err:
        get_preset("qwen-vla-tiny", {"expert.widht": 8})
    assert err.value.field == "expert.widht" and "expert.width" in err.value.suggestions
    with pytest.raises(ConfigError) as err:
        get_preset("qwen-vla-tiny", {"nothing.here": 8})
    assert err.value.field == "nothing.here"


def test_name_must_match_family_and_size():
    data = get_preset("pi0-tiny").model_dump()
    data["name"] = "pi0-huge"
    with pytest.raises(ConfigError) as err:
        validate_preset(data, source="my.yaml")
    assert err.value.field == "name" and err.value.source == "my.yaml"


def test_a_preset_saved_before_the_chain_field_gets_its_familys_chain():
    """Model folders written before ``chain`` existed hold a preset.json without it: each family's own recipe."""
    for name, t2a in (("qwen-vla-tiny", True), ("pi0-tiny", False)):
        data = get_preset(name).model_dump()
        del data["chain"]
        assert validate_preset(data, source="old preset.json").chain.t2a is t2a
    assert get_preset("qwen-vla-tiny-no-t2a").chain.t2a is False
