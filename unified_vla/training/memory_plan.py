"""Memory plan of a preset's training stages on N GPUs (issue 37, part 3): does a stage fit, and how.

Before renting eight GPUs one wants to know whether ``qwen-vla-full`` CPT at the shipped batch fits
in 80 GiB each under plain DDP or only under FSDP2 full sharding, and what batch would. Everything
here is counted or derived on the ``meta`` device; nothing is allocated:

* parameters: counted on the meta build (``build_model(device="meta")``, as the parameter report),
  each tensor's bytes from its dtype (``params_dtype``: the VLM's dtype as the backbone loader
  makes it; the rest of the model is fp32);
* which parameters train: the stage's own freeze rules (``configure_stage``: T2A freezes the VLM);
* gradients: one per trainable parameter, in its dtype; AdamW: ``exp_avg`` + ``exp_avg_sq`` in fp32
  (8 bytes per trainable parameter); EMA: an fp32 shadow of the trainable parameters when the
  stage config sets ``ema_decay`` (``training/ema.py``);
* DDP (``gpus > 1``): torch's reducer keeps its gradient buckets as a second copy of the gradients
  (``wrap_model`` leaves ``gradient_as_bucket_view`` at its default, False);
* FSDP2 full sharding, as ``training/distributed.wrap_model`` wraps (one unit per block: each ViT block,
  VLM decoder layer and DiT / Gemma-expert block; the root holds the rest: embeddings, heads, adapter):
  parameters, gradients, optimiser and EMA divided by ``gpus``, plus the two largest units gathered at
  once (FSDP2 issues the next unit's all-gather while one computes; pi0's shared layers, run piece by piece,
  stay gathered from forward to backward: all of them count) and the largest trainable unit's unsharded
  gradients before its reduce-scatter;
* activations: per sample (below) times the stage config's ``batch_size``, which is per process
  (``MixtureLoader``); ``grad_accum`` runs micro-batches one after another and adds nothing;
* a fixed reserve of ``RESERVE_GIB`` for the CUDA context, cuBLAS workspaces and NCCL buffers (an
  estimate: typically 0.5-1 GiB on an H100, not measured here).

Activations per sample, per transformer stack: ``layers x tokens x hidden x factor x bytes``, where the
factor (values kept for backward per token, hidden unit and layer) is *counted* for this stack: its
own forward runs on the meta device at the preset's shapes under ``saved_tensors_hooks``, which sees
every tensor autograd keeps (each storage once, parameters excluded) with no memory and no compute;
attention is counted as the fused kernels that run for real keep it (``fused_attention_on_meta``).
The count equals a real CPU forward's, or exceeds it by at most a few percent (tested). A literature
factor does not fit these layers: Korthikanti et al. 2022 (eq. 1: 34 bytes at 16 bits = 17 values,
for a GPT layer with a 4h GeLU MLP, attention scores aside) against the counted, at bf16, ~19 of the
Qwen3.5 ViT, ~89 of the hybrid Qwen3.5 text stack (transformers' reference Gated-DeltaNet keeps its
chunks in fp32; the full-attention layers have 16 x 256-dim gated heads and a 3.6h SwiGLU), ~40 of
the DiT (its MLP is 6.7h), ~17 of SigLIP and ~44 of pi0's shared layers (Gemma-2B's 8h GeGLU). So the
literature factor is only the fallback for a stack whose forward cannot run on meta (its ``source``
then says so). Counted in fp32 for an fp32 config; for a bf16 config with bf16 weights and inputs, so
the code's own fp32 upcasts (RMSNorm, losses) stay fp32 but CUDA autocast's habit of keeping an fp32
original beside its bf16 cast is not seen: a bf16 figure may be low by that; ``bench/gpu.py``
measures the real peak beside the plan's figure. Qwen-VLA's VL loss adds the logits over the whole
vocabulary: ``tokens x vocab x (bytes + 8)`` (the logits, ``next_token_loss``'s fp32 copy and the fp32
log-softmax ``cross_entropy`` keeps). Checked against a measured CPU step with
``bench/gpu.py --cpu-calibration`` (docs/gpu.md).

Token counts per sample: ``views`` camera views (default the most any shipped embodiment has) of
``image_size`` pixels, ``(image_size / patch_size)^2`` patches each in the vision tower and the
backbone's visual tokens per view in the language model (after Qwen3.5's 2x2 merge), plus
``text_tokens`` (default 64 for the Qwen-VLA embodiment sentence with its view tags, 48 for pi0,
openpi's ``max_token_len``); the expert adds the H action tokens (and pi0's state token).
"""

