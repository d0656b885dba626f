"""The two VLA models behind one API, and how to build and load them.

API (what the data, training, RL and eval code call)::

    model = build_model(preset)                        # tiny / small: random init, CPU-fast
    processor = model.processor()                      # VLASample list -> batch dict
    loss, metrics = model.compute_loss(batch)          # L = lambda_act L_act + lambda_vl L_vl
    chunk = model.sample_actions(batch, noise=None, num_steps=None)   # [B, H, K], normalised
    model.configure_stage(freeze_backbone=True, text_only=True)      # T2A: VLM frozen, no vision
    context = model.prepare_context(batch)             # once per chunk (RL: reuse across steps)
    v = model.velocity(context, x_tau, tau)            # the flow field, [B, H, K]
    model.pooled_context(context)                      # [B, d_vlm] mean VLM state (RL value head)
    model.save_pretrained(dir); from_pretrained(dir)                 # safetensors + preset + tokenizer

Padding is invisible to the model: the noisy chunk is multiplied by ``action_mask`` before it
enters the expert (and the state by ``state_mask``), and the loss ignores mask = 0 cells, so
what a batch holds in padded cells changes neither the loss nor any gradient. Sampled chunks
are exactly zero in padded cells.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from contextlib import nullcontext
from pathlib import Path

import torch

from unified_vla.errors import ConfigError
from unified_vla.models.backbone import build_backbone, resolve_params_dtype
from unified_vla.models.flow_vla import (
    MODULE_GROUPS,
    PRESET_FILE,
    WEIGHTS_FILE,
    FlowVLA,
)
from unified_vla.models.pi0_model import Pi0Model
from unified_vla.models.precision import apply_precision_policy
from unified_vla.models.qwen_vla_model import QwenVLAModel
from unified_vla.presets import Preset, validate_preset


def build_model(
    preset: Preset, tokenizer=None, backbone_path: str | None = None, device: str | torch.device | None = None,
    params_dtype: str | torch.dtype | Mapping[str, str | torch.dtype | None] | None = None,
) -> FlowVLA:
    """The model of a preset. ``device="meta"`` builds full sizes without memory (parameter report).

    ``backbone_path`` (or ``preset.backbone.pretrained_path``) loads the VLM with
    ``from_pretrained`` from a local folder; the expert is always random-init here.
    ``params_dtype`` (default fp32): the VLM's parameter dtype (``backbone.build_backbone``, which builds or loads
    it in that dtype directly, never as an fp32 copy first), the rest fp32; or a mapping per module group
    ``{"vlm": "bf16", "expert": "fp32", "heads": "fp32"}`` (``StageConfig.params_dtype``; a group left out is fp32).
    """
    groups = params_dtype if isinstance(params_dtype, Mapping) else {"vlm": params_dtype}
    if set(groups) - set(MODULE_GROUPS):
        raise ConfigError("params_dtype", sorted(set(groups) - set(MODULE_GROUPS)),
                          f"the module groups are: {', '.join(MODULE_GROUPS)}")
    dtypes = {group: resolve_params_dtype(value) for group, value in groups.items()}
    context = torch.device(device) if device is not None else nullcontext()
    with context:
        vlm, tokenizer = build_backbone(preset, backbone_path, tokenizer, params_dtype=dtypes.get("vlm"))
        model_cls = QwenVLAModel if preset.family == "qwen-vla" else Pi0Model
        model = model_cls(preset, vlm, tokenizer)
    rest = {group: dtype for group, dtype in dtypes.items() if group != "vlm" and dtype != torch.float32}
    if rest:
        model.set_params_dtype(rest)  # the expert / heads are built in fp32 (their init), then cast
    apply_precision_policy(model)  # fp32 islands under bf16 autocast; nothing changes in fp32
    return model


def from_pretrained(folder: str | Path, device: str | torch.device = "cpu") -> FlowVLA:
    """Rebuild the model saved by ``save_pretrained`` (strict: every weight must match)."""
    from safetensors.torch import load_model

    from unified_vla.models.tokenizer import load_tokenizer

    folder = Path(folder)
    if not (folder / PRESET_FILE).is_file() or not (folder / WEIGHTS_FILE).is_file():
        raise ConfigError("path", str(folder), f"expected {PRESET_FILE} and {WEIGHTS_FILE} from save_pretrained")
    preset = validate_preset(json.loads((folder / PRESET_FILE).read_text()), source=str(folder / PRESET_FILE))
    tokenizer = load_tokenizer(str(folder / "tokenizer")) if (folder / "tokenizer").is_dir() else None
    model = build_model(preset, tokenizer=tokenizer)
    load_model(model, str(folder / WEIGHTS_FILE), strict=True, device=str(device))
    return model.to(device)
