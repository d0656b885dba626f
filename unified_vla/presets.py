"""Presets: the two designs (Qwen-VLA and pi0) at three sizes, as validated, frozen data.

A preset fixes everything that makes two runs comparable: backbone, action expert, action
tensor shape, normalisation, flow-matching time sampling and loss weights. Stage configs (how
long to train, learning rates) live beside the stage scripts; a preset never holds them.

``tiny`` is a random-init model that trains on a laptop CPU in minutes (the default);
``small`` is for benchmarks; ``full`` carries the published dimensions and loads weights
from ``backbone.pretrained_path`` when the user has them (nothing is ever downloaded).

Every field is type-checked and range-checked, and cross-field rules are enforced (for
example ``action.action_dim`` must fit the widest shipped embodiment). A bad value raises
``ConfigError`` naming the preset, the field, the value and what is allowed.
"""

from __future__ import annotations

import copy
import difflib
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from unified_vla.embodiment import max_channels
from unified_vla.errors import ConfigError, from_pydantic, unknown_name_error

Family = Literal["qwen-vla", "pi0"]
Size = Literal["tiny", "small", "full"]


class _Frozen(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, strict=True)


class BackboneConfig(_Frozen):
    """The vision-language model, built through ``transformers`` classes."""

    architecture: Literal["qwen3_5", "paligemma"]
    text_hidden_size: int = Field(ge=8)
    text_layers: int = Field(ge=1)
    text_heads: int = Field(ge=1)
    text_kv_heads: int = Field(ge=1)
    text_head_dim: int = Field(ge=4)
    text_intermediate_size: int = Field(ge=8)
    vision_hidden_size: int = Field(ge=8)
    vision_layers: int = Field(ge=1)
    vision_heads: int = Field(ge=1)
    vision_intermediate_size: int = Field(ge=8)
    patch_size: int = Field(ge=1)
    # Qwen3.5 text stack: every n-th layer is full attention, the others Gated-DeltaNet (4 is the
    # published pattern; 1 = full attention everywhere). Ignored by PaliGemma.
    full_attention_interval: int = Field(default=4, ge=1)
    image_size: int = Field(ge=16, le=1024)  # images are resized to image_size x image_size
    vocab_size: int | None = Field(default=None, ge=32)  # None: the project's own tokenizer decides
    pretrained_path: str | None = None  # local folder for from_pretrained (full sizes only)
    # The token stream (models/processing.py). "qwen_vla": the embodiment sentence, then each view
    # as <|tag_start|>view<|tag_end|><|vision_start|><image>..<|vision_end|> (Qwen-VLA, seed 004).
    # "openpi": pi0's PaliGemma prefix, the views' image tokens (untagged), then BOS + task + "\n"
    # (openpi's PaligemmaTokenizer), the raw task, no embodiment sentence. PaliGemma only: Qwen3.5
    # locates images by their vision_start tokens.
    prompt_format: Literal["qwen_vla", "openpi"] = "qwen_vla"
    # Rotary base of the Qwen3.5 text stack (1e7 in the released checkpoints' config; 1e4 suits the
    # short streams of the random-init sizes). PaliGemma keeps Gemma's own.
    rope_theta: float = Field(default=10000.0, gt=0)

    @model_validator(mode="after")
    def _shapes(self) -> BackboneConfig:
        if self.text_heads % self.text_kv_heads:
            raise ConfigError(
                "text_kv_heads", self.text_kv_heads, f"must divide text_heads = {self.text_heads}"
            )
        if self.vision_hidden_size % self.vision_heads:
            raise ConfigError(
                "vision_heads", self.vision_heads, f"must divide vision_hidden_size = {self.vision_hidden_size}"
            )
        # Qwen3.5 merges 2x2 patches after the vision tower, so the grid must be even.
        granule = self.patch_size * (2 if self.architecture == "qwen3_5" else 1)
        if self.image_size % granule:
            raise ConfigError(
                "image_size", self.image_size, f"must be a multiple of {granule} for {self.architecture}"
            )
        return self