from __future__ import annotations

import contextlib
import math
from dataclasses import asdict, dataclass, field
from typing import Any

from unified_vla.errors import ConfigError
from unified_vla.presets import Preset

GIB = 2**30
# The fallback factor: values kept per token x hidden unit x layer (Korthikanti et al. 2022, eq. 1: 34 bytes / 2)
ACTIVATION_VALUES = 17
FACTOR_SOURCE = ("Korthikanti et al. 2022 (arXiv:2205.05198) eq. 1: 34*s*b*h bytes per layer at 16-bit "
                 "(17 values), without the attention-score term (SDPA keeps no scores)")
ADAM_BYTES = 8  # exp_avg + exp_avg_sq, fp32
EMA_BYTES = 4  # fp32 shadow (training/ema.py)
RESERVE_GIB = 1.0  # CUDA context, cuBLAS workspace, NCCL buffers (estimate)
TEXT_TOKENS = {"qwen-vla": 64, "pi0": 48}
SUPERVISED_STAGES = ("t2a", "cpt", "sft")


@dataclass(frozen=True)
class ActivationTerm:
    """One transformer stack's activations for one sample."""

    component: str
    layers: int
    tokens: int  # per sample
    hidden: int
    bytes: int  # = layers x tokens x hidden x values x bytes per value
    values: float  # values kept per token x hidden unit x layer: the factor
    source: str  # where ``values`` comes from


@dataclass(frozen=True)
class StrategyPlan:
    """Per-GPU bytes of one strategy; ``rows`` keeps the order they are printed in."""

    strategy: str
    rows: dict[str, int]
    total: int
    fits: bool
    max_batch: int  # the largest per-GPU batch whose total fits (0: not even one sample)


@dataclass(frozen=True)
class StagePlan:
    stage: str
    batch_size: int
    grad_accum: int
    activation_bytes: int  # bytes per activation value (2: bf16 autocast)
    trainable_params: int
    activations_per_sample: list[ActivationTerm]
    ddp: StrategyPlan
    fsdp2: StrategyPlan

    @property
    def activation_bytes_per_sample(self) -> int:
        return sum(term.bytes for term in self.activations_per_sample)


@dataclass(frozen=True)
class MemoryPlan:
    preset: str
    gpus: int
    gpu_memory_gib: float
    params_dtype: str
    params: int
    param_bytes: int
    stages: list[StagePlan]
    assumptions: dict[str, Any] = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        out = asdict(self)
        for stage, plan in zip(out["stages"], self.stages, strict=True):
            stage["activation_bytes_per_sample"] = plan.activation_bytes_per_sample
        return out


def check_plan_options(gpus: int, gpu_memory_gib: float) -> None:
    """One-line errors naming the CLI option (``uvla presets show --plan``)."""
    if not isinstance(gpus, int) or gpus < 1:
        raise ConfigError("--gpus", gpus, "must be an integer >= 1")
    if not (isinstance(gpu_memory_gib, (int, float)) and math.isfinite(gpu_memory_gib) and gpu_memory_gib > 0):
        raise ConfigError("--gpu-memory", gpu_memory_gib, "must be a number of GiB > 0")


def max_views() -> int:
    """The most camera views any shipped embodiment feeds (3: aloha's ego + two wrists)."""
    from unified_vla.embodiment import shipped_embodiments

    return max((len(body.cameras) for body in shipped_embodiments()), default=1)


