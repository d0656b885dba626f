"""The Qwen-VLA action expert: a single-stream DiT over ``[context ; action tokens]``.

Data flow (seed 004, chapter 3)::

    VLM hidden states  [B, T, d_vlm] --adapter (1 linear)--------> [B, T, d]
    noisy chunk Y_tau  [B, H, K]     --action MLP + step pos-emb--> [B, H, d]
    concat                                                         [B, T + H, d]
    N x DiT block (joint self-attention, adaLN-Zero on tau)        [B, T + H, d]
    action tokens --output adaLN (shift, scale) + output MLP-----> v [B, H, K]

Block design. The paper's full-size figures (16 blocks x 70.8M at width 1536) imply ~30 d^2 per
block, more than a plain DiT block (4 d^2 attention + 8 d^2 GELU MLP + 6 d^2 adaLN = 18 d^2).
We reproduce it with a SwiGLU MLP (the Qwen-family MLP) of hidden ``mlp_dim = 20 d / 3``
(10240 at d = 1536): 4 d^2 + 3 d mlp_dim + 6 d^2 = 30 d^2 = 70.8M. The other parts are the
DiT ones: a frequency-256 sinusoidal timestep embedding + 2-layer MLP (256 d + d^2 = 2.8M), the
action input MLP ``K -> d -> d`` and output MLP ``d -> d -> K`` (2 x (d^2 + K d) = 4.9M), and the
output adaLN ``d -> 2 d`` (4.7M). ``tests/test_models_params.py`` pins each number.

adaLN-Zero: every block's modulation and the output MLP's last layer are zero-initialised, so a
fresh expert outputs exactly 0 for every input (a constant), as in DiT.

Spatial readout (``expert.spatial_readout_views``, ours, beyond the paper): the joint attention
has no positions for context tokens, so the expert can find the token that matters but not
*where* in its view it is, unless the VLM wrote that into the token. A random-init tiny VLM does
not within a CPU budget (measured: the instruction was ignored). The readout gives it directly::

    visual-token VLM states h_j [B, J, d_vlm], j = view slot x grid cell
    pooled = mean_j (G[j] * h_j)   G: [views, cells, d_vlm], learned   [B, d_vlm]
    cond   = time_embed(tau) + Linear(pooled)                           [B, d]

as DiT adds its class embedding to the timestep embedding and Diffusion Policy conditions FiLM
on its flattened observation features. Without images (T2A) ``pooled`` is 0 and so is the term.

Context-cached variant (``expert.context_cached``, ours, beyond the paper): context tokens are
not tau-modulated (their shift / scale are 0 and their gates 1) and do not attend to action
tokens. Their hidden states, and so their keys / values in every block, are then functions of
the context alone: ``encode_context`` runs them once per chunk and each Euler step runs only the
``H`` action tokens against the cached keys / values. The training code path is the same; the
flag changes only the mask and the modulation.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn as nn
import torch.nn.functional as F

from unified_vla.errors import ConfigError
from unified_vla.models.precision import attention
from unified_vla.presets import Preset

TIMESTEP_FREQUENCIES = 256


def sinusoidal_embedding(values: torch.Tensor, dim: int, max_period: float = 10000.0) -> torch.Tensor:
    """``[N] -> [N, dim]`` cos / sin features (DiT's ``TimestepEmbedder.timestep_embedding``).

    tau in [0, 1] is scaled by 1000 so its features spread over the frequency range as DiT's
    integer timesteps do.
    """
    half = dim // 2
    freqs = torch.exp(-math.log(max_period) * torch.arange(half, dtype=torch.float32, device=values.device) / half)
    args = values.float()[:, None] * freqs[None]  # [N, half]
    emb = torch.cat([torch.cos(args), torch.sin(args)], dim=-1)
    if dim % 2:
        emb = torch.cat([emb, torch.zeros_like(emb[:, :1])], dim=-1)
    return emb


class TimestepEmbedder(nn.Module):
    """tau -> ``[B, d]``: sinusoidal features then Linear-SiLU-Linear (DiT)."""

    def __init__(self, width: int, frequencies: int = TIMESTEP_FREQUENCIES) -> None:
        super().__init__()
        self.frequencies = frequencies
        self.mlp = nn.Sequential(nn.Linear(frequencies, width), nn.SiLU(), nn.Linear(width, width))

    def forward(self, tau: torch.Tensor) -> torch.Tensor:
        return self.mlp(sinusoidal_embedding(tau * 1000.0, self.frequencies).to(self.mlp[0].weight.dtype))


class SwiGLU(nn.Module):
    def __init__(self, width: int, hidden: int) -> None:
        super().__init__()
        self.gate = nn.Linear(width, hidden, bias=False)
        self.up = nn.Linear(width, hidden, bias=False)
        self.down = nn.Linear(hidden, width, bias=False)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.down(F.silu(self.gate(x)) * self.up(x))


def modulate(x: torch.Tensor, shift: torch.Tensor, scale: torch.Tensor) -> torch.Tensor:
    return x * (1 + scale) + shift


class DiTBlock(nn.Module):
    """Joint self-attention + SwiGLU MLP, both adaLN-Zero-modulated by the timestep embedding."""

    def __init__(self, width: int, num_heads: int, mlp_dim: int) -> None:
        super().__init__()
        self.num_heads = num_heads
        self.norm1 = nn.LayerNorm(width, elementwise_affine=False, eps=1e-6)
        self.qkv = nn.Linear(width, 3 * width)
        self.proj = nn.Linear(width, width)
        self.norm2 = nn.LayerNorm(width, elementwise_affine=False, eps=1e-6)
        self.mlp = SwiGLU(width, mlp_dim)
        self.adaLN_modulation = nn.Sequential(nn.SiLU(), nn.Linear(width, 6 * width))

    def modulation(self, cond: torch.Tensor) -> list[torch.Tensor]:
        """``[B, d] -> 6 x [B, 1, d]``: shift / scale / gate for attention and MLP."""
        return [m.unsqueeze(1) for m in self.adaLN_modulation(cond).chunk(6, dim=-1)]

    def qkv_heads(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """``[B, N, d] -> 3 x [B, heads, N, d_head]``."""
        b, n, _ = x.shape
        q, k, v = self.qkv(x).view(b, n, 3, self.num_heads, -1).permute(2, 0, 3, 1, 4)
        return q, k, v

    def forward(
        self,
        x: torch.Tensor,  # [B, N, d]
        mod: list[torch.Tensor],  # 6 x [B, 1, d] or [B, N, d]
        attn_mask: torch.Tensor,  # [B, 1, N_q, N_k] bool, True = may attend
        kv_prefix: tuple[torch.Tensor, torch.Tensor] | None = None,  # cached context keys/values
        return_kv: bool = False,  # also return this block's own (keys, values): (x, (k, v)); returned, not
        # appended to a list argument, because FSDP2's forward hooks rebuild the containers they are given
    ) -> torch.Tensor | tuple[torch.Tensor, tuple[torch.Tensor, torch.Tensor]]:
        shift_msa, scale_msa, gate_msa, shift_mlp, scale_mlp, gate_mlp = mod
        q, k, v = self.qkv_heads(modulate(self.norm1(x), shift_msa, scale_msa))
        own = (k, v)
        if kv_prefix is not None:
            k = torch.cat([kv_prefix[0], k], dim=2)
            v = torch.cat([kv_prefix[1], v], dim=2)
        attn = attention(q, k, v, attn_mask=attn_mask)  # [B, heads, N, d_head]; fp32 under autocast
        attn = attn.transpose(1, 2).reshape(x.shape)
        x = x + gate_msa * self.proj(attn)
        x = x + gate_mlp * self.mlp(modulate(self.norm2(x), shift_mlp, scale_mlp))
        return (x, own) if return_kv else x


class FinalLayer(nn.Module):
    """Output adaLN (shift, scale from tau) and the output MLP ``d -> d -> K``."""

    def __init__(self, width: int, action_dim: int) -> None:
        super().__init__()
        self.norm = nn.LayerNorm(width, elementwise_affine=False, eps=1e-6)
        self.adaLN_modulation = nn.Sequential(nn.SiLU(), nn.Linear(width, 2 * width))
        self.out_mlp = nn.Sequential(nn.Linear(width, width), nn.SiLU(), nn.Linear(width, action_dim))

    def forward(self, x: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        dtype = self.out_mlp[0].weight.dtype
        if cond.dtype != dtype and not torch.is_autocast_enabled(cond.device.type):  # the expert's states into heads
            x, cond = x.to(dtype), cond.to(dtype)  # of another params_dtype (explicit: no autocast to do it)
        shift, scale = self.adaLN_modulation(cond).unsqueeze(1).chunk(2, dim=-1)
        return self.out_mlp(modulate(self.norm(x), shift, scale))


@dataclass
class DiTContext:
    """What one chunk's sampling reuses across Euler steps.

    ``tokens``: adapted context ``[B, T, d]``; ``mask``: ``[B, T]`` bool (False = padding);
    ``kv``: per block cached context keys / values (context-cached variant only);
    ``backbone_hidden``: the VLM states ``[B, T, d_vlm]`` it came from (L_vl, RL value head);
    ``observation``: the spatial readout's condition ``[B, d]`` (None without the readout).
    """

    tokens: torch.Tensor
    mask: torch.Tensor
    kv: list[tuple[torch.Tensor, torch.Tensor]] | None = None
    backbone_hidden: torch.Tensor | None = None
    observation: torch.Tensor | None = None


class DiTActionExpert(nn.Module):
    """Velocity field ``v(Y_tau, tau | context)``: ``[B, H, K] -> [B, H, K]``."""

    def __init__(self, preset: Preset, context_width: int) -> None:
        super().__init__()
        from unified_vla.models.configuration import visual_tokens_per_image

        e, a = preset.expert, preset.action
        self.width, self.horizon, self.action_dim = e.width, a.horizon, a.action_dim
        self.context_cached = e.context_cached
        self.adapter = nn.Linear(context_width, e.width)
        self.readout_views = e.spatial_readout_views
        if self.readout_views:
            cells = visual_tokens_per_image(preset)
            self.readout_gate = nn.Parameter(torch.empty(self.readout_views * cells, context_width))  # [V * N, d_vlm]
            self.readout_proj = nn.Linear(context_width, e.width)
        self.readout_conditioning = e.readout_conditioning
        if self.readout_views and preset.loss.lambda_readout > 0:  # the readout's own regression head (LossConfig)
            self.readout_head = nn.Linear(e.width, a.action_dim)
        if self.readout_views and self.readout_conditioning == "instruction":
            self.instruction_query = nn.Parameter(torch.zeros(context_width))  # text attention pool; 0: a plain mean
            self.instruction_norm = nn.LayerNorm(context_width)
            self.readout_film = nn.Linear(context_width, 2 * context_width)  # -> (scale, shift) per channel
            self.readout_mix = nn.Linear(context_width, context_width)
        self.action_in = nn.Sequential(nn.Linear(a.action_dim, e.width), nn.SiLU(), nn.Linear(e.width, e.width))
        # Fixed sinusoidal step positions: the action MLP is per step, so tokens need their index.
        self.register_buffer(
            "step_positions", sinusoidal_embedding(torch.arange(a.horizon), e.width), persistent=False
        )  # [H, d]
        self.time_embed = TimestepEmbedder(e.width)
        self.blocks = nn.ModuleList(DiTBlock(e.width, e.num_heads, e.mlp_dim) for _ in range(e.depth))
        self.final = FinalLayer(e.width, a.action_dim)
        self.reset_parameters()

    def reset_parameters(self) -> None:
        """Xavier linears, N(0, 0.02) timestep MLP, zero adaLN and zero output (DiT's adaLN-Zero).

        The readout gate starts N(0, 1): distinct per cell, so position is readable from step 0
        (a constant start would be a plain mean, blind to position, until symmetry breaks).
        """
        if self.readout_views:
            nn.init.normal_(self.readout_gate)
        for module in self.modules():
            if isinstance(module, nn.Linear):
                nn.init.xavier_uniform_(module.weight)
                if module.bias is not None:
                    nn.init.zeros_(module.bias)
        if self.readout_conditioning == "instruction" and self.readout_views:
            # FiLM starts as the identity (scale 1, shift 0), as FiLM-ed blocks usually do; the query at 0 pools
            # the text tokens by their plain mean until it learns which ones to read
            nn.init.zeros_(self.instruction_query)
            nn.init.zeros_(self.readout_film.weight)
            nn.init.zeros_(self.readout_film.bias)
        for layer in (self.time_embed.mlp[0], self.time_embed.mlp[2]):
            nn.init.normal_(layer.weight, std=0.02)
        for block in self.blocks:
            nn.init.zeros_(block.adaLN_modulation[-1].weight)
            nn.init.zeros_(block.adaLN_modulation[-1].bias)
        nn.init.zeros_(self.final.adaLN_modulation[-1].weight)
        nn.init.zeros_(self.final.adaLN_modulation[-1].bias)
        nn.init.zeros_(self.final.out_mlp[-1].weight)
        nn.init.zeros_(self.final.out_mlp[-1].bias)

    # ---- context ------------------------------------------------------------------------------
    def encode_context(
        self, hidden: torch.Tensor, mask: torch.Tensor, build_cache: bool = True, visual_index: torch.Tensor | None = None,
        instruction_mask: torch.Tensor | None = None,
    ) -> DiTContext:
        """Adapt VLM states ``[B, T, d_vlm]``; in the cached variant also run the context stream.

        ``visual_index [B, T]``: each visual token's ``view slot x cells + grid cell``, -1 for
        text and padding (the spatial readout's input; None = no images). The cached variant's
        context tokens see only context keys and are not modulated, so their per-block keys /
        values are computed here once and reused by every ``velocity`` call.
        """
        tokens = self.adapter(hidden.to(self.adapter.weight.dtype))  # [B, T, d]
        mask = mask.bool()
        text = mask if instruction_mask is None else instruction_mask  # the readout's FiLM reads these text tokens
        observation = self.spatial_readout(hidden, visual_index, text) if self.readout_views else None
        if not (self.context_cached and build_cache):
            return DiTContext(tokens, mask, observation=observation)
        kv: list[tuple[torch.Tensor, torch.Tensor]] = []
        x = tokens
        ctx_mask = mask[:, None, None, :]  # [B, 1, 1, T]
        unmodulated = _identity_modulation(x)
        for block in self.blocks:
            x, block_kv = block(x, unmodulated, ctx_mask, return_kv=True)
            kv.append(block_kv)
        return DiTContext(tokens, mask, kv, observation=observation)

    def spatial_readout(self, hidden: torch.Tensor, visual_index: torch.Tensor | None,
                        text_mask: torch.Tensor | None = None) -> torch.Tensor:
        """``[B, d]``: the gated mean of the visual tokens' states, projected (0 without images). ``text_mask [B, T]``:
        the text tokens the instruction FiLM pools (the instruction's own, or every unpadded non-visual token)."""
        b = hidden.shape[0]
        if visual_index is None:
            return hidden.new_zeros(b, self.width, dtype=self.readout_proj.weight.dtype)
        if not torch.compiler.is_compiling():  # compiled: checked eagerly first (FlowVLA.check_inputs)
            self.check_views(visual_index)
        is_visual = (visual_index >= 0).unsqueeze(-1)  # [B, T, 1]
        gate = self.readout_gate[visual_index.clamp(min=0)] * is_visual  # [B, T, d_vlm]
        states = hidden.to(gate.dtype)  # [B, T, d_vlm]
        if self.readout_conditioning == "instruction":
            is_text = visual_index < 0 if text_mask is None else (visual_index < 0) & text_mask.bool()  # [B, T]
            states = self.instruction_film(states, is_text)
        pooled = (gate * states).sum(1) / is_visual.sum(1).clamp(min=1)  # [B, d_vlm]
        return self.readout_proj(pooled) * is_visual.any(1)  # no image: exactly 0, bias included

    def instruction_film(self, states: torch.Tensor, is_text: torch.Tensor) -> torch.Tensor:
        """``[B, T, d_vlm]``: every token's state scaled and shifted per channel by the pooled text, then one SiLU
        layer. Before the readout's linear pool a FiLM would only rescale the pooled channels; the nonlinearity is
        what lets "this token matches the instruction" gate the token itself (the visual tokens read only the
        text before them, through the VLM's causal attention, and need not have written that match)."""
        scores = (self.instruction_norm(states) @ self.instruction_query) / math.sqrt(states.shape[-1])  # [B, T]
        weights = torch.softmax(scores.masked_fill(~is_text, -1e4), dim=1) * is_text  # [B, T]; no text: all 0
        text = (weights.unsqueeze(-1) * states).sum(1)  # [B, d_vlm]
        scale, shift = self.readout_film(self.instruction_norm(text)).chunk(2, dim=-1)  # [B, d_vlm] each
        return F.silu(self.readout_mix(states * (1 + scale[:, None]) + shift[:, None]))

    def check_views(self, visual_index: torch.Tensor | None) -> None:
        """Refuse a batch with more camera views than the readout has slots for (reads a value)."""
        if visual_index is None:
            return
        slots = self.readout_gate.shape[0]
        if int(visual_index.max()) >= slots:
            views = int(visual_index.max()) // (slots // self.readout_views) + 1
            raise ConfigError("expert.spatial_readout_views", self.readout_views,
                              f"a sample has {views} camera views; the readout has slots for {self.readout_views}")

    # ---- velocity -------------------------------------------------------------------------------
    def forward(self, context: DiTContext, noisy_actions: torch.Tensor, tau: torch.Tensor) -> torch.Tensor:
        """``v_theta``: noisy chunk ``[B, H, K]`` at times ``tau [B]`` -> velocity ``[B, H, K]``."""
        if self.context_cached and context.kv is not None:
            return self._forward_cached(context, noisy_actions, tau)
        return self._forward_joint(context, noisy_actions, tau)

    def action_tokens(self, noisy_actions: torch.Tensor) -> torch.Tensor:
        x = self.action_in(noisy_actions.to(self.action_in[0].weight.dtype))  # [B, H, d]
        x = x + self.step_positions.to(x.dtype)
        expert = self.adapter.weight.dtype  # heads (action_in) and expert may hold other params_dtype: cast explicitly
        return x if self.action_in[0].weight.dtype == expert else x.to(expert)

    def joint_attention_mask(self, ctx_mask: torch.Tensor) -> torch.Tensor:
        """``[B, 1, T + H, T + H]`` bool: padding never attended; cached variant: context blind to actions."""
        b, t = ctx_mask.shape
        h = self.horizon
        keys = torch.cat([ctx_mask, ctx_mask.new_ones(b, h)], dim=1)  # [B, T + H]
        mask = keys[:, None, None, :].expand(b, 1, t + h, t + h).clone()
        if self.context_cached:
            mask[:, :, :t, t:] = False
        return mask

    def condition(self, context: DiTContext, tau: torch.Tensor) -> torch.Tensor:
        """adaLN condition ``[B, d]``: the timestep embedding, plus the spatial readout when on."""
        cond = self.time_embed(tau)
        return cond if context.observation is None else cond + context.observation.to(cond.dtype)

    def _forward_joint(self, context: DiTContext, noisy_actions: torch.Tensor, tau: torch.Tensor) -> torch.Tensor:
        t = context.tokens.shape[1]
        x = torch.cat([context.tokens, self.action_tokens(noisy_actions)], dim=1)  # [B, T + H, d]
        cond = self.condition(context, tau)  # [B, d]
        mask = self.joint_attention_mask(context.mask)
        is_action = torch.zeros(1, t + self.horizon, 1, dtype=x.dtype, device=x.device)  # [1, T + H, 1]
        is_action[:, t:] = 1
        for block in self.blocks:
            mod = block.modulation(cond)
            if self.context_cached:  # context rows unmodulated: shift = scale = 0, gate = 1
                mod = _mask_modulation(mod, is_action)
            x = block(x, mod, mask)
        return self.final(x[:, t:], cond)  # [B, H, K]

    def _forward_cached(self, context: DiTContext, noisy_actions: torch.Tensor, tau: torch.Tensor) -> torch.Tensor:
        b = noisy_actions.shape[0]
        x = self.action_tokens(noisy_actions)  # [B, H, d]
        cond = self.condition(context, tau)
        keys = torch.cat([context.mask, context.mask.new_ones(b, self.horizon)], dim=1)
        mask = keys[:, None, None, :]  # [B, 1, 1, T + H]
        for block, kv in zip(self.blocks, context.kv, strict=True):
            x = block(x, block.modulation(cond), mask, kv_prefix=kv)
        return self.final(x, cond)


def _identity_modulation(x: torch.Tensor) -> list[torch.Tensor]:
    zero = x.new_zeros(1, 1, x.shape[-1])
    one = x.new_ones(1, 1, x.shape[-1])
    return [zero, zero, one, zero, zero, one]


def _mask_modulation(mod: list[torch.Tensor], is_action: torch.Tensor) -> list[torch.Tensor]:
    """Apply tau-modulation only where ``is_action`` is 1; elsewhere the identity (gate 1)."""
    shift_msa, scale_msa, gate_msa, shift_mlp, scale_mlp, gate_mlp = mod
    keep = is_action  # [1, N, 1]
    return [
        shift_msa * keep, scale_msa * keep, gate_msa * keep + (1 - keep),
        shift_mlp * keep, scale_mlp * keep, gate_mlp * keep + (1 - keep),
    ]