class ExpertConfig(_Frozen):
    """The flow-matching action expert."""

    architecture: Literal["dit", "gemma_expert"]
    width: int = Field(ge=8)
    depth: int = Field(ge=1)
    num_heads: int = Field(ge=1)
    head_dim: int = Field(ge=4)
    mlp_dim: int = Field(ge=8)
    # Qwen-VLA variant of ours: context tokens are not tau-modulated and do not attend to the
    # action tokens, so their keys/values are computed once per chunk and reused across steps.
    context_cached: bool = False
    # Spatial readout (ours, beyond the paper; 0 = off): the DiT's adaLN condition also gets a
    # per-view, per-grid-position weighted sum of the visual tokens' VLM states, so *where* a
    # token sits in its view reaches the expert (its joint attention has no context positions).
    # The number is how many view slots the readout has (the most cameras an embodiment has).
    spatial_readout_views: int = Field(default=0, ge=0, le=8)
    # What conditions the spatial readout (ours; needs the readout): "none" pools the visual tokens' states as the
    # VLM wrote them; "instruction" first FiLMs each visual token's state by an attention pool of the text tokens'
    # states (scale and shift per channel) and passes it through one SiLU layer, so the pool can keep "the token the
    # instruction names" and drop the others before it reads where that token sits (a small CNN FiLM-ed by the
    # instruction's words learnt the left / ahead / right probe in 600 steps where the plain readout needed ~1000).
    readout_conditioning: Literal["none", "instruction"] = "none"


class ActionConfig(_Frozen):
    """The unified action tensor ``[H, K]`` and how native values are normalised."""

    horizon: int = Field(ge=1, le=256)  # H
    action_dim: int = Field(ge=1, le=128)  # K
    normalization: Literal["quantile", "zscore"]
    use_state: bool  # pi0 feeds one projected proprio token; Qwen-VLA conditions on prompt + images
    # Which steps of [H, K] a training label covers. "chunk": the embodiment's chunk_size steps
    # (min(chunk_size, H), what the Qwen-VLA prompt asks for). "horizon": all H steps, the next H
    # recorded actions, as openpi trains pi0 (past the episode end LeRobot repeats the last action;
    # those steps stay mask = 0, and only a "mean" loss trains on them, as openpi does).
    supervised_horizon: Literal["chunk", "horizon"] = "chunk"


class FlowConfig(_Frozen):
    """Flow matching: ``Y_tau = (1 - tau) Y0 + tau Y1``, ``Y1 ~ N(0, I)``, tau = 1 is noise."""

    num_inference_steps: int = Field(ge=1, le=1000)
    time_distribution: Literal["beta", "uniform"]
    beta_alpha: float = Field(default=1.5, gt=0)
    beta_beta: float = Field(default=1.0, gt=0)
    time_min: float = Field(default=0.001, ge=0, lt=1)
    time_max: float = Field(default=1.0, gt=0, le=1)
    # (noise, tau) draws per observation in one training step (ours; 1 = the papers). The
    # context is encoded once and shared, so more draws cost only expert passes and average
    # away the noise in the gradient that tells the expert how the chunk depends on the observation.
    noise_samples: int = Field(default=1, ge=1, le=64)

    @model_validator(mode="after")
    def _range(self) -> FlowConfig:
        if self.time_min >= self.time_max:
            raise ConfigError("time_min", self.time_min, f"must be below time_max = {self.time_max}")
        return self


class LossConfig(_Frozen):
    """``L = lambda_act * L_act + lambda_vl * L_vl``."""

    lambda_act: float = Field(gt=0)
    lambda_vl: float = Field(ge=0)
    # How L_act averages the squared velocity error. "masked": the Qwen-VLA two-level mean over the
    # valid steps of each active channel, then the channels (losses.py); padding is invisible.
    # "mean": openpi's plain mean over all H x K cells, padding included -- the expert is fed and
    # supervised on every cell (the processor's action_mask is all ones), as pi0 is trained.
    reduction: Literal["masked", "mean"] = "masked"
    # > 0 (ours, an ablation): + lambda_readout x the squared error of a linear head on the spatial readout predicting
    # the chunk's mean normalised action (its active channels). The readout and the VLM under it then get a gradient
    # that passes through neither the flow noise nor the DiT, toward features that say where the named target is.
    lambda_readout: float = Field(default=0.0, ge=0)


