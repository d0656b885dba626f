"""The VLM backbone: a real ``transformers`` class, random-init at tiny / small size, loaded
from a local folder at full size (``from_pretrained(local_dir)``; nothing is ever downloaded).

* Qwen-VLA: ``Qwen3_5ForConditionalGeneration`` (early fusion; hybrid Gated-DeltaNet / full
  attention text stack). On CPU transformers warns that the gated-delta rule falls back to its
  reference PyTorch code (no flash-linear-attention): correct, only slower.
* pi0: ``PaliGemmaForConditionalGeneration`` (SigLIP + Gemma).

The tokenizer goes with the backbone: the project's own (``tokenizer.py``) for random-init
sizes, the one saved beside the weights otherwise.

Memory (issue 37): a released checkpoint is bf16 on disk (Qwen3.5-4B: ~9 GB; its fp32 copy would be
~18 GB more). ``params_dtype`` says what the VLM's parameters are in memory; the rest of the model
(expert, adapter) stays fp32 whatever it is. The installed transformers (5.x) has no
``low_cpu_mem_usage`` switch any more (it ignores the flag): ``from_pretrained`` always builds
the model on the ``meta`` device and then materialises each tensor straight from the memory-mapped
safetensors file in ``dtype``. With ``dtype`` equal to the file's (bf16 -> bf16) the parameters
*are* the file's pages, so the load adds about the weights' bytes and no more (measured in
``tests/test_gpu_readiness.py``: peak RSS during the load, every weight touched, against the file's
bytes); with fp32 each tensor is converted, an fp32 copy of the whole VLM.
"""

from __future__ import annotations

from pathlib import Path

import torch
import torch.nn as nn

from unified_vla.errors import ConfigError
from unified_vla.models.configuration import QWEN_FULL_VOCAB, backbone_config
from unified_vla.models.tokenizer import (
    SPECIAL_TOKENS,
    add_missing_special_tokens,
    load_tokenizer,
    special_token_ids,
)
from unified_vla.presets import Preset


def backbone_class(preset: Preset) -> type[nn.Module]:
    from transformers import (
        PaliGemmaForConditionalGeneration,
        Qwen3_5ForConditionalGeneration,
    )

    return Qwen3_5ForConditionalGeneration if preset.backbone.architecture == "qwen3_5" else PaliGemmaForConditionalGeneration


def placeholder_special_ids(vocab_size: int) -> dict[str, int]:
    """Ids for a full-size model built without a tokenizer (meta-device parameter counts only)."""
    return {token: vocab_size - len(SPECIAL_TOKENS) + i for i, token in enumerate(SPECIAL_TOKENS)}


def full_vocab_size(preset: Preset) -> int:
    return preset.backbone.vocab_size or QWEN_FULL_VOCAB


# What ``params_dtype`` accepts: the trainer's fp32 (its optimiser updates fp32 weights, bf16 is
# autocast) and bf16, the released checkpoints' dtype (inference, or loading without a copy).
PARAMS_DTYPES: dict[str, torch.dtype] = {"fp32": torch.float32, "float32": torch.float32,
                                         "bf16": torch.bfloat16, "bfloat16": torch.bfloat16}


def resolve_params_dtype(value: str | torch.dtype | None) -> torch.dtype:
    """``None`` -> fp32; ``"bf16"`` / ``torch.bfloat16`` / ``"fp32"`` ... -> the dtype; else a ConfigError.

    fp32 is the default, not transformers' ``"auto"`` (the file's dtype): ``"auto"`` would make a
    bf16 checkpoint a bf16 VLM beside an fp32 expert without anyone asking for it."""
    if value is None:
        return torch.float32
    if isinstance(value, torch.dtype) and value in PARAMS_DTYPES.values():
        return value
    if isinstance(value, str) and value.lower() in PARAMS_DTYPES:
        return PARAMS_DTYPES[value.lower()]
    raise ConfigError("params_dtype", str(value), "one of: fp32, bf16")


def build_backbone(preset: Preset, pretrained_path: str | None = None, tokenizer=None,
                   params_dtype: str | torch.dtype | None = None):
    """``(vlm, tokenizer)``: random-init from the preset, or loaded from ``pretrained_path``.

    ``pretrained_path`` defaults to ``preset.backbone.pretrained_path``. A full-size preset
    without one is built with the published dimensions and a placeholder vocabulary, which is
    what the meta-device parameter report needs (``tokenizer`` is then None).

    ``params_dtype`` (default fp32): the dtype of the VLM's parameters. A bf16 checkpoint loaded
    as bf16 is never copied to fp32 (see the module docstring); random init in bf16 is built in
    bf16 directly. fp32 random init is the unchanged ``cls(config)`` (golden values).
    """
    dtype = resolve_params_dtype(params_dtype)
    path = pretrained_path or preset.backbone.pretrained_path
    cls = backbone_class(preset)
    if path is not None:
        folder = Path(path)
        if not folder.is_dir():
            raise ConfigError("backbone.pretrained_path", str(path), "must be a local folder saved with save_pretrained")
        tokenizer = tokenizer if tokenizer is not None else load_tokenizer(str(folder))
        # meta-device init, then each tensor from the mmap'd file in ``dtype`` (transformers 5.x)
        vlm = cls.from_pretrained(str(folder), local_files_only=True, dtype=dtype)
        image_token = tokenizer.convert_ids_to_tokens(vlm.config.image_token_id)
        if add_missing_special_tokens(tokenizer, image_token):  # the camera-view tags are new rows
            rows = vlm.get_input_embeddings().num_embeddings
            if len(tokenizer) > rows:  # never shrink: released vocabularies are padded
                vlm.resize_token_embeddings(len(tokenizer))
        return vlm, tokenizer
    if preset.size == "full" and tokenizer is None:
        vocab = full_vocab_size(preset)
        return _random_init(cls, backbone_config(preset, vocab, placeholder_special_ids(vocab)), dtype), None
    tokenizer = tokenizer if tokenizer is not None else load_tokenizer()
    vocab = preset.backbone.vocab_size or len(tokenizer)
    return _random_init(cls, backbone_config(preset, vocab, special_token_ids(tokenizer)), dtype), tokenizer


def _random_init(cls: type[nn.Module], config, dtype: torch.dtype) -> nn.Module:
    """fp32: ``cls(config)`` as always; bf16: built in bf16 (no fp32 model first, which at full size
    would be a 4-byte copy of every weight)."""
    if dtype == torch.float32:
        return cls(config)
    return cls._from_config(config, dtype=dtype)
