"""Every shipped stage config validates; bad configs and overrides name file, field and value."""

from __future__ import annotations

import pytest
import yaml

from unified_vla.errors import ConfigError
from unified_vla.presets import preset_names
from unified_vla.training.config import (
    default_config_path,
    load_stage_config,
    parse_overrides,
    shipped_stage_configs,
)

SHIPPED = shipped_stage_configs()


def test_every_preset_has_its_stage_configs():
    from unified_vla.cli.stage import resolve_config
    from unified_vla.presets import ablation_parent, base_preset_names

    for preset in base_preset_names():
        for stage in ("t2a", "cpt", "sft", "rl"):
            assert default_config_path(stage, preset).exists(), (preset, stage)
    for preset in set(preset_names()) - set(base_preset_names()):  # ablations: the parent's, for this preset
        config = resolve_config("cpt", preset, None, None, None, [])
        parent = load_stage_config(default_config_path("cpt", ablation_parent(preset)))
        assert config.preset == preset and config.model_dump(exclude={"preset"}) == parent.model_dump(exclude={"preset"})


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: f"{p.parent.name}/{p.stem}")
def test_shipped_config_validates_and_sits_where_it_says(path):
    config = load_stage_config(path)
    assert config.preset == path.parent.name and config.stage == path.stem
    assert config.warmup_steps <= config.steps


def _write(tmp_path, **changes):
    data = yaml.safe_load(default_config_path("cpt", "qwen-vla-tiny").read_text())
    data.update(changes)
    path = tmp_path / "cpt.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


@pytest.mark.parametrize(
    ("changes", "field", "value"),
    [
        ({"steps": 0}, "steps", 0),
        ({"steps": "many"}, "steps", "many"),
        ({"lr": -1.0}, "lr", -1.0),
        ({"preset": "qwen-vla-tiyn"}, "preset", "qwen-vla-tiyn"),
        ({"branch": "teleop"}, "branch", "teleop"),
        ({"warmup_steps": 10_000}, "warmup_steps", 10_000),
        ({"optimiser": "sgd"}, "optimiser", "sgd"),
        ({"distributed": "deepspeed"}, "distributed", "deepspeed"),
    ],
)
def test_bad_config_names_file_field_and_value(tmp_path, changes, field, value):
    path = _write(tmp_path, **changes)
    with pytest.raises(ConfigError) as err:
        load_stage_config(path)
    assert err.value.source == str(path) and err.value.field == field and err.value.value == value


def test_sft_needs_a_branch(tmp_path):
    data = yaml.safe_load(default_config_path("sft", "qwen-vla-tiny").read_text())
    data.pop("branch")
    path = tmp_path / "sft.yaml"
    path.write_text(yaml.safe_dump(data))
    with pytest.raises(ConfigError) as err:
        load_stage_config(path)
    assert err.value.field == "branch"


def test_cli_overrides_parse_and_revalidate():
    overrides = parse_overrides(["lr=3e-4", "bf16=true", "steps=30", "mixture=data_mixtures/rl.yaml"])
    assert overrides == {"lr": 3e-4, "bf16": True, "steps": 30, "mixture": "data_mixtures/rl.yaml"}
    config = load_stage_config(default_config_path("t2a", "qwen-vla-tiny"), overrides)
    assert (config.lr, config.bf16, config.steps) == (3e-4, True, 30)
    with pytest.raises(ConfigError) as err:
        load_stage_config(default_config_path("t2a", "qwen-vla-tiny"), {"stpes": 3})
    assert err.value.field == "stpes" and "steps" in err.value.suggestions
    with pytest.raises(ConfigError) as err:
        parse_overrides(["lr"])
    assert err.value.field == "--set"
