"""The flow-matching logic both designs share: loss, sampling, masks, stage switches, saving.

A design subclasses ``FlowVLA`` with ``prepare_context`` (everything that does not depend on the
noisy chunk) and ``velocity`` (the flow field): ``qwen_vla_model.QwenVLAModel`` and
``pi0_model.Pi0Model``. ``modeling.build_model`` picks one from a preset.

Padding is invisible to the model: the noisy chunk is multiplied by ``action_mask`` before it
enters the expert (and the state by ``state_mask``), and the loss ignores mask = 0 cells, so
what a batch holds in padded cells changes neither the loss nor any gradient. Sampled chunks
are exactly zero in padded cells.
"""


from __future__ import annotations

import json
from contextlib import nullcontext
from pathlib import Path
from typing import Any

import torch
import torch.nn as nn

from unified_vla.errors import ConfigError
from unified_vla.losses import IGNORE_INDEX, masked_flow_matching_loss, total_loss
from unified_vla.models.processing import VLAProcessor
from unified_vla.models.sampling import euler_sample, interpolate, sample_time
from unified_vla.presets import Preset

WEIGHTS_FILE = "model.safetensors"
PRESET_FILE = "preset.json"
# The module groups whose parameter dtype is chosen separately (``StageConfig.params_dtype``, ``set_params_dtype``).
MODULE_GROUPS = ("vlm", "expert", "heads")