def memory_plan(preset: Preset, gpus: int, gpu_memory_gib: float, params_dtype: str | None = None,
                views: int | None = None, text_tokens: int | None = None,
                stages: tuple[str, ...] | None = None, configs: dict[str, Any] | None = None) -> MemoryPlan:
    """The plan of ``preset``'s supervised stages (its chain's: pi0 has no T2A) on ``gpus`` GPUs.

    ``configs``: stage -> ``StageConfig`` (default: the shipped ones, ``shipped_stage_config``),
    so a caller can plan a batch of its own (``bench/gpu.py --cpu-calibration``)."""
    import torch

    from unified_vla.models.backbone import resolve_params_dtype
    from unified_vla.models.modeling import build_model
    from unified_vla.training.config import shipped_stage_config

    check_plan_options(gpus, gpu_memory_gib)
    dtype = resolve_params_dtype(params_dtype)
    views = max_views() if views is None else views
    text_tokens = TEXT_TOKENS[preset.family] if text_tokens is None else text_tokens
    for name, value, low in (("views", views, 0), ("text_tokens", text_tokens, 1)):
        if not isinstance(value, int) or value < low:
            raise ConfigError(name, value, f"must be an integer >= {low}")
    if stages is None:
        stages = tuple(s for s in SUPERVISED_STAGES if s != "t2a" or preset.chain.t2a)
    for stage in stages:
        if stage not in SUPERVISED_STAGES:
            raise ConfigError("stage", stage, f"one of: {', '.join(SUPERVISED_STAGES)} (RL is not planned)")
    model = build_model(preset, device="meta", params_dtype=dtype)
    params = list(model.parameters())  # shared (tied) tensors once
    param_bytes = sum(p.numel() * p.element_size() for p in params)
    configs = {stage: (configs or {}).get(stage) or shipped_stage_config(stage, preset.name) for stage in stages}
    states = {}  # stage -> (trainable params, their gradient bytes, FSDP2 units): before any dtype cast below
    for stage in stages:
        model.configure_stage(freeze_backbone=stage == "t2a", text_only=stage == "t2a")
        trainable = [p for p in model.parameters() if p.requires_grad]
        states[stage] = (sum(p.numel() for p in trainable), sum(p.numel() * p.element_size() for p in trainable),
                         fsdp_units(model))
    plans = []
    for stage in stages:  # activation counts cast the meta model to the activation dtype (free on meta)
        model.configure_stage(freeze_backbone=stage == "t2a", text_only=stage == "t2a")
        act_bytes = 2 if configs[stage].bf16 else 4
        terms = activation_terms(model, stage, act_bytes, views, text_tokens)
        plans.append(_stage_plan(stage, configs[stage], gpus, gpu_memory_gib, param_bytes, *states[stage], act_bytes, terms))
    return MemoryPlan(
        preset=preset.name, gpus=gpus, gpu_memory_gib=float(gpu_memory_gib),
        params_dtype="bf16 VLM, fp32 rest" if dtype == torch.bfloat16 else "fp32",
        params=sum(p.numel() for p in params), param_bytes=param_bytes, stages=plans,
        assumptions={
            "activations": "per stack: layers x tokens x hidden x factor x bytes; the factor counted on the meta device "
                           "(saved_tensors_hooks over the stack's own forward); fallback " + FACTOR_SOURCE,
            "views": views, "text_tokens": text_tokens,
            "optimizer": "AdamW, two fp32 moments (8 bytes / trainable param)", "ema": "fp32 shadow when ema_decay is set",
            "reserve_gib": RESERVE_GIB, "batch": "the stage config's batch_size, per GPU (grad_accum adds nothing)",
            "ddp": "grad buckets: a second copy of the gradients (gradient_as_bucket_view=False)",
            "fsdp2": "wrap_model's units (one per block, then the root): states / gpus, "
                     "+ the two largest units gathered, + the largest trainable unit's unsharded gradients",
        },
    )


