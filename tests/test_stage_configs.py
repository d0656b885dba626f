"""Every shipped stage config validates; bad configs and overrides name file, field and value."""

from __future__ import annotations

import pytest
import yaml

from unified_vla.errors import ConfigError
from unified_vla.presets import base_preset_names, preset_names
from unified_vla.training.config import (
    STAGE_CONFIG_DIR,
    load_stage_config,
    parse_overrides,
    shipped_config_files,
    shipped_config_paths,
    shipped_stage_config,
)

STAGES = ("t2a", "cpt", "sft")


@pytest.mark.parametrize("preset", preset_names())
def test_every_preset_resolves_its_stage_configs(preset):
    from unified_vla.presets import get_preset

    size = get_preset(preset).size
    for stage in STAGES:
        config = shipped_stage_config(stage, preset)
        assert config.preset == preset and config.stage == stage and config.warmup_steps <= config.steps
        assert shipped_config_files(stage, preset)[0] == STAGE_CONFIG_DIR / size / f"{stage}.yaml"


def test_configs_are_keyed_by_size_and_every_file_is_used():
    """Both families and every ablation of a size share its files: 4 per size, not 4 per preset."""
    used = {path for preset in preset_names() for stage in (*STAGES, "rl") for path in shipped_config_files(stage, preset)}
    assert used == set(shipped_config_paths())
    assert {path.parent.name for path in shipped_config_paths()} == {"tiny", "small", "full"}
    for size_file in shipped_config_paths():
        assert "preset" not in yaml.safe_load(size_file.read_text()), size_file
    same = {preset: shipped_stage_config("cpt", preset).model_dump(exclude={"preset"}) for preset in base_preset_names()}
    assert same["qwen-vla-tiny"] == same["pi0-tiny"]


def test_a_family_file_overrides_only_its_fields(tmp_path, monkeypatch):
    import unified_vla.training.config as config_module

    for size in ("tiny",):
        (tmp_path / size / "pi0").mkdir(parents=True)
        (tmp_path / size / "cpt.yaml").write_text((STAGE_CONFIG_DIR / size / "cpt.yaml").read_text())
    (tmp_path / "tiny" / "pi0" / "cpt.yaml").write_text("lr: 0.002\n")
    monkeypatch.setattr(config_module, "STAGE_CONFIG_DIR", tmp_path)
    qwen, pi0 = shipped_stage_config("cpt", "qwen-vla-tiny"), shipped_stage_config("cpt", "pi0-tiny")
    assert pi0.lr == 0.002 and qwen.lr != 0.002
    assert pi0.model_dump(exclude={"preset", "lr"}) == qwen.model_dump(exclude={"preset", "lr"})
    (tmp_path / "tiny" / "pi0" / "cpt.yaml").write_text("preset: pi0-tiny\n")
    with pytest.raises(ConfigError, match="keyed by size") as err:
        shipped_stage_config("cpt", "pi0-tiny")
    assert err.value.field == "preset"


def test_an_unknown_preset_or_stage_is_named():
    with pytest.raises(ConfigError) as err:
        shipped_stage_config("cpt", "qwen-vla-tiyn")
    assert err.value.field == "preset" and "qwen-vla-tiny" in err.value.suggestions
    with pytest.raises(ConfigError) as err:
        shipped_stage_config("pretrain", "qwen-vla-tiny")
    assert err.value.field == "stage"


def test_a_config_file_takes_the_preset_it_lacks_and_refuses_another(tmp_path):
    path = tmp_path / "cpt.yaml"
    path.write_text(shipped_config_files("cpt", "qwen-vla-tiny")[0].read_text())
    assert load_stage_config(path, preset="pi0-tiny").preset == "pi0-tiny"
    with pytest.raises(ConfigError) as err:
        load_stage_config(path)
    assert err.value.field == "preset" and err.value.source == str(path)
    path.write_text(path.read_text() + "preset: qwen-vla-tiny\n")
    with pytest.raises(ConfigError, match="but --preset is 'pi0-tiny'"):
        load_stage_config(path, preset="pi0-tiny")


def _write(tmp_path, **changes):
    data = {**yaml.safe_load(shipped_config_files("cpt", "qwen-vla-tiny")[0].read_text()), "preset": "qwen-vla-tiny"}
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
    data = {**yaml.safe_load(shipped_config_files("sft", "qwen-vla-tiny")[0].read_text()), "preset": "qwen-vla-tiny"}
    data.pop("branch")
    path = tmp_path / "sft.yaml"
    path.write_text(yaml.safe_dump(data))
    with pytest.raises(ConfigError) as err:
        load_stage_config(path)
    assert err.value.field == "branch"


def test_cli_overrides_parse_and_revalidate():
    overrides = parse_overrides(["lr=3e-4", "bf16=true", "steps=30", "mixture=data_mixtures/rl.yaml"])
    assert overrides == {"lr": 3e-4, "bf16": True, "steps": 30, "mixture": "data_mixtures/rl.yaml"}
    config = shipped_stage_config("t2a", "qwen-vla-tiny", overrides)
    assert (config.lr, config.bf16, config.steps) == (3e-4, True, 30)
    with pytest.raises(ConfigError) as err:
        shipped_stage_config("t2a", "qwen-vla-tiny", {"stpes": 3})
    assert err.value.field == "stpes" and "steps" in err.value.suggestions
    with pytest.raises(ConfigError) as err:
        parse_overrides(["lr"])
    assert err.value.field == "--set"


def _float_fields(schema) -> list[str]:
    return [name for name, field in schema.model_fields.items() if "float" in str(field.annotation)]


@pytest.mark.parametrize("value", [float("inf"), float("-inf"), float("nan")], ids=["inf", "-inf", "nan"])
def test_every_float_field_of_every_config_refuses_a_non_finite_value(value):
    """``inf`` was accepted for noise_level, progress_reward, weight_decay, critic_lr_mult, ... and caught only
    later as "weights hold NaN/inf" without the field (issue 38)."""
    from unified_vla.rl.config import RLConfig, shipped_rl_config
    from unified_vla.training.config import StageConfig

    cases = [(name, lambda o: shipped_stage_config("cpt", "qwen-vla-tiny", o)) for name in _float_fields(StageConfig)]
    cases += [(name, lambda o: shipped_rl_config("qwen-vla-tiny", o)) for name in _float_fields(RLConfig)]
    assert len(cases) > 15
    for name, load in cases:
        with pytest.raises(ConfigError) as err:
            load({name: value})
        assert err.value.field == name, name


@pytest.mark.parametrize("seed", [2**31, 2**63, 20_000_000_000_000, -1])
def test_a_seed_out_of_range_is_one_line_naming_it(seed):
    from unified_vla.rl.config import shipped_rl_config

    for load in (lambda o: shipped_stage_config("t2a", "qwen-vla-tiny", o), lambda o: shipped_rl_config("qwen-vla-tiny", o)):
        with pytest.raises(ConfigError) as err:
            load({"seed": seed})
        assert err.value.field == "seed"
