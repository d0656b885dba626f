"""Stage configs: one validated YAML per stage and model size, ``stages/configs/<size>/<stage>.yaml``.

The shipped configs are keyed by what differs: both families (Qwen-VLA and pi0) and every ablation
of a size train on the same budget, so one file per (size, stage) serves them all; a family that
must differ puts only the differing fields in ``stages/configs/<size>/<family>/<stage>.yaml``.
``shipped_config(stage, preset)`` is the one resolver; the preset is filled in from the name asked for.

A config says how long and how hard to train (steps, batch, learning rate, schedule, EMA, bf16,
compile, checkpoint cadence); the preset says what model. The freeze and input rules of each stage are
*not* configurable: they are the stage's definition and live in its script.

CLI overrides use dotted ``key=value`` pairs (``--set lr=3e-4 --set steps=200``); values are parsed
as YAML scalars and the whole config is re-validated, so a typo names the field and the value.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any, Literal

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from unified_vla.data.loader import MAX_NUM_WORKERS
from unified_vla.errors import ConfigError, from_pydantic
from unified_vla.presets import preset_names
from unified_vla.resources import shipped_dir

STAGE_CONFIG_DIR = shipped_dir("stages") / "configs"

Stage = Literal["t2a", "cpt", "sft", "rl"]

# Upper bounds of the integer fields that become OS resources, so a typo (--set threads=2147483648) is refused here,
# naming the field, instead of failing at the start of the run. Each is far above what any real machine uses.
MAX_THREADS = 1024  # torch.set_num_threads takes a C int (2**31 raises "Overflow"); the largest servers have ~512 hw threads


def known_preset(preset: str) -> str:
    """A stage config's ``preset``: one of the shipped presets or ablations (close names suggested)."""
    if preset not in preset_names():
        from unified_vla.errors import unknown_name_error

        raise unknown_name_error("preset", preset, preset_names())
    return preset


ParamsDtypeName = Literal["fp32", "bf16"]