def _stage_plan(stage: str, config, gpus: int, gpu_memory_gib: float, param_bytes: int, n_trainable: int,
                grad_bytes: int, units: list[tuple[int, int, bool]], act_bytes: int, terms: list[ActivationTerm]) -> StagePlan:
    optimizer = ADAM_BYTES * n_trainable
    ema = EMA_BYTES * n_trainable if config.ema_decay else 0
    per_sample = sum(t.bytes for t in terms)
    activations = per_sample * config.batch_size
    reserve = int(RESERVE_GIB * GIB)
    budget = int(gpu_memory_gib * GIB)

    def strategy(name: str, rows: dict[str, int]) -> StrategyPlan:
        rows = {**rows, "activations": activations, "reserve": reserve}
        total = sum(rows.values())
        fixed = total - activations
        most = max(0, (budget - fixed) // per_sample) if per_sample else 0
        return StrategyPlan(name, rows, total, total <= budget, int(most))

    ddp = strategy("ddp", {"params": param_bytes, "grads": grad_bytes,
                           "grad_buckets": grad_bytes if gpus > 1 else 0, "optimizer": optimizer, "ema": ema})
    # the two largest units that reshard after their forward, plus every unit kept gathered to its backward
    gathered = (sum(sorted((b for b, _, kept in units if not kept), reverse=True)[:2])
                + sum(b for b, _, kept in units if kept))
    unsharded_grads = max((g for _, g, _ in units), default=0)

    def shard(n: int) -> int:
        return -(-n // gpus)  # ceil: the last rank's padded shard

    fsdp = strategy("fsdp2", {"params": shard(param_bytes), "grads": shard(grad_bytes), "optimizer": shard(optimizer),
                              "ema": shard(ema), "gathered_params": gathered if gpus > 1 else 0,
                              "unsharded_grads": unsharded_grads if gpus > 1 else 0})
    return StagePlan(stage, config.batch_size, config.grad_accum, act_bytes, n_trainable, terms, ddp, fsdp)


def fsdp_units(model) -> list[tuple[int, int, bool]]:
    """(parameter bytes, trainable-gradient bytes, kept gathered from forward to backward) of each unit
    ``wrap_model(strategy="fsdp2")`` makes (``distributed.fsdp2_units``: one per block, then the root holding every
    other parameter; a block run piece by piece, pi0's shared layers, is kept gathered)."""
    from unified_vla.training.distributed import fsdp2_units

    units, inside = [], set()
    for unit, _ in fsdp2_units(model):
        params = list(dict.fromkeys(p for module in (unit if isinstance(unit, list) else [unit])
                                    for p in module.parameters()))
        units.append((params, isinstance(unit, list)))
        inside |= {id(p) for p in params}
    units.append(([p for p in model.parameters() if id(p) not in inside], False))
    return [(sum(p.numel() * p.element_size() for p in unit),
             sum(p.numel() * p.element_size() for p in unit if p.requires_grad), kept) for unit, kept in units if unit]


def activation_terms(model, stage: str, act_bytes: int, views: int, text_tokens: int) -> list[ActivationTerm]:
    """Per-sample activations of each stack the stage runs with gradients (see the module docstring).

    ``model`` is a meta-device build; it is cast to the activation dtype here (free on meta)."""
    import torch

    from unified_vla.models.configuration import visual_tokens_per_image

    preset = model.preset
    b, e = preset.backbone, preset.expert
    dtype = torch.bfloat16 if act_bytes == 2 else torch.float32
    model.to(dtype)
    frozen = stage == "t2a"  # VLM frozen (no_grad: keeps nothing) and text only (no vision tower)
    views = 0 if frozen else views
    lm_tokens = text_tokens + views * visual_tokens_per_image(preset)  # [per sample] in the language model
    counter = _Counter(model, dtype, act_bytes)
    terms = []
    if preset.family == "qwen-vla":
        if views:
            terms.append(counter.term("vision tower (Qwen3.5 ViT + merger)", b.vision_layers,
                                      views * (b.image_size // b.patch_size) ** 2, b.vision_hidden_size,
                                      lambda: _qwen_vision(model, views, dtype)))
        if not frozen:
            terms.append(counter.term("language model", b.text_layers, lm_tokens, b.text_hidden_size,
                                      lambda: _qwen_language(model, lm_tokens, dtype)))
        draws, horizon = preset.flow.noise_samples, preset.action.horizon
        # [context + H] per draw; a cached context runs once for all draws
        expert_tokens = lm_tokens + draws * horizon if e.context_cached else draws * (lm_tokens + horizon)
        terms.append(counter.term("DiT expert", e.depth, expert_tokens, e.width,
                                  lambda: _dit(model, lm_tokens, views, frozen, dtype)))
        if not frozen and preset.loss.lambda_vl > 0:
            vocab = model.vlm.lm_head.out_features
            terms.append(ActivationTerm("VL logits (whole vocabulary)", 1, lm_tokens, vocab,
                                        lm_tokens * vocab * (act_bytes + 8), (act_bytes + 8) / act_bytes, VL_SOURCE))
    else:
        if views:
            terms.append(counter.term("vision tower (SigLIP + projector)", b.vision_layers,
                                      views * (b.image_size // b.patch_size) ** 2, b.vision_hidden_size,
                                      lambda: _siglip(model, views, dtype)))
        suffix = preset.action.horizon + (1 if preset.action.use_state else 0)
        name = "expert layers (suffix; prefix cached, frozen)" if frozen else "shared-attention layers (prefix + suffix)"
        draws = preset.flow.noise_samples  # the prefix runs again with each draw's suffix (uncached)
        terms.append(counter.term(name, b.text_layers, draws * (suffix if frozen else lm_tokens + suffix),
                                  e.width if frozen else b.text_hidden_size,
                                  lambda: _pi0_layers(model, lm_tokens, frozen, dtype)))
    return terms


COUNT_SOURCE = ("counted: the bytes autograd saves for backward (torch.autograd.graph.saved_tensors_hooks, each "
                "storage once, parameters excluded) in this stack's own forward on the meta device at these shapes")
VL_SOURCE = "formula: the logits (activation dtype) + next_token_loss's fp32 copy + the fp32 log-softmax it keeps"


class _Counter:
    """Counts one stack's saved activations on the meta device; where that fails (an implementation that
    reads a value), falls back to the literature factor and says so in the term's ``source``."""

    def __init__(self, model, dtype, act_bytes: int) -> None:
        self.model, self.dtype, self.act_bytes = model, dtype, act_bytes

    def term(self, component: str, layers: int, tokens: int, hidden: int, run) -> ActivationTerm:
        units = layers * tokens * hidden
        try:
            counted = saved_bytes(run, self.model.parameters())
        except Exception as err:  # noqa: BLE001  (any failure of a meta forward: fall back, and say why)
            counted = units * ACTIVATION_VALUES * self.act_bytes
            return ActivationTerm(component, layers, tokens, hidden, counted, float(ACTIVATION_VALUES),
                                  f"fallback ({type(err).__name__} on meta): {FACTOR_SOURCE}")
        return ActivationTerm(component, layers, tokens, hidden, counted, counted / units / self.act_bytes, COUNT_SOURCE)


def saved_bytes(run, parameters) -> int:
    """Bytes autograd keeps for backward while ``run()`` executes: each storage once (views of one
    tensor are one allocation), parameters excluded (they are counted as parameters). Works on the meta
    device, where a storage has a size but no data: nothing is allocated or computed."""
    import torch

    skip = {p.untyped_storage()._cdata for p in parameters}
    kept: dict[int, int] = {}

    def pack(tensor):
        storage = tensor.untyped_storage()
        if storage._cdata not in skip:
            kept[storage._cdata] = storage.nbytes()
        return tensor

    with torch.autograd.graph.saved_tensors_hooks(pack, lambda tensor: tensor), fused_attention_on_meta():
        run()
    return sum(kept.values())


@contextlib.contextmanager
def fused_attention_on_meta():
    """On the meta device, ``scaled_dot_product_attention`` keeps what a fused kernel keeps.

    The meta device has no kernels to choose from, so SDPA there takes the math path, which keeps the
    ``[B, heads, T, T]`` attention probabilities; the kernels that run for real (CUDA's flash and
    memory-efficient ones, the CPU's flash one) keep q, k, v, the output, a float32 log-sum-exp per
    query and, given a mask, its additive bias. This stands in for them on meta only (tested equal to
    a real CPU forward's count)."""
    import torch.nn.functional as F

    original = F.scaled_dot_product_attention

    def sdpa(query, key, value, *args, **kwargs):
        if query.device.type != "meta":
            return original(query, key, value, *args, **kwargs)
        mask = kwargs.get("attn_mask", args[0] if args else None)
        return _FusedAttention.apply(query, key, value, mask)

    F.scaled_dot_product_attention = sdpa
    try:
        yield
    finally:
        F.scaled_dot_product_attention = original


def _fused_attention_class():
    import torch

    class FusedAttention(torch.autograd.Function):
        """Shapes only: ``[..., L, E] x [..., S, E] x [..., S, Ev] -> [..., L, Ev]``, saving what a fused
        kernel saves (and, given a mask, the additive bias it makes of it)."""

        @staticmethod
        def forward(ctx, query, key, value, mask):
            out = query.new_empty(*query.shape[:-1], value.shape[-1])  # [..., L, Ev]
            logsumexp = query.new_empty(query.shape[:-1], dtype=torch.float32)  # [..., L]
            saved = [query, key, value, out, logsumexp]
            if mask is not None:  # a boolean mask is kept as an additive bias in the query's dtype, [B, 1, L, S]
                saved.append(query.new_empty(mask.shape))
            ctx.save_for_backward(*saved)
            return out

        @staticmethod
        def backward(ctx, grad):  # never run: meta counts stop at the forward
            raise NotImplementedError

    return FusedAttention


class _LazyFusedAttention:
    """``_FusedAttention.apply`` without importing torch when this module is imported (the CLI's start)."""

    _cls = None

    @classmethod
    def apply(cls, *args):
        if cls._cls is None:
            cls._cls = _fused_attention_class()
        return cls._cls.apply(*args)


_FusedAttention = _LazyFusedAttention


def _meta(*shape, dtype=None, grad: bool = False, device: str = "meta"):
    """An input of ``shape``: empty on the meta device; random elsewhere (a real forward, to check a count)."""
    import torch

    make = torch.empty if device == "meta" else torch.randn
    return make(*shape, device=device, dtype=dtype or torch.float32, requires_grad=grad)


def _qwen_vision(model, views: int, dtype, device: str = "meta") -> None:
    """The Qwen3.5 vision tower on ``views`` images; the grid bookkeeping (which reads values) is
    computed on the CPU and handed in precomputed, as transformers' kwargs allow."""
    import torch
    from transformers.vision_utils import (
        get_vision_attention_seqlens,
        get_vision_interpolation_indices_and_weights,
        get_vision_position_ids,
    )

    from unified_vla.models.configuration import QWEN_TEMPORAL_PATCH

    vis = model.vlm.model.visual
    b = model.preset.backbone
    side = b.image_size // b.patch_size
    grid = torch.tensor([[1, side, side]] * views)  # [views, (t, h, w)]
    indices, weights = get_vision_interpolation_indices_and_weights(
        grid, num_grid_per_side=vis.num_grid_per_side, mode=vis.interpolation_mode,
        align_corners=vis.interpolation_align_corners, spatial_merge_size=vis.config.spatial_merge_size, kwargs=None)
    positions = get_vision_position_ids(grid, vis.spatial_merge_size, kwargs=None)
    cu_seqlens, _ = get_vision_attention_seqlens(grid, vis.config, kwargs=None)  # stays on the CPU: split sizes
    pixels = _meta(views * side * side, 3 * QWEN_TEMPORAL_PATCH * b.patch_size ** 2, dtype=dtype,
                   device=device)  # [N, C*T*P*P]
    out = vis(pixels, grid_thw=grid.to(device), interp_indices=indices.to(device), interp_weights=weights.to(device),
              position_ids=positions.to(device), cu_seqlens=cu_seqlens)
    out.pooler_output.sum()


def _qwen_language(model, tokens: int, dtype, device: str = "meta") -> None:
    import torch

    lm = model.vlm.model.language_model
    positions = torch.arange(tokens, device=device)[None, None].expand(3, 1, tokens)  # [(t, h, w), B, T]
    lm(inputs_embeds=_meta(1, tokens, lm.config.hidden_size, dtype=dtype, grad=True, device=device),
       position_ids=positions, use_cache=False).last_hidden_state.sum()


def _dit(model, tokens: int, views: int, frozen: bool, dtype, device: str = "meta") -> None:
    """``loss_terms``' expert part: the context (cached when the backbone is frozen or the preset caches it),
    ``flow.noise_samples`` draws sharing it, and the velocity over ``[context + H]``."""
    import torch

    from unified_vla.models.flow_vla import repeat_rows

    preset, expert = model.preset, model.expert
    draws = preset.flow.noise_samples
    hidden = _meta(1, tokens, model.vlm.config.text_config.hidden_size, dtype=dtype, grad=not frozen, device=device)
    mask = torch.ones(1, tokens, dtype=torch.bool, device=device)
    index = torch.zeros(1, tokens, dtype=torch.long, device=device) if views and expert.readout_views else None
    expert.check_views = lambda visual_index: None  # reads a value; nothing to check on meta
    try:
        context = expert.encode_context(hidden, mask, build_cache=frozen or preset.expert.context_cached,
                                        visual_index=index)
    finally:
        del expert.check_views
    context = repeat_rows(context, draws) if draws > 1 else context
    h, k = preset.action.horizon, preset.action.action_dim
    expert(context, _meta(draws, h, k, device=device), _meta(draws, device=device).sigmoid()).float().sum()


def _siglip(model, views: int, dtype, device: str = "meta") -> None:
    b = model.preset.backbone
    pixels = _meta(views, 3, b.image_size, b.image_size, dtype=dtype, device=device)  # [views, C, S, S]
    model.vlm.model.get_image_features(pixels).pooler_output.sum()


def _pi0_layers(model, prefix: int, frozen: bool, dtype, device: str = "meta") -> None:
    """``velocity`` as training runs it: the whole prefix with the suffix (uncached), or, with the VLM
    frozen (T2A), the suffix against the prefix keys / values computed once without gradients."""
    import torch

    from unified_vla.models.flow_vla import repeat_rows
    from unified_vla.models.pi0_model import Pi0Context

    preset = model.preset
    b = preset.backbone
    draws = preset.flow.noise_samples
    state = _meta(1, preset.action.action_dim, device=device) if preset.action.use_state else None
    context = Pi0Context(_meta(1, prefix, b.text_hidden_size, dtype=dtype, grad=not frozen, device=device),
                         torch.ones(1, prefix, dtype=torch.bool, device=device), state)
    if frozen:
        context.kv = [(_meta(1, b.text_kv_heads, prefix, b.text_head_dim, dtype=dtype, device=device),
                       _meta(1, b.text_kv_heads, prefix, b.text_head_dim, dtype=dtype, device=device))
                      for _ in range(b.text_layers)]
    context = repeat_rows(context, draws) if draws > 1 else context
    h, k = preset.action.horizon, preset.action.action_dim
    tau = _meta(draws, device=device).sigmoid()  # [D] in (0, 1)
    model.velocity(context, _meta(draws, h, k, device=device), tau).sum()


def process_memory() -> dict[str, int]:
    """This process's resident memory now (``VmRSS``) and at its peak (``VmHWM``), in bytes (Linux ``/proc``):
    what the plan is checked against on a CPU."""
    out = {}
    with open("/proc/self/status") as status:
        for line in status:
            key, _, value = line.partition(":")
            if key in ("VmRSS", "VmHWM"):
                out[key] = int(value.split()[0]) * 1024
    return out
