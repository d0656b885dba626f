"""Parameter breakdown of a preset, counted on the ``meta`` device (no memory, no weights).

Each row sets our count beside the published figure where the source documents give one
(seed 004 for the Qwen-VLA DiT expert, seeds 002 / 003 for pi0), so a researcher sees at once
where the re-implementation matches the paper and where the installed backbone generation
differs. Shared (tied) tensors are counted once.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

import torch.nn as nn

from unified_vla.presets import Preset

# Published figures (parameters). Qwen-VLA: seed 004, chapter 3; pi0: seeds 002 / 003.
QWEN_VLA_PAPER = {
    "dit_block": 70.8e6, "dit_blocks": 1.13e9, "action_mlps": 4.9e6, "adapter": 3.9e6,
    "timestep": 2.8e6, "output_adaln": 4.7e6, "dit_total": 1.15e9, "vlm_total": 4.0e9,
}
PI0_PAPER = {"vision": 400e6, "language": 2.6e9, "vlm_total": 3.0e9, "expert_total": 300e6, "total": 3.3e9}


@dataclass(frozen=True)
class ParamRow:
    component: str
    ours: int
    paper: float | None = None  # None: the source gives no figure (or not at this size)

    @property
    def deviation(self) -> float | None:
        """Relative difference ``ours / paper - 1``."""
        return None if self.paper is None else self.ours / self.paper - 1.0


def count(modules: Iterable[nn.Module | nn.Parameter]) -> int:
    """Parameters of several modules, each tensor counted once (tied embeddings / LM head)."""
    seen: dict[int, int] = {}
    for item in modules:
        params = [item] if isinstance(item, nn.Parameter) else item.parameters()
        for param in params:
            seen[id(param)] = param.numel()
    return sum(seen.values())


def parameter_breakdown(preset: Preset) -> list[ParamRow]:
    """Rows of component counts for the preset, built on the meta device."""
    from unified_vla.models.modeling import build_model

    model = build_model(preset, device="meta")
    full = preset.size == "full"
    if preset.family == "qwen-vla":
        return _qwen_vla_rows(model, QWEN_VLA_PAPER if full else {})
    return _pi0_rows(model, PI0_PAPER if full else {})


def _qwen_vla_rows(model: nn.Module, paper: dict[str, float]) -> list[ParamRow]:
    vlm, dit = model.vlm, model.expert
    rows = [
        ParamRow("VLM vision tower (Qwen3.5 ViT + merger)", count([vlm.model.visual])),
        ParamRow("VLM language model + LM head", count([vlm.model.language_model, vlm.lm_head])),
        ParamRow("VLM total", count([vlm]), paper.get("vlm_total")),
        ParamRow("DiT block (one)", count([dit.blocks[0]]), paper.get("dit_block")),
        ParamRow(f"DiT blocks (x{len(dit.blocks)})", count([dit.blocks]), paper.get("dit_blocks")),
        ParamRow("action MLPs (in K->d->d, out d->d->K)", count([dit.action_in, dit.final.out_mlp]),
                 paper.get("action_mlps")),
        ParamRow("adapter (VLM width -> DiT width)", count([dit.adapter]), paper.get("adapter")),
        ParamRow("timestep embedding (256 -> d -> d)", count([dit.time_embed]), paper.get("timestep")),
        ParamRow("output AdaLN (d -> 2d)", count([dit.final.adaLN_modulation]), paper.get("output_adaln")),
        ParamRow("DiT expert total", count([dit]), paper.get("dit_total")),
        ParamRow("model total", count([model])),
    ]
    return rows


def _pi0_rows(model: nn.Module, paper: dict[str, float]) -> list[ParamRow]:
    vlm = model.vlm
    heads = [m for m in (model.state_proj, model.action_in_proj, model.action_time_mlp_in,
                         model.action_time_mlp_out, model.action_out_proj) if m is not None]
    expert_all = [model.expert, *heads]
    return [
        ParamRow("VLM vision tower (SigLIP)", count([vlm.model.vision_tower]), paper.get("vision")),
        ParamRow("VLM projector", count([vlm.model.multi_modal_projector])),
        ParamRow("VLM language model (Gemma) + LM head", count([vlm.model.language_model, vlm.lm_head]),
                 paper.get("language")),
        ParamRow("VLM total (PaliGemma)", count([vlm]), paper.get("vlm_total")),
        ParamRow("action expert layers (Gemma-style)", count([model.expert])),
        ParamRow("state / action / time projections", count(heads)),
        ParamRow("action expert total", count(expert_all), paper.get("expert_total")),
        ParamRow("model total", count([model]), paper.get("total")),
    ]