class ParamsDtype(BaseModel):
    """The dtype each module group's parameters are kept in (``FlowVLA.module_groups``): ``vlm`` the backbone,
    ``expert`` the action expert (DiT blocks + adapter / Gemma expert layers), ``heads`` the layers that read and
    write the action chunk (action / state projections, the DiT's input MLP and output layer).

    Separate from ``bf16`` (autocast, the compute dtype): a group in bf16 *stores* bf16 weights (half the memory;
    a frozen VLM loses nothing, a trained one is updated in bf16, AdamW's moments too). Casts between groups are
    explicit, whatever autocast does; the loss, log-probs and normalisation stay fp32."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    vlm: ParamsDtypeName = "fp32"
    expert: ParamsDtypeName = "fp32"
    heads: ParamsDtypeName = "fp32"


class StageConfig(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)  # inf / NaN: refused, naming the field

    stage: Stage
    preset: str = Field(strict=True)
    mixture: str = Field(strict=True)  # path of a data_mixtures/*.yaml file
    data_root: str | None = None  # relative dataset paths of the mixture resolve here (default: the working dir)
    branch: Literal["multitask", "teleop"] | None = None  # SFT only
    steps: int = Field(ge=1, strict=True)
    # Wall-clock budget in seconds (None: none): the run ends, with a checkpoint like any other, after the first step
    # at which its training time reaches it. Counted: the training loop (steps, logging, checkpoint writes), not
    # model build, data opening or loading a resume; summed over the run's resumes (each checkpoint records its
    # train_seconds), so --resume goes on toward the same limit and a run that had reached it trains no step.
    # The schedule stays that of ``steps`` (warm-up, cosine to min_lr_ratio): a time-limited run runs a truncated
    # one. The one field --resume may change: --set max_seconds=LONGER (or null) trains such a run on.
    max_seconds: float | None = Field(default=None, gt=0, allow_inf_nan=False)
    batch_size: int = Field(ge=1, strict=True)
    grad_accum: int = Field(default=1, ge=1, strict=True)
    lr: float = Field(gt=0, le=1.0)
    warmup_steps: int = Field(default=0, ge=0, strict=True)
    min_lr_ratio: float = Field(default=0.1, ge=0, le=1)
    weight_decay: float = Field(default=0.01, ge=0)
    grad_clip: float = Field(default=1.0, gt=0)
    ema_decay: float | None = Field(default=None, gt=0, lt=1)
    # bf16 autocast with fp32 attention / convolutions (unified_vla/models/precision.py); pays only on a
    # CPU with native bf16 matmul (AMX): measured several times slower than fp32 without (docs/throughput.md).
    bf16: bool = Field(default=False, strict=True)
    # Parameter dtype per module group (vlm / expert / heads): what the weights are stored in, not autocast's
    # compute dtype (``ParamsDtype``); ``--set params_dtype.vlm=bf16`` changes one group.
    params_dtype: ParamsDtype = Field(default_factory=ParamsDtype)
    # torch.compile the model's loss (FlowVLA.enable_compile): the first step compiles (minutes on CPU,
    # needs a C++ compiler), later steps run the fused graph; losses / gradients match eager (tests/test_compile.py).
    compile: bool = Field(default=False, strict=True)
    seed: int = Field(default=0, ge=0, lt=2**31, strict=True)  # every seed derived from it stays inside numpy / torch range
    log_every: int = Field(default=10, ge=1, strict=True)
    save_every: int = Field(default=100, ge=1, strict=True)
    keep_last: int = Field(default=2, ge=1, strict=True)
    # The run stops (nothing saved) when a step's loss exceeds this many times the running median of the
    # recent losses (a non-finite loss or gradient norm always stops it); null: only non-finite values stop it.
    divergence_factor: float | None = Field(default=1e3, gt=1)
    num_workers: int = Field(default=0, ge=0, le=MAX_NUM_WORKERS, strict=True)
    # torch intra-op threads per process (None: torch's default). Tiny models on a shared 2-core
    # CPU ran up to 10x faster with 1 thread than with 2 (thread hand-off costs more than it saves).
    threads: int | None = Field(default=None, ge=1, le=MAX_THREADS, strict=True)
    distributed: Literal["ddp", "fsdp2"] = "ddp"

    _known_preset = field_validator("preset")(known_preset)

    @model_validator(mode="after")
    def _rules(self) -> StageConfig:
        if self.stage == "sft" and self.branch is None:
            raise ConfigError("branch", None, "the SFT stage needs branch: multitask or teleop")
        if self.stage != "sft" and self.branch is not None:
            raise ConfigError("branch", self.branch, f"only the SFT stage has branches (stage is {self.stage})")
        if self.warmup_steps > self.steps:
            raise ConfigError("warmup_steps", self.warmup_steps, f"must not exceed steps = {self.steps}")
        return self

    def with_overrides(self, overrides: dict[str, Any], source: str) -> StageConfig:
        """``overrides`` applied and re-validated. A ``steps`` override below the file's ``warmup_steps`` (and no
        ``warmup_steps`` override) clamps the warm-up to ``steps``, with one note: ``--set steps=5`` is how a user
        smoke-tests a chain, and failing it on the shipped 20-step warm-up made every short run need a second
        override. A file that says warmup > steps itself, or ``--set warmup_steps`` above ``steps``, is still
        refused (``_rules``): that one is the user's own number."""
        steps = overrides.get("steps")
        if "warmup_steps" not in overrides and isinstance(steps, int) and not isinstance(steps, bool) \
                and 1 <= steps < self.warmup_steps:
            from unified_vla.reporting import say

            say(f"warmup_steps {self.warmup_steps} is more than steps {steps}: the warm-up is clamped to {steps} "
                "steps (set warmup_steps to choose another)")
            overrides = {**overrides, "warmup_steps": steps}
        return apply_overrides(self, overrides, source, validate_stage_config, "stage-config")


def validate_stage_config(data: Any, source: str) -> StageConfig:
    return validate_config(StageConfig, data, source, "a stage config")


def load_stage_config(path: str | Path, overrides: dict[str, Any] | None = None,
                      preset: str | None = None) -> StageConfig:
    """A stage config file (``--config``); ``preset`` fills a file that names none and must match one that does."""
    return load_config(path, validate_stage_config, "a stage config", overrides, preset)


def shipped_stage_config(stage: str, preset: str, overrides: dict[str, Any] | None = None) -> StageConfig:
    """The shipped config of a supervised stage for ``preset`` (RL: ``rl.config.shipped_rl_config``)."""
    return shipped_config(stage, preset, validate_stage_config, "a stage config", overrides)


