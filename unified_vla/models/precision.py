"""The training precision policy: bf16 autocast with fp32 islands (issue 17, part 1).

``StageConfig.bf16 = true`` runs the step under ``torch.autocast("cpu", torch.bfloat16)``. Plain
CPU autocast casts every matmul-like op to bf16, attention and convolutions included, and that
made the tiny model 2.1x *slower* than fp32 on an AMX host: CPU SDPA's bf16 backward was measured
3.8-7.5x slower than its fp32 one, the patch-embed convolution slower too. So the policy keeps
these ops in fp32 and lets autocast have only what it speeds up (the linears):

* attention: every scaled-dot-product attention, ours (``attention`` below: the DiT blocks,
  pi0's shared attention) and the backbones' (transformers' ``sdpa`` entry, wrapped once by
  ``install_attention_island``), runs with autocast off on fp32 q / k / v;
* convolutions: the vision patch embeddings (Conv2d SigLIP, Conv3d Qwen3.5) and the Gated-
  DeltaNet's depthwise causal Conv1d, through ``keep_fp32`` (a per-class fp32 subclass);
* losses and log-probs: already fp32 whatever the input dtype (``unified_vla.losses``,
  ``rl/flow_sde.py``), nothing to do here.

``bench/precision_ops.py`` measures each op's bf16 / fp32 time ratio (forward + backward) on the
machine it runs on and prints which ones the policy keeps in fp32. Without autocast every island
is the plain op: fp32 training, and the golden values, are bit-for-bit unchanged.

Hardware: bf16 only pays where the CPU multiplies bf16 natively (AMX or AVX512-BF16; oneDNN
reports it as ``torch.ops.mkldnn._is_mkldnn_bf16_supported()``). Elsewhere (e.g. AVX2-only AMD
EPYC) oneDNN emulates it and a bf16 matmul ran ~60x slower than fp32: ``native_bf16`` says which,
and the trainer warns when ``bf16: true`` meets such a CPU (as torchtune refuses bf16 where its
``verify_bf16_support`` is false; a warning here, so bf16 stays testable everywhere).
"""

from __future__ import annotations

import functools
import sys

import torch
import torch.nn as nn
import torch.nn.functional as F

# Module classes kept in fp32 under autocast (measured slower in bf16: bench/precision_ops.py).
FP32_MODULE_TYPES: tuple[type[nn.Module], ...] = (nn.Conv1d, nn.Conv2d, nn.Conv3d)


def native_bf16() -> bool:
    """Whether this CPU has native bf16 matmul (AMX / AVX512-BF16), where bf16 autocast can pay."""
    try:
        return bool(torch.ops.mkldnn._is_mkldnn_bf16_supported())
    except (AttributeError, RuntimeError):
        return False


def _autocast_on() -> bool:
    return torch.is_autocast_enabled("cpu")


def attention(q: torch.Tensor, k: torch.Tensor, v: torch.Tensor, **kwargs) -> torch.Tensor:
    """``F.scaled_dot_product_attention``, in fp32 under CPU autocast (the output stays fp32; the
    next linear casts it). Without autocast it is the plain call, bit for bit."""
    if _autocast_on():
        with torch.autocast("cpu", enabled=False):
            return F.scaled_dot_product_attention(q.float(), k.float(), v.float(), **kwargs)
    return F.scaled_dot_product_attention(q, k, v, **kwargs)


def _fp32_args(args: tuple, dtype: torch.dtype = torch.float32) -> tuple:
    return tuple(a.to(dtype) if isinstance(a, torch.Tensor) and a.is_floating_point() else a for a in args)


def _transformers_sdpa_island(original):
    @functools.wraps(original)
    def sdpa_attention_forward(module, query, key, value, attention_mask, *args, **kwargs):
        if _autocast_on():
            if isinstance(attention_mask, torch.Tensor) and attention_mask.is_floating_point():
                attention_mask = attention_mask.float()
            with torch.autocast("cpu", enabled=False):
                return original(module, query.float(), key.float(), value.float(), attention_mask, *args, **kwargs)
        return original(module, query, key, value, attention_mask, *args, **kwargs)

    sdpa_attention_forward.uvla_fp32_island = True
    return sdpa_attention_forward


def install_attention_island() -> None:
    """Wrap transformers' ``sdpa`` attention entry (once per process) so the backbones' attention
    runs in fp32 under CPU autocast; without autocast the wrapper calls the original unchanged."""
    from transformers.modeling_utils import ALL_ATTENTION_FUNCTIONS

    current = ALL_ATTENTION_FUNCTIONS["sdpa"]
    if not getattr(current, "uvla_fp32_island", False):
        ALL_ATTENTION_FUNCTIONS["sdpa"] = _transformers_sdpa_island(current)


@functools.cache
def _fp32_class(base: type[nn.Module]) -> type[nn.Module]:
    """``base`` whose forward runs with autocast off on fp32 inputs (its weights are fp32 already).

    A real subclass, named in this module so pickling and ``copy.deepcopy`` keep working,
    and a ``with`` block, which ``torch.compile`` traces without a graph break."""

    def forward(self, *args, **kwargs):
        if _autocast_on():
            # the weights' own dtype: fp32 as built; bf16 where params_dtype made the VLM bf16 (an fp32 input
            # against bf16 weights was "Input type (float) and bias type (c10::BFloat16) should be the same")
            weight = getattr(self, "weight", None)
            dtype = weight.dtype if isinstance(weight, torch.Tensor) and weight.is_floating_point() else torch.float32
            with torch.autocast("cpu", enabled=False):
                return base.forward(self, *_fp32_args(args, dtype), **kwargs)
        return base.forward(self, *args, **kwargs)

    name = f"Fp32{base.__name__}"
    cls = type(name, (base,), {"forward": forward, "__module__": __name__, "__qualname__": name,
                               "__doc__": f"{base.__name__} kept in fp32 under autocast (unified_vla.models.precision)."})
    setattr(sys.modules[__name__], name, cls)
    return cls


def keep_fp32(model: nn.Module, types: tuple[type[nn.Module], ...] = FP32_MODULE_TYPES) -> list[str]:
    """Turn every submodule of exactly one of ``types`` into its fp32 island class; returns their names.

    Parameters, buffers and state-dict keys are unchanged (only ``__class__`` moves to a subclass)."""
    names = []
    for name, module in model.named_modules():
        if type(module) in types:
            module.__class__ = _fp32_class(type(module))
            names.append(name)
    return names


def apply_precision_policy(model: nn.Module) -> list[str]:
    """The fp32 islands of a model (``build_model`` calls it): transformers' attention and the
    convolutions. A no-op for fp32 runs; returns the module names kept in fp32."""
    install_attention_island()
    return keep_fp32(model)