class ChainConfig(_Frozen):
    """The preset's own stage chain before SFT (what ``uvla compare`` runs for it, README "Stage by stage"). ``t2a``:
    Qwen-VLA warm-starts the expert on text-to-action before CPT; openpi's pi0 recipe has no such stage and spends
    those steps on CPT from scratch."""

    t2a: bool


class Preset(_Frozen):
    name: str
    family: Family
    size: Size
    description: str
    parent: str | None = None  # an ablation preset: the shipped preset it overrides (see VARIANTS)
    backbone: BackboneConfig
    expert: ExpertConfig
    action: ActionConfig
    flow: FlowConfig
    loss: LossConfig
    chain: ChainConfig

    @model_validator(mode="before")
    @classmethod
    def _family_chain_by_default(cls, data: Any) -> Any:
        """A preset that names no ``chain`` (every shipped one, and a model folder's preset.json saved before the
        field existed) gets its family's own: Qwen-VLA warm-starts with T2A, pi0 does not."""
        if isinstance(data, dict) and "chain" not in data and data.get("family") in ("qwen-vla", "pi0"):
            data = {**data, "chain": {"t2a": data["family"] == "qwen-vla"}}
        return data

    @model_validator(mode="after")
    def _cross_field_rules(self) -> Preset:
        base = f"{self.family}-{self.size}"
        if self.name != base and not (self.parent is not None and self.name.startswith(base + "-")):
            raise ConfigError("name", self.name, f"must be '{base}' (family-size), or '{base}-VARIANT' for an ablation")
        if self.backbone.prompt_format == "openpi" and self.backbone.architecture != "paligemma":
            raise ConfigError("backbone.prompt_format", "openpi", "is PaliGemma's prefix; Qwen3.5 needs the qwen_vla stream")
        wanted = {"qwen-vla": ("qwen3_5", "dit"), "pi0": ("paligemma", "gemma_expert")}[self.family]
        if self.backbone.architecture != wanted[0]:
            raise ConfigError("backbone.architecture", self.backbone.architecture, f"family {self.family} uses '{wanted[0]}'")
        if self.expert.architecture != wanted[1]:
            raise ConfigError("expert.architecture", self.expert.architecture, f"family {self.family} uses '{wanted[1]}'")
        widest = max_channels()
        if self.action.action_dim < widest:
            raise ConfigError(
                "action.action_dim", self.action.action_dim,
                f"must be >= {widest}, the channel count of the widest shipped embodiment",
            )
        if self.expert.architecture == "gemma_expert":
            # pi0 shares one attention over [prefix, state, actions] layer by layer: the expert
            # must have the backbone's depth and attention geometry.
            for ours, theirs in (("depth", "text_layers"), ("num_heads", "text_heads"), ("head_dim", "text_head_dim")):
                if getattr(self.expert, ours) != getattr(self.backbone, theirs):
                    raise ConfigError(
                        f"expert.{ours}", getattr(self.expert, ours),
                        f"must equal backbone.{theirs} = {getattr(self.backbone, theirs)} (shared attention)",
                    )
            if self.expert.context_cached:
                raise ConfigError("expert.context_cached", True, "only the DiT expert has a context-cached variant")
            if self.expert.spatial_readout_views:
                raise ConfigError("expert.spatial_readout_views", self.expert.spatial_readout_views,
                                  "only the DiT expert has a spatial readout (pi0's expert attends with rotary positions)")
        elif self.expert.width != self.expert.num_heads * self.expert.head_dim:
            raise ConfigError(
                "expert.head_dim", self.expert.head_dim,
                f"width {self.expert.width} must equal num_heads x head_dim ({self.expert.num_heads} x {self.expert.head_dim})",
            )
        if self.expert.readout_conditioning != "none" and not self.expert.spatial_readout_views:
            raise ConfigError("expert.readout_conditioning", self.expert.readout_conditioning,
                              "conditions the spatial readout: set expert.spatial_readout_views > 0 (or conditioning none)")
        if self.loss.lambda_readout > 0 and not self.expert.spatial_readout_views:
            raise ConfigError("loss.lambda_readout", self.loss.lambda_readout,
                              "regresses from the spatial readout: set expert.spatial_readout_views > 0 (or 0)")
        if self.size != "full" and self.backbone.pretrained_path is not None:
            raise ConfigError("backbone.pretrained_path", self.backbone.pretrained_path, "only full sizes load pretrained weights")
        return self

    def with_overrides(self, overrides: dict[str, Any]) -> Preset:
        """A re-validated copy with dotted-key overrides, e.g. ``{"expert.depth": 4}``."""
        data = self.model_dump()
        for key, value in overrides.items():
            node = data
            *parents, leaf = key.split(".")
            for part in parents:
                if not isinstance(node.get(part), dict):
                    raise ConfigError(key, value, "unknown preset field", source=f"preset {self.name}")
                node = node[part]
            if leaf not in node:
                close = difflib.get_close_matches(key, _dotted_keys(data), n=3, cutoff=0.5)
                raise ConfigError(key, value, "unknown preset field", source=f"preset {self.name}", suggestions=close)
            node[leaf] = value
        return validate_preset(data, source=f"preset {self.name} (with overrides)")