# ---- shared by every stage's config schema (StageConfig here, RLConfig in unified_vla/rl/config.py) ----
def apply_overrides(config: BaseModel, overrides: dict[str, Any], source: str,
                    validate: Callable[[Any, str], Any], kind: str) -> Any:
    """``config`` with ``overrides`` applied and re-validated; an unknown key is named with close matches."""
    data = config.model_dump()
    for key, value in overrides.items():
        head, _, sub = key.partition(".")
        if sub and isinstance(data.get(head), dict) and sub in data[head]:  # a nested field: params_dtype.vlm=bf16
            data[head] = {**data[head], sub: value}
            continue
        if key not in data:
            import difflib

            raise ConfigError(key, value, f"unknown {kind} field", source=source,
                              suggestions=difflib.get_close_matches(key, list(data), n=3))
        data[key] = value
    return validate(data, f"{source} (with overrides)")


def validate_config(schema: type[BaseModel], data: Any, source: str, what: str) -> Any:
    if not isinstance(data, dict):
        raise ConfigError("(root)", data, f"{what} must be a YAML mapping", source=source)
    try:
        return schema.model_validate(data)
    except ValidationError as err:
        raise from_pydantic(err, source=source) from None


def load_config(path: str | Path, validate: Callable[[Any, str], Any], what: str,
                overrides: dict[str, Any] | None = None, preset: str | None = None) -> Any:
    from unified_vla.yaml_files import read_yaml_mapping

    path = Path(path)
    data = read_yaml_mapping(path, what)
    if preset is not None and isinstance(data, dict):
        if data.setdefault("preset", preset) != preset:
            raise ConfigError("preset", data["preset"], f"but --preset is '{preset}'", source=str(path))
    config = validate(data, str(path))
    return config.with_overrides(overrides, source=str(path)) if overrides else config


def shipped_config_files(stage: str, preset: str) -> list[Path]:
    """The shipped files that make ``preset``'s ``stage`` config, in the order they apply: the size's
    ``<size>/<stage>.yaml``, then the family's ``<size>/<family>/<stage>.yaml`` where one exists."""
    from unified_vla.presets import get_preset

    model = get_preset(preset)  # an unknown name is refused here, with the close ones
    base = STAGE_CONFIG_DIR / model.size / f"{stage}.yaml"
    if not base.is_file():
        raise ConfigError("stage", stage, f"has no shipped config for size '{model.size}' ({base}); pass --config FILE")
    family = STAGE_CONFIG_DIR / model.size / model.family / f"{stage}.yaml"
    return [base, family] if family.is_file() else [base]


def shipped_config(stage: str, preset: str, validate: Callable[[Any, str], Any], what: str,
                   overrides: dict[str, Any] | None = None) -> Any:
    """``(preset, stage) -> config``: the size's file, the family's fields over it, the preset filled in."""
    from unified_vla.yaml_files import read_yaml_mapping

    files = shipped_config_files(stage, preset)
    data: dict[str, Any] = {}
    for path in files:
        layer = read_yaml_mapping(path, what)
        if "preset" in layer:
            raise ConfigError("preset", layer["preset"], "a shipped config is keyed by size and names no preset",
                              source=str(path))
        data.update(layer)
    source = " + ".join(str(path) for path in files)
    config = validate({**data, "preset": preset}, source)
    return config.with_overrides(overrides, source=source) if overrides else config


def shipped_config_paths(stage: str | None = None) -> list[Path]:
    """Every shipped config file (of one stage, if given), family overrides included."""
    pattern = f"{stage}.yaml" if stage else "*.yaml"
    return sorted([*STAGE_CONFIG_DIR.glob(f"*/{pattern}"), *STAGE_CONFIG_DIR.glob(f"*/*/{pattern}")])


def parse_overrides(pairs: list[str]) -> dict[str, Any]:
    """``["lr=3e-4", "bf16=true"]`` -> ``{"lr": 0.0003, "bf16": True}`` (values parsed as YAML)."""
    out: dict[str, Any] = {}
    for pair in pairs:
        if "=" not in pair:
            raise ConfigError("--set", pair, "expected KEY=VALUE, e.g. --set lr=3e-4")
        key, raw = pair.split("=", 1)
        value = yaml.safe_load(raw) if raw.strip() else None
        if isinstance(value, str) and _looks_numeric(raw):
            value = float(raw)
        out[key.strip()] = value
    return out


def _looks_numeric(raw: str) -> bool:
    try:
        float(raw)
    except ValueError:
        return False
    return True
