"""pi0 as a preset: PaliGemma + a Gemma-style action expert sharing attention layer by layer.

Written after openpi's ``pi0.py`` / ``gemma.py`` and LeRobot's ``PaliGemmaWithExpertModel``
(whose ``PI0Policy`` cannot serve here: it needs a patched transformers and hard-codes the
gemma_2b / so400m sizes). One transformer, two sets of weights:

* prefix ``[images + text]`` -> the PaliGemma (Gemma) weights, width ``d_vlm``;
* suffix ``[state ; H noisy actions]`` -> the expert's weights (width 1024 at full size);

in every layer each stream uses its own norms, Q / K / V / O and MLP, and the two meet in *one*
attention over the concatenated sequence (same heads / head dim; RoPE positions
``cumsum(valid) - 1`` across the whole sequence). The block-causal mask has three blocks:
prefix (bidirectional, padding masked) -> state -> actions, each attending to itself and the
blocks before it. So the prefix never sees the suffix: its keys / values are computed once per
chunk (``prepare_context(use_cache=True)``) and the 10 Euler steps re-run only the suffix.

Action token (seed 002 / 003): ``W3 swish(W2 concat(W1 a, phi(tau)))`` with ``phi`` openpi's
sin-cos embedding (periods 4e-3 .. 4). State token: one linear projection of the packed state.

pi0 has no ``L_vl``: its prefix is bidirectional, so a next-token loss over it would see the
answer (openpi's pi0 trains actions only); a pi0 preset must have ``loss.lambda_vl = 0``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn as nn
import torch.nn.functional as F

from unified_vla.errors import ConfigError
from unified_vla.models.configuration import expert_gemma_config
from unified_vla.models.flow_vla import FlowVLA
from unified_vla.models.precision import attention
from unified_vla.presets import Preset


def posemb_sincos(tau: torch.Tensor, dim: int, min_period: float = 4e-3, max_period: float = 4.0) -> torch.Tensor:
    """openpi's ``posemb_sincos``: ``[B] -> [B, dim]`` (sin then cos) over log-spaced periods."""
    fraction = torch.linspace(0.0, 1.0, dim // 2, dtype=torch.float64, device=tau.device)
    period = min_period * (max_period / min_period) ** fraction
    args = tau.double()[:, None] * (2 * math.pi / period)[None]  # [B, dim / 2]
    return torch.cat([torch.sin(args), torch.cos(args)], dim=-1).float()


@dataclass
class Pi0Context:
    """One chunk's prefix: embeddings + validity, and (cached) per-layer prefix keys / values."""

    prefix_embs: torch.Tensor  # [B, P, d_vlm]
    prefix_valid: torch.Tensor  # [B, P] bool
    state: torch.Tensor | None  # [B, K] masked state (None when the preset has no state token)
    kv: list[tuple[torch.Tensor, torch.Tensor]] | None = None
    prefix_hidden: torch.Tensor | None = None  # [B, P, d_vlm] final-norm prefix states (cached path)


class Pi0Model(FlowVLA):
    """PaliGemma + Gemma expert with shared attention, block-causal mask and prefix KV cache."""

    HEAD_PREFIXES = ("state_proj.", "action_in_proj.", "action_time_mlp_in.", "action_time_mlp_out.", "action_out_proj.")

    def __init__(self, preset: Preset, vlm: nn.Module, tokenizer) -> None:
        super().__init__(preset, tokenizer)
        if preset.loss.lambda_vl > 0:
            raise ConfigError("loss.lambda_vl", preset.loss.lambda_vl, "pi0 has no VL loss (bidirectional prefix); use 0")
        from transformers import GemmaModel

        self.vlm = vlm
        expert = GemmaModel(expert_gemma_config(preset))
        expert.embed_tokens = None  # the expert never embeds tokens (as in openpi / LeRobot)
        self.expert = expert
        w, k = preset.expert.width, preset.action.action_dim
        self.state_proj = nn.Linear(k, w) if preset.action.use_state else None
        self.action_in_proj = nn.Linear(k, w)  # W1
        self.action_time_mlp_in = nn.Linear(2 * w, w)  # W2
        self.action_time_mlp_out = nn.Linear(w, w)  # W3
        self.action_out_proj = nn.Linear(w, k)
        self.num_heads = preset.expert.num_heads
        self.head_dim = preset.expert.head_dim

    def group_reference(self, group: str) -> torch.Tensor:
        if group == "expert":
            return self.expert.norm.weight
        if group == "heads":
            return self.action_in_proj.weight
        return super().group_reference(group)

    def fsdp_units(self) -> list[tuple[str, nn.Module | list[nn.Module], tuple[str, ...]]]:
        """Each SigLIP block (its ``forward`` runs it), then each Gemma layer of both streams as one FSDP group of its
        parameter-holding modules (norms, Q / K / V / O, the MLP's linears): ``run_layers`` calls those one by one
        around the shared attention, never the layer's own ``forward``."""
        def pieces(layer: nn.Module) -> list[nn.Module]:
            return [m for m in layer.modules() if next(m.parameters(recurse=False), None) is not None]

        vision = self.vlm.model.vision_tower.encoder.layers
        return [*(("vlm", block, ()) for block in vision),
                *(("vlm", pieces(layer), ()) for layer in self.language_model.layers),
                *(("expert", pieces(layer), ()) for layer in self.expert.layers)]

    # ---- pieces --------------------------------------------------------------------------------
    @property
    def language_model(self) -> nn.Module:
        return self.vlm.model.language_model

    def embed_prefix(self, batch: dict[str, torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor]:
        """``([B, P, d_vlm], valid [B, P])``: token embeddings (Gemma-scaled) with SigLIP features at image slots."""
        self._check_batch(batch)
        input_ids = batch["input_ids"]
        embs = self.language_model.embed_tokens(input_ids)  # [B, P, d]
        if "pixel_values" in batch:
            feats = self.vlm.model.get_image_features(batch["pixel_values"].to(embs.dtype)).pooler_output  # [N, n, d]
            slots = (input_ids == self.vlm.config.image_token_id).unsqueeze(-1)
            if not torch.compiler.is_compiling():  # compiled: checked eagerly first (check_inputs)
                self._check_slots(int(slots.sum()), tuple(feats.shape))
            embs = embs.masked_scatter(slots, feats.to(embs.dtype))
        return embs, batch["attention_mask"].bool()

    def check_inputs(self, batch: dict[str, torch.Tensor]) -> None:
        super().check_inputs(batch)
        if "pixel_values" in batch:
            from unified_vla.models.configuration import visual_tokens_per_image

            slots = int((batch["input_ids"] == self.vlm.config.image_token_id).sum())
            self._check_slots(slots, (batch["pixel_values"].shape[0], visual_tokens_per_image(self.preset)))

    @staticmethod
    def _check_slots(slots: int, feats_shape: tuple[int, ...]) -> None:
        """Every image feature needs its slot in ``input_ids``: ``feats_shape = (images, tokens, ...)``."""
        if slots != feats_shape[0] * feats_shape[1]:
            raise ConfigError("pixel_values", feats_shape, f"{slots} image slots in input_ids")

    def embed_suffix(self, state: torch.Tensor | None, noisy_actions: torch.Tensor, tau: torch.Tensor) -> torch.Tensor:
        """``[B, S, w]`` with ``S = 1 + H`` (state token first) or ``H``."""
        dtype = self.action_in_proj.weight.dtype
        a = self.action_in_proj(noisy_actions.to(dtype))  # [B, H, w]
        t = posemb_sincos(tau, a.shape[-1]).to(dtype)[:, None].expand_as(a)
        tokens = self.action_time_mlp_out(F.silu(self.action_time_mlp_in(torch.cat([a, t], dim=-1))))
        if self.state_proj is not None:
            tokens = torch.cat([self.state_proj(state.to(dtype))[:, None], tokens], dim=1)
        return tokens

    def suffix_blocks(self, batch_size: int, device) -> torch.Tensor:
        """Block index of each suffix token: state = 1, actions = 2 (prefix = 0)."""
        h = self.preset.action.horizon
        blocks = [1] * (self.state_proj is not None) + [2] * h
        return torch.tensor(blocks, device=device).expand(batch_size, -1)

    @staticmethod
    def block_causal_mask(blocks: torch.Tensor, valid: torch.Tensor, num_queries: int | None = None) -> torch.Tensor:
        """``[B, 1, Q, N]`` bool: query i may see key j iff ``valid[j]`` and ``block[j] <= block[i]``.

        ``num_queries`` keeps only the last Q query rows (the suffix, for the cached path).
        Padded query rows still see the valid prefix, so no softmax row is empty (no NaN).
        """
        mask = (blocks[:, None, :] <= blocks[:, :, None]) & valid[:, None, :]  # [B, N, N]
        if num_queries is not None:
            mask = mask[:, -num_queries:]
        return mask[:, None]

    # ---- the shared-attention transformer ------------------------------------------------------------
    def run_layers(
        self,
        prefix: torch.Tensor | None,  # [B, P, d_vlm] or None (suffix only, with prefix_kv)
        suffix: torch.Tensor | None,  # [B, S, w] or None (prefix only)
        mask: torch.Tensor,  # [B, 1, Q, N_keys]
        positions: torch.Tensor,  # [B, Q] RoPE positions of the query tokens
        prefix_kv: list[tuple[torch.Tensor, torch.Tensor]] | None = None,
        collect_kv: bool = False,
    ) -> tuple[torch.Tensor | None, torch.Tensor | None, list[tuple[torch.Tensor, torch.Tensor]]]:
        """One pass through all layers; returns final-norm (prefix, suffix) states and per-layer prefix K/V."""
        from transformers.models.gemma.modeling_gemma import apply_rotary_pos_emb

        streams = [prefix, suffix]
        layer_sets = [self.language_model.layers, self.expert.layers]
        reference = prefix if prefix is not None else suffix
        # A bf16 VLM beside an fp32 expert: both streams' q / k / v meet in one attention, explicitly in the wider
        # dtype (RoPE tables too: rotary_emb reads only its input's dtype); each stream's output is cast back to its
        # own dtype before its o_proj.
        mixed = prefix is not None and suffix is not None and prefix.dtype != suffix.dtype
        shared = torch.promote_types(prefix.dtype, suffix.dtype) if mixed else None
        cos, sin = self.language_model.rotary_emb(reference[:, :0].to(shared) if mixed else reference, positions)
        collected = []
        for i in range(len(self.expert.layers)):
            layers = [layer_set[i] for layer_set in layer_sets]
            qs, ks, vs, lengths = [], [], [], []
            for h, layer in zip(streams, layers, strict=True):
                if h is None:
                    lengths.append(0)
                    continue
                b, n, _ = h.shape
                x = layer.input_layernorm(h)
                attn = layer.self_attn
                q, k, v = (proj(x).view(b, n, -1, self.head_dim).transpose(1, 2)
                           for proj in (attn.q_proj, attn.k_proj, attn.v_proj))
                if mixed:
                    q, k, v = q.to(shared), k.to(shared), v.to(shared)
                qs.append(q)
                ks.append(k)
                vs.append(v)
                lengths.append(n)
            q, k = apply_rotary_pos_emb(torch.cat(qs, 2), torch.cat(ks, 2), cos, sin)
            v = torch.cat(vs, 2)
            if collect_kv:
                collected.append((k[:, :, : lengths[0]], v[:, :, : lengths[0]]))
            if prefix_kv is not None:
                k = torch.cat([prefix_kv[i][0].to(k.dtype), k], 2)
                v = torch.cat([prefix_kv[i][1].to(v.dtype), v], 2)
            out = attention(q, k, v, attn_mask=mask, scale=self.head_dim**-0.5, enable_gqa=True)  # fp32 under autocast
            out = out.transpose(1, 2)  # [B, Q, heads, d_head]
            start = 0
            for j, (h, layer) in enumerate(zip(streams, layers, strict=True)):
                if h is None:
                    continue
                o = out[:, start : start + lengths[j]].reshape(h.shape[0], lengths[j], -1)
                start += lengths[j]
                h = h + layer.self_attn.o_proj(o.to(h.dtype))
                streams[j] = h + layer.mlp(layer.post_attention_layernorm(h))
        prefix_out = self.language_model.norm(streams[0]) if streams[0] is not None else None
        suffix_out = self.expert.norm(streams[1]) if streams[1] is not None else None
        return prefix_out, suffix_out, collected

    # ---- FlowVLA API ------------------------------------------------------------------------------------
    def prepare_context(self, batch: dict[str, torch.Tensor], use_cache: bool = True) -> Pi0Context:
        """Embed the prefix; with ``use_cache`` also run it once and keep every layer's keys / values."""
        state = None
        if self.state_proj is not None:
            state = batch["state"].float() * batch["state_mask"].float()  # [B, K] padding invisible
        with self._backbone_context():
            embs, valid = self.embed_prefix(batch)
        context = Pi0Context(embs, valid, state)
        if use_cache:
            with self._backbone_context():
                b, p = valid.shape
                blocks = torch.zeros(b, p, dtype=torch.long, device=valid.device)
                positions = valid.long().cumsum(-1) - 1
                hidden, _, kv = self.run_layers(embs, None, self.block_causal_mask(blocks, valid), positions,
                                                collect_kv=True)
            context.kv, context.prefix_hidden = kv, hidden
        return context

    def velocity(self, context: Pi0Context, noisy_actions: torch.Tensor, tau: torch.Tensor) -> torch.Tensor:
        b, p = context.prefix_valid.shape
        h = self.preset.action.horizon
        suffix = self.to_group(self.embed_suffix(context.state, noisy_actions, tau), "heads", "expert")  # [B, S, w]
        s = suffix.shape[1]
        blocks = torch.cat([torch.zeros(b, p, dtype=torch.long, device=suffix.device),
                            self.suffix_blocks(b, suffix.device)], dim=1)  # [B, P + S]
        valid = torch.cat([context.prefix_valid, context.prefix_valid.new_ones(b, s)], dim=1)
        positions = valid.long().cumsum(-1) - 1  # [B, P + S]
        if context.kv is not None:
            mask = self.block_causal_mask(blocks, valid, num_queries=s)
            _, out, _ = self.run_layers(None, suffix, mask, positions[:, p:], prefix_kv=context.kv)
        else:
            mask = self.block_causal_mask(blocks, valid)
            _, out, _ = self.run_layers(context.prefix_embs, suffix, mask, positions)
        return self.action_out_proj(self.to_group(out[:, -h:], "expert", "heads")).float()  # [B, H, K]

    def frozen_context(self, batch: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """The whole cached prefix: with the VLM frozen nothing trainable enters it (the state token is the expert's)."""
        if not self.backbone_frozen:
            raise ConfigError("backbone_frozen", False, "a frozen context needs configure_stage(freeze_backbone=True)")
        context = self.prepare_context(batch, use_cache=True)
        frozen = {"prefix_embs": context.prefix_embs, "prefix_valid": context.prefix_valid,
                  "prefix_hidden": context.prefix_hidden}
        if context.state is not None:
            frozen["state"] = context.state
        for i, (k, v) in enumerate(context.kv):
            frozen[f"kv.{i}.k"], frozen[f"kv.{i}.v"] = k, v
        return frozen

    def context_from_frozen(self, frozen: dict[str, torch.Tensor]) -> Pi0Context:
        layers = len(self.expert.layers)
        kv = [(frozen[f"kv.{i}.k"], frozen[f"kv.{i}.v"]) for i in range(layers)]
        return Pi0Context(frozen["prefix_embs"], frozen["prefix_valid"], frozen.get("state"), kv=kv,
                          prefix_hidden=frozen["prefix_hidden"])

    def frozen_layout(self) -> dict[str, tuple[int, float]]:
        layout = {"prefix_embs": (1, 0.0), "prefix_valid": (1, False), "prefix_hidden": (1, 0.0)}
        for i in range(len(self.expert.layers)):  # keys / values [B, heads, P, d_head]
            layout[f"kv.{i}.k"], layout[f"kv.{i}.v"] = (2, 0.0), (2, 0.0)
        return layout

    def context_states(self, context: Pi0Context) -> tuple[torch.Tensor, torch.Tensor]:
        if context.prefix_hidden is None:
            raise ConfigError("use_cache", False, "prefix states exist on the cached path: prepare_context(use_cache=True)")
        return context.prefix_hidden, context.prefix_valid

    def prefix_hidden_states(self, batch: dict[str, torch.Tensor]) -> torch.Tensor:
        """Final-norm prefix states ``[B, P, d_vlm]`` (mask tests, RL value head)."""
        return self.prepare_context(batch, use_cache=True).prefix_hidden