def validate_preset(data: dict[str, Any], source: str) -> Preset:
    try:
        return Preset.model_validate(data)
    except ValidationError as err:
        raise from_pydantic(err, source=source) from None


def _dotted_keys(data: dict[str, Any], prefix: str = "") -> list[str]:
    keys = []
    for key, value in data.items():
        if isinstance(value, dict):
            keys += _dotted_keys(value, f"{prefix}{key}.")
        else:
            keys.append(f"{prefix}{key}")
    return keys


# --------------------------------------------------------------------------------------------
# The shipped presets (plain data; validated on first use and by tests)
# --------------------------------------------------------------------------------------------

_QWEN_VLA_ACTION = {"horizon": 16, "action_dim": 32, "normalization": "quantile", "use_state": False}
_QWEN_VLA_FLOW = {"num_inference_steps": 10, "time_distribution": "uniform"}
# openpi's pi0: all 50 steps supervised (the next 50 recorded actions), a plain MSE over every cell
_PI0_ACTION = {"horizon": 50, "action_dim": 32, "normalization": "zscore", "use_state": True,
               "supervised_horizon": "horizon"}
_PI0_LOSS = {"lambda_act": 1.0, "lambda_vl": 0.0, "reduction": "mean"}
_PI0_FLOW = {"num_inference_steps": 10, "time_distribution": "beta", "beta_alpha": 1.5, "beta_beta": 1.0,
             "time_min": 0.001, "time_max": 1.0}