class FlowVLA(nn.Module):
    """Shared flow-matching logic; subclasses provide ``prepare_context`` and ``velocity``."""

    # Parameter-name prefixes of the ``heads`` group (the layers that read / write the action chunk); ``vlm.`` is
    # the VLM group, every other parameter the expert's.
    HEAD_PREFIXES: tuple[str, ...] = ()

    def __init__(self, preset: Preset, tokenizer) -> None:
        super().__init__()
        self.preset = preset
        self.tokenizer = tokenizer
        self.backbone_frozen = False
        self.text_only = False

    # ---- to implement ---------------------------------------------------------------------------
    def prepare_context(self, batch: dict[str, torch.Tensor], use_cache: bool = True) -> Any:
        """Everything that does not depend on (Y_tau, tau); ``use_cache`` also precomputes the
        expert's reusable keys / values (pi0 prefix, context-cached DiT)."""
        raise NotImplementedError

    def velocity(self, context: Any, noisy_actions: torch.Tensor, tau: torch.Tensor) -> torch.Tensor:
        raise NotImplementedError

    def vl_loss(self, context: Any, batch: dict[str, torch.Tensor]) -> torch.Tensor | None:
        return None

    def context_states(self, context: Any) -> tuple[torch.Tensor, torch.Tensor]:
        """VLM hidden states ``[B, T, d_vlm]`` and their validity ``[B, T]`` for one context."""
        raise NotImplementedError

    def pooled_context(self, context: Any) -> torch.Tensor:
        """Mean of the valid VLM states, ``[B, d_vlm]``: the RL value head's input.

        Not detached here: the value head applies the stop-gradient (docs/design.md, "RL").
        """
        hidden, valid = self.context_states(context)
        hidden = hidden.float()  # a bf16 VLM's states: the value head reads fp32 (a no-op for an fp32 VLM)
        weights = valid.to(hidden.dtype).unsqueeze(-1)  # [B, T, 1]
        return (hidden * weights).sum(1) / weights.sum(1).clamp(min=1)

    # ---- parameter dtype per module group (issue 37) ---------------------------------------------------
    def module_group(self, name: str) -> str:
        """``vlm``, ``expert`` or ``heads``: the group of the parameter called ``name``."""
        if name.startswith("vlm."):
            return "vlm"
        return "heads" if name.startswith(self.HEAD_PREFIXES) else "expert"

    def group_dtypes(self) -> dict[str, torch.dtype]:
        """Each group's parameter dtype (the first parameter's: ``set_params_dtype`` keeps a group uniform)."""
        found: dict[str, torch.dtype] = {}
        for name, param in self.named_parameters():
            found.setdefault(self.module_group(name), param.dtype)
        return found

    def group_reference(self, group: str) -> torch.Tensor:
        """One parameter of ``group`` (its dtype is the group's): read at every boundary, so not a scan of them all."""
        if group == "vlm":
            return next(self.vlm.parameters())
        raise NotImplementedError

    def group_dtype(self, group: str) -> torch.dtype:
        return self.group_reference(group).dtype

    def set_params_dtype(self, dtypes: dict[str, torch.dtype]) -> None:
        """Cast each named group's parameters (not its buffers: RoPE tables and step positions stay as built)."""
        unknown = set(dtypes) - set(MODULE_GROUPS)
        if unknown:
            raise ConfigError("params_dtype", sorted(unknown), f"the module groups are: {', '.join(MODULE_GROUPS)}")
        with torch.no_grad():
            for name, param in self.named_parameters():
                dtype = dtypes.get(self.module_group(name))
                if dtype is not None and param.dtype != dtype:
                    param.data = param.data.to(dtype)

    def to_group(self, x: torch.Tensor, src: str, dst: str) -> torch.Tensor:
        """``x``, computed by group ``src``, as group ``dst`` reads it: an explicit cast where their parameter dtypes
        differ (a bf16 VLM's states into the fp32 expert), whether or not autocast is on (autocast casts only the
        inputs of its own ops, and a bf16 tensor into an fp32 layer without it is an error); ``x`` itself where
        they match, so an all-fp32 model (and its golden values, autocast included) is unchanged."""
        source, target = self.group_dtype(src), self.group_dtype(dst)
        return x if source == target else x.to(target)

    # ---- FSDP2 (training/distributed.py): which modules are sharded one by one --------------------------
    def fsdp_units(self) -> list[tuple[str, nn.Module | list[nn.Module], tuple[str, ...]]]:
        """``(group, unit, forward methods)`` per block, in forward order: ``unit`` a module whose ``forward`` runs the
        whole block, or a list of modules (one FSDP group) for a block the model runs piece by piece; the methods are
        those of ``unit`` that read its parameters outside ``forward`` (FSDP's ``register_fsdp_forward_method``)."""
        return []

    # ---- RL: the frozen backbone's share of a context ---------------------------------------------
    # RL keeps the VLM frozen, so what it computes for an observation never changes during PPO: the
    # rollout stores it once and every epoch rebuilds only the trainable rest of the context.
    def frozen_context(self, batch: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """Batch-first tensors (``[B, ...]``) the frozen backbone computes for ``batch``; see ``frozen_layout``."""
        raise NotImplementedError

    def context_from_frozen(self, frozen: dict[str, torch.Tensor]) -> Any:
        """The context ``prepare_context(batch)`` would give, rebuilt from ``frozen_context(batch)``."""
        raise NotImplementedError

    def frozen_layout(self) -> dict[str, tuple[int, float]]:
        """Key -> (sequence dim, padding value) for the frozen tensors that have a token axis.

        Right-padding a token axis with these values (masked keys) changes nothing the expert
        computes, so frozen contexts of prompts of different lengths can be stacked.
        """
        raise NotImplementedError

    # ---- stage switches (subclasses hold the backbone as ``self.vlm``) -----------------------------
    def configure_stage(self, freeze_backbone: bool, text_only: bool) -> None:
        """T2A: ``freeze_backbone=True, text_only=True``; CPT / SFT: both False.

        A frozen backbone gets no gradients and runs under ``no_grad`` in eval mode; text-only
        refuses batches with images, so the vision tower is never called, and freezes the
        expert's image-only parameters (the spatial readout), which would get no gradient.
        """
        self.backbone_frozen = freeze_backbone
        self.text_only = text_only
        for param in self.vlm.parameters():
            param.requires_grad_(not freeze_backbone)
        for param in self.image_only_parameters():  # nothing to learn from without images
            param.requires_grad_(not text_only)
        if freeze_backbone:
            self.vlm.eval()

    def image_only_parameters(self) -> list[nn.Parameter]:
        """Expert parameters that read only visual tokens (frozen by ``text_only``)."""
        return []

    def train(self, mode: bool = True) -> FlowVLA:
        super().train(mode)
        if self.backbone_frozen:
            self.vlm.eval()
        return self

    def _backbone_context(self):
        return torch.no_grad() if self.backbone_frozen else nullcontext()

    def _check_batch(self, batch: dict[str, torch.Tensor]) -> None:
        if self.text_only and "pixel_values" in batch:
            raise ConfigError("pixel_values", "present", "the model is text-only (T2A stage): build batches without images")

    # ---- training -------------------------------------------------------------------------------
    def compute_loss(
        self, batch: dict[str, torch.Tensor], generator: torch.Generator | None = None
    ) -> tuple[torch.Tensor, dict[str, float]]:
        """``(L, metrics)`` for one batch; ``batch`` may carry ``noise [B, H, K]`` and ``tau [B]``.

        ``L = lambda_act * L_act + lambda_vl * L_vl``: ``L_act`` the two-level masked flow-matching
        loss on ``Y_tau = (1 - tau) Y0 + tau Y1`` against ``Y1 - Y0``, over ``flow.noise_samples``
        draws of (noise, tau) per observation (given ``noise`` / ``tau`` then have that many rows per
        sample, draw-major); ``L_vl`` the next-token loss on ``labels`` (absent labels: no ``L_vl``).

        The eager part (draws, input checks, whether there is an ``L_vl``, the metric floats) is
        kept out of ``loss_terms``, the tensor-only part that ``enable_compile`` compiles: each of
        them reads a tensor's value and would break the graph.
        """
        noise, tau = self.flow_draws(batch, generator)
        self.check_inputs(batch)
        with_vl = "labels" in batch and bool((batch["labels"] != IGNORE_INDEX).any())
        compiled = self._compiled.get("loss_terms")
        args = (batch, noise, tau, with_vl)
        loss, l_act, l_vl = compiled(self, *args) if compiled is not None else self.loss_terms(*args)
        metrics = {"loss": float(loss.detach()), "loss_act": float(l_act.detach())}
        if l_vl is not None:
            metrics["loss_vl"] = float(l_vl.detach())
        return loss, metrics

    def flow_draws(self, batch: dict[str, torch.Tensor], generator: torch.Generator | None = None
                   ) -> tuple[torch.Tensor, torch.Tensor]:
        """``(noise [D * B, H, K], tau [D * B])``: the batch's own, or drawn here (eager, so a compiled
        loss consumes the same random stream as an eager one)."""
        shape = (self.preset.flow.noise_samples * batch["actions"].shape[0], *batch["actions"].shape[1:])
        device = batch["actions"].device
        noise = batch.get("noise")
        if noise is None:
            noise = torch.randn(shape, generator=generator).to(device)
        elif tuple(noise.shape) != shape:
            raise ConfigError("noise.shape", tuple(noise.shape), f"must be {shape} (flow.noise_samples x batch, H, K)")
        tau = batch.get("tau")
        if tau is None:
            tau = sample_time(self.preset.flow, shape[0], device, generator)
        return noise, tau

    def check_inputs(self, batch: dict[str, torch.Tensor]) -> None:
        """The batch checks that read tensor values (run eagerly, before any compiled region)."""
        self._check_batch(batch)

    def loss_terms(self, batch: dict[str, torch.Tensor], noise: torch.Tensor, tau: torch.Tensor, with_vl: bool
                   ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]:
        """``(L, L_act, L_vl or None)`` from the given draws; tensors only, no graph break of ours."""
        draws = self.preset.flow.noise_samples
        actions, mask = batch["actions"].repeat(draws, 1, 1), batch["action_mask"].repeat(draws, 1, 1)  # [D * B, H, K]
        x_tau, target = interpolate(actions.float(), noise.float(), tau)
        # The cached path is exact and cheaper where the context does not depend on (Y_tau, tau):
        # a frozen backbone's prefix, and the context-cached DiT (its context stream runs once for all draws).
        context = self.prepare_context(batch, use_cache=self.backbone_frozen or self.preset.expert.context_cached)
        expert_context = repeat_rows(context, draws) if draws > 1 else context  # one encoding, D draws
        pred = self.velocity(expert_context, x_tau * mask, tau)
        l_act = masked_flow_matching_loss(pred, target, mask)
        l_vl = self.vl_loss(context, batch) if with_vl else None
        loss = total_loss(l_act, l_vl, self.preset.loss.lambda_act, self.preset.loss.lambda_vl)
        if self.preset.loss.lambda_readout > 0:
            loss = loss + self.preset.loss.lambda_readout * self.readout_regression_loss(context, batch)
        return loss, l_act, l_vl

    def readout_regression_loss(self, context: Any, batch: dict[str, torch.Tensor]) -> torch.Tensor:
        """Squared error of the readout head's guess of each sample's mean normalised action over its supervised
        steps ``[B, K]``, averaged over the active channels of the samples that have images (0 without any). Only
        with ``loss.lambda_readout`` > 0, which the preset allows only beside a spatial readout (a DiT expert's)."""
        observation, head = context.observation, self.expert.readout_head  # [B, d]; its Linear(d, K)
        mask = batch["action_mask"].float()  # [B, H, K]
        target = (batch["actions"].float() * mask).sum(1) / mask.sum(1).clamp(min=1)  # [B, K]
        has_image = (observation != 0).any(-1, keepdim=True)  # [B, 1]: the readout is exactly 0 without images
        active = (mask.sum(1) > 0) & has_image  # [B, K]
        error = (head(observation).float() - target).square() * active
        return error.sum() / active.sum().clamp(min=1)

    # ---- torch.compile (opt-in: StageConfig.compile) ----------------------------------------------
    @property
    def _compiled(self) -> dict[str, Any]:
        return self.__dict__.setdefault("_compiled_fns", {})

    def enable_compile(self, training: bool = True, sampling: bool = True, **options: Any) -> None:
        """``torch.compile`` the tensor-only parts: ``loss_terms`` (training) and ``velocity`` (every
        Euler step of ``sample_actions``). The unbound functions are compiled and called with the
        model, so a copy of the model calls them with itself. The first call of each compiles
        (minutes on CPU; inductor needs a C++ compiler); a new prompt length may recompile once
        with dynamic shapes."""
        if training:
            self._compiled["loss_terms"] = torch.compile(type(self).loss_terms, **options)
        if sampling:
            self._compiled["velocity"] = torch.compile(type(self).velocity, **options)

    def disable_compile(self) -> None:
        self._compiled.clear()

    def forward(self, batch: dict[str, torch.Tensor]) -> tuple[torch.Tensor, dict[str, float]]:
        """``compute_loss``: DDP synchronises gradients only through ``forward``."""
        return self.compute_loss(batch)

    # ---- inference --------------------------------------------------------------------------------
    @torch.no_grad()
    def sample_actions(
        self,
        batch: dict[str, torch.Tensor],
        noise: torch.Tensor | None = None,
        num_steps: int | None = None,
        generator: torch.Generator | None = None,
        use_cache: bool = True,
        context: Any | None = None,
    ) -> torch.Tensor:
        """Normalised chunks ``[B, H, K]`` by Euler integration from tau = 1 to 0 (default: preset steps).

        The context (VLM states, and with ``use_cache`` the expert's keys / values) is computed
        once per call; ``use_cache=False`` recomputes everything at every step (same result).
        ``context``: one ``prepare_context(batch)`` already computed (the RL noise actor reads it first).
        """
        mask = batch["action_mask"]
        b = mask.shape[0]
        shape = (b, self.preset.action.horizon, self.preset.action.action_dim)
        if noise is None:
            noise = torch.randn(shape, generator=generator)
        noise = noise.to(mask.device)  # a caller's noise (the server's, drawn on the CPU) meets the model's device
        if context is None:
            context = self.prepare_context(batch, use_cache=use_cache)
        steps = num_steps or self.preset.flow.num_inference_steps
        fmask = mask.float()
        compiled = self._compiled.get("velocity")
        velocity = self.velocity if compiled is None else (lambda *args: compiled(self, *args))
        chunk = euler_sample(lambda x, tau: velocity(context, x * fmask, tau), noise * fmask, steps)
        return chunk * fmask

    def processor(self) -> VLAProcessor:
        if self.tokenizer is None:
            raise ConfigError("tokenizer", None, "this model was built without a tokenizer (meta-device report)")
        return VLAProcessor(self.preset, self.tokenizer, image_token_id=self.vlm.config.image_token_id)

    # ---- persistence -------------------------------------------------------------------------------
    def save_pretrained(self, folder: str | Path) -> Path:
        """``preset.json`` + ``model.safetensors`` + the tokenizer, loadable by ``from_pretrained``."""
        from safetensors.torch import save_model

        folder = Path(folder)
        folder.mkdir(parents=True, exist_ok=True)
        (folder / PRESET_FILE).write_text(json.dumps(self.preset.model_dump(), indent=2))
        save_model(self, str(folder / WEIGHTS_FILE))
        if self.tokenizer is not None:
            self.tokenizer.save_pretrained(str(folder / "tokenizer"))
        return folder


def repeat_rows(context: Any, times: int) -> Any:
    """A context dataclass with every batch-first tensor tiled ``times`` over the batch (draw-major)."""
    import dataclasses

    def tile(value):
        if isinstance(value, torch.Tensor):
            return value.repeat(times, *([1] * (value.dim() - 1)))
        if isinstance(value, (list, tuple)):
            return type(value)(tile(v) for v in value)
        return value

    return dataclasses.replace(context, **{f.name: tile(getattr(context, f.name)) for f in dataclasses.fields(context)})


def visual_token_index(batch: dict[str, torch.Tensor]) -> torch.Tensor | None:
    """``[B, T]``: each visual token's rank among its sample's visual tokens, -1 elsewhere (None: no images).

    Views enter in order and each fills ``cells`` tokens, so the rank is ``view slot x cells +
    grid cell``, the spatial readout's index.
    """
    if "pixel_values" not in batch:
        return None
    is_visual = batch["mm_token_type_ids"].bool() & batch["attention_mask"].bool()  # [B, T]
    return torch.where(is_visual, is_visual.long().cumsum(1) - 1, torch.full_like(is_visual, -1, dtype=torch.long))
