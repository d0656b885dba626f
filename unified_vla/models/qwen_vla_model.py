"""Qwen-VLA: a Qwen3.5 backbone -> adapter -> single-stream DiT flow expert.

The backbone encodes [tagged views + prompt] once per chunk; the DiT reads its hidden states
(and, with the spatial readout, the visual tokens' grid) as conditioning for every Euler step.
"""

from __future__ import annotations

import torch
import torch.nn as nn

from unified_vla.errors import ConfigError
from unified_vla.losses import IGNORE_INDEX, next_token_loss
from unified_vla.models.dit_expert import DiTActionExpert, DiTContext
from unified_vla.models.flow_vla import FlowVLA, visual_token_index
from unified_vla.presets import Preset


class QwenVLAModel(FlowVLA):
    """Qwen3.5 backbone -> adapter -> single-stream DiT flow expert (seed 004)."""

    HEAD_PREFIXES = ("expert.action_in.", "expert.final.")  # the action chunk's input MLP and output layer

    def __init__(self, preset: Preset, vlm: nn.Module, tokenizer) -> None:
        super().__init__(preset, tokenizer)
        self.vlm = vlm
        self.expert = DiTActionExpert(preset, context_width=vlm.config.text_config.hidden_size)

    def group_reference(self, group: str) -> torch.Tensor:
        if group == "expert":
            return self.expert.adapter.weight
        if group == "heads":
            return self.expert.final.out_mlp[0].weight
        return super().group_reference(group)

    def fsdp_units(self) -> list[tuple[str, nn.Module | list[nn.Module], tuple[str, ...]]]:
        """Each ViT block and decoder layer (transformers calls their ``forward``), then each DiT block, whose
        adaLN ``modulation`` runs before its ``forward``."""
        model = self.vlm.model
        return [*(("vlm", block, ()) for block in model.visual.blocks),
                *(("vlm", layer, ()) for layer in model.language_model.layers),
                *(("expert", block, ("modulation",)) for block in self.expert.blocks)]

    def encode(self, batch: dict[str, torch.Tensor]) -> torch.Tensor:
        """Backbone hidden states over [tagged views + prompt], ``[B, T, d_vlm]`` (after the final norm)."""
        self._check_batch(batch)
        kwargs = {}
        if "pixel_values" in batch:
            kwargs = {k: batch[k] for k in ("pixel_values", "image_grid_thw", "mm_token_type_ids")}
        # Each call is stateless: transformers keeps the last M-RoPE deltas on the model for cached
        # generation, which encode never does; a kept one only made a compiled loss recompile on step 2.
        self.vlm.model.rope_deltas = None
        with self._backbone_context():
            out = self.vlm.model(input_ids=batch["input_ids"], attention_mask=batch["attention_mask"],
                                 use_cache=False, **kwargs)
        return out.last_hidden_state

    def prepare_context(self, batch: dict[str, torch.Tensor], use_cache: bool = True) -> DiTContext:
        hidden = self.encode(batch)  # [B, T, d_vlm], in the VLM's dtype (L_vl reads it through the VLM's lm_head)
        context = self.expert.encode_context(self.to_group(hidden, "vlm", "expert"), batch["attention_mask"].bool(),
                                             build_cache=use_cache, visual_index=visual_token_index(batch),
                                             instruction_mask=batch.get("instruction_mask"))
        context.backbone_hidden = hidden
        return context

    def velocity(self, context: DiTContext, noisy_actions: torch.Tensor, tau: torch.Tensor) -> torch.Tensor:
        return self.expert(context, noisy_actions, tau).float()  # [B, H, K]: the loss and the Euler steps in fp32

    def check_inputs(self, batch: dict[str, torch.Tensor]) -> None:
        super().check_inputs(batch)
        if self.expert.readout_views:
            self.expert.check_views(visual_token_index(batch))

    def frozen_context(self, batch: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        if not self.backbone_frozen:
            raise ConfigError("backbone_frozen", False, "a frozen context needs configure_stage(freeze_backbone=True)")
        frozen = {"hidden": self.encode(batch), "mask": batch["attention_mask"].bool()}
        index = visual_token_index(batch)
        if index is not None:
            frozen["visual_index"] = index
        if "instruction_mask" in batch:
            frozen["instruction_mask"] = batch["instruction_mask"]
        return frozen

    def context_from_frozen(self, frozen: dict[str, torch.Tensor]) -> DiTContext:
        context = self.expert.encode_context(frozen["hidden"], frozen["mask"], build_cache=True,
                                             visual_index=frozen.get("visual_index"),
                                             instruction_mask=frozen.get("instruction_mask"))
        context.backbone_hidden = frozen["hidden"]
        return context

    def frozen_layout(self) -> dict[str, tuple[int, float]]:
        return {"hidden": (1, 0.0), "mask": (1, False), "visual_index": (1, -1), "instruction_mask": (1, False)}

    def image_only_parameters(self) -> list[nn.Parameter]:
        if not self.expert.readout_views:
            return []
        film = []
        if self.expert.readout_conditioning == "instruction":
            film = [self.expert.instruction_query, *self.expert.instruction_norm.parameters(),
                    *self.expert.readout_film.parameters(), *self.expert.readout_mix.parameters()]
        head = list(self.expert.readout_head.parameters()) if hasattr(self.expert, "readout_head") else []
        return [self.expert.readout_gate, *self.expert.readout_proj.parameters(), *film, *head]

    def context_states(self, context: DiTContext) -> tuple[torch.Tensor, torch.Tensor]:
        return context.backbone_hidden, context.mask

    def vl_loss(self, context: DiTContext, batch: dict[str, torch.Tensor]) -> torch.Tensor | None:
        labels = batch["labels"]
        if not torch.compiler.is_compiling() and not bool((labels != IGNORE_INDEX).any()):
            return None  # (compute_loss decides this eagerly, before a compiled loss_terms)
        return next_token_loss(self.vlm.lm_head(context.backbone_hidden), labels)