_RAW_PRESETS: dict[str, dict[str, Any]] = {
    "qwen-vla-tiny": {
        "description": "Qwen-VLA design, random init, trains on a laptop CPU in minutes (the default).",
        "backbone": {"architecture": "qwen3_5", "text_hidden_size": 64, "text_layers": 4, "text_heads": 4,
                     "text_kv_heads": 2, "text_head_dim": 16, "text_intermediate_size": 128,
                     "vision_hidden_size": 64, "vision_layers": 2, "vision_heads": 4,
                     "vision_intermediate_size": 128, "patch_size": 8, "image_size": 64,
                     # CPU-sized choices: patch 8 gives 16 visual tokens per 64-px view after the 2x2
                     # merge (as many as pi0-tiny, so the presets compare at equal visual detail; patch 16
                     # gave 4), and full attention in every layer trains 2x faster than the hybrid stack,
                     # whose Gated-DeltaNet has only the reference PyTorch kernel on CPU (measured).
                     "full_attention_interval": 1},
        # A random-init VLM this small does not learn to carry a token's grid position into its
        # attention-pooled summary within a CPU budget (measured: instruction ignored, success at
        # chance); the spatial readout gives the expert that position directly (README, Results).
        # With it, 8 (noise, tau) draws per observation on the context-cached expert (one context
        # pass shared by the draws: 1.8x a one-draw step) made the instruction matter within ~700
        # steps where one draw had not by 1500 (README, Results).
        "expert": {"architecture": "dit", "width": 64, "depth": 4, "num_heads": 4, "head_dim": 16, "mlp_dim": 256,
                   "spatial_readout_views": 3, "context_cached": True},
        "action": _QWEN_VLA_ACTION, "flow": {**_QWEN_VLA_FLOW, "noise_samples": 8},
        "loss": {"lambda_act": 1.0, "lambda_vl": 0.1},
    },
    "qwen-vla-small": {
        "description": "Qwen-VLA design, random init, for benchmarks.",
        "backbone": {"architecture": "qwen3_5", "text_hidden_size": 256, "text_layers": 8, "text_heads": 8,
                     "text_kv_heads": 2, "text_head_dim": 32, "text_intermediate_size": 768,
                     "vision_hidden_size": 256, "vision_layers": 4, "vision_heads": 8,
                     "vision_intermediate_size": 768, "patch_size": 16, "image_size": 128},
        "expert": {"architecture": "dit", "width": 256, "depth": 8, "num_heads": 8, "head_dim": 32, "mlp_dim": 1024},
        "action": _QWEN_VLA_ACTION, "flow": _QWEN_VLA_FLOW, "loss": {"lambda_act": 1.0, "lambda_vl": 0.1},
    },
    "qwen-vla-full": {
        "description": "Qwen-VLA at published size: Qwen3.5 (2560-wide) backbone + ~1.15B single-stream DiT.",
        "backbone": {"architecture": "qwen3_5", "text_hidden_size": 2560, "text_layers": 32, "text_heads": 16,
                     "text_kv_heads": 4, "text_head_dim": 256, "text_intermediate_size": 9216,
                     "vision_hidden_size": 1024, "vision_layers": 24, "vision_heads": 16,
                     "vision_intermediate_size": 4096, "patch_size": 16, "image_size": 224,
                     "rope_theta": 10_000_000.0},
        "expert": {"architecture": "dit", "width": 1536, "depth": 16, "num_heads": 24, "head_dim": 64, "mlp_dim": 10240},
        "action": _QWEN_VLA_ACTION, "flow": _QWEN_VLA_FLOW, "loss": {"lambda_act": 1.0, "lambda_vl": 0.1},
    },
    "pi0-tiny": {
        "description": "pi0 design (PaliGemma + Gemma-style expert, shared attention), random init, CPU-sized.",
        "backbone": {"architecture": "paligemma", "prompt_format": "openpi", "text_hidden_size": 64, "text_layers": 4, "text_heads": 4,
                     "text_kv_heads": 1, "text_head_dim": 16, "text_intermediate_size": 128,
                     "vision_hidden_size": 64, "vision_layers": 2, "vision_heads": 4,
                     "vision_intermediate_size": 128, "patch_size": 16, "image_size": 64},
        "expert": {"architecture": "gemma_expert", "width": 32, "depth": 4, "num_heads": 4, "head_dim": 16, "mlp_dim": 128},
        "action": _PI0_ACTION, "flow": _PI0_FLOW, "loss": _PI0_LOSS,
    },
    "pi0-small": {
        "description": "pi0 design, random init, for benchmarks.",
        "backbone": {"architecture": "paligemma", "prompt_format": "openpi", "text_hidden_size": 256, "text_layers": 8, "text_heads": 8,
                     "text_kv_heads": 1, "text_head_dim": 32, "text_intermediate_size": 1024,
                     "vision_hidden_size": 256, "vision_layers": 4, "vision_heads": 8,
                     "vision_intermediate_size": 768, "patch_size": 16, "image_size": 128},
        "expert": {"architecture": "gemma_expert", "width": 128, "depth": 8, "num_heads": 8, "head_dim": 32, "mlp_dim": 512},
        "action": _PI0_ACTION, "flow": _PI0_FLOW, "loss": _PI0_LOSS,
    },
    "pi0-full": {
        "description": "pi0 at published size: PaliGemma (SigLIP so400m + Gemma 2B) + ~300M Gemma-style expert.",
        "backbone": {"architecture": "paligemma", "prompt_format": "openpi", "text_hidden_size": 2048, "text_layers": 18, "text_heads": 8,
                     "text_kv_heads": 1, "text_head_dim": 256, "text_intermediate_size": 16384,
                     "vision_hidden_size": 1152, "vision_layers": 27, "vision_heads": 16,
                     "vision_intermediate_size": 4304, "patch_size": 14, "image_size": 224,
                     "vocab_size": 257152},
        "expert": {"architecture": "gemma_expert", "width": 1024, "depth": 18, "num_heads": 8, "head_dim": 256, "mlp_dim": 4096},
        "action": _PI0_ACTION, "flow": _PI0_FLOW, "loss": _PI0_LOSS,
    },
}

# Ablations: a shipped preset with a few fields changed, so each comparison is one `uvla compare`
# call. Each says in one line what differs from its parent; stage configs are the parent's.
ABLATIONS: dict[str, dict[str, Any]] = {
    "pi0-tiny-qwen-stream": {
        "parent": "pi0-tiny",
        "description": "pi0-tiny fed and trained the Qwen-VLA way: embodiment sentence with tagged views, "
                       "labels of the embodiment's chunk only, two-level masked loss (before openpi's choices)",
        "overrides": {"backbone.prompt_format": "qwen_vla", "action.supervised_horizon": "chunk",
                      "loss.reduction": "masked"},
    },
    "qwen-vla-tiny-uncached": {
        "parent": "qwen-vla-tiny",
        "description": "the paper's single-stream expert: context tokens tau-modulated and attending to the actions",
        "overrides": {"expert.context_cached": False},
    },
    "qwen-vla-tiny-no-readout": {
        "parent": "qwen-vla-tiny",
        "description": "without the spatial readout (the DiT sees the VLM's states through attention only)",
        "overrides": {"expert.spatial_readout_views": 0},
    },
    "qwen-vla-tiny-film": {
        "parent": "qwen-vla-tiny",
        "description": "the spatial readout conditioned on the instruction (each visual token FiLM-ed by the pooled text)",
        "overrides": {"expert.readout_conditioning": "instruction"},
    },
    "qwen-vla-tiny-readout-aux": {
        "parent": "qwen-vla-tiny",
        "description": "plus a linear head on the spatial readout regressing the chunk's mean action (loss.lambda_readout 1.0)",
        "overrides": {"loss.lambda_readout": 1.0},
    },
    "qwen-vla-tiny-1draw": {
        "parent": "qwen-vla-tiny",
        "description": "one (noise, tau) draw per observation and step, as the papers, instead of 8",
        "overrides": {"flow.noise_samples": 1},
    },
    "qwen-vla-tiny-mean-loss": {
        "parent": "qwen-vla-tiny",
        "description": "openpi's plain mean over all H x K cells (padding fed and supervised) for the two-level masked loss",
        "overrides": {"loss.reduction": "mean"},
    },
    "qwen-vla-tiny-no-t2a": {
        "parent": "qwen-vla-tiny",
        "description": "no T2A warm start: its steps go to CPT from scratch, as pi0's recipe",
        "overrides": {"chain.t2a": False},
    },
    "qwen-vla-tiny-zscore": {
        "parent": "qwen-vla-tiny",
        "description": "z-score normalisation (pi0's) instead of the 1st-99th percentile quantiles",
        "overrides": {"action.normalization": "zscore"},
    },
}

DEFAULT_PRESET = "qwen-vla-tiny"


def base_preset_names() -> list[str]:
    """The two designs at three sizes (each has its own stage configs)."""
    return list(_RAW_PRESETS)


def preset_names() -> list[str]:
    """Every preset a run may name: the six designs, then the ablations."""
    return [*_RAW_PRESETS, *ABLATIONS]


def ablation_parent(name: str) -> str | None:
    return ABLATIONS[name]["parent"] if name in ABLATIONS else None


def get_preset(name: str, overrides: dict[str, Any] | None = None) -> Preset:
    """A shipped preset (or ablation) by name, validated, optionally with dotted-key overrides."""
    if name in ABLATIONS:
        spec = ABLATIONS[name]
        parent = get_preset(spec["parent"])
        data = parent.with_overrides(spec["overrides"]).model_dump()
        data.update(name=name, parent=spec["parent"], description=spec["description"])
        preset = validate_preset(data, source=f"preset {name}")
        return preset.with_overrides(overrides) if overrides else preset
    if name not in _RAW_PRESETS:
        raise unknown_name_error("preset", name, preset_names())
    family, size = name.rsplit("-", 1)
    data = {"name": name, "family": family, "size": size, **copy.deepcopy(_RAW_PRESETS[name])}
    preset = validate_preset(data, source=f"preset {name}")
    return preset.with_overrides(overrides) if overrides else preset
