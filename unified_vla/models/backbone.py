"""The VLM backbone: a real ``transformers`` class, random-init at tiny / small size, loaded
from a local folder at full size (``from_pretrained(local_dir)``; nothing is ever downloaded).

* Qwen-VLA: ``Qwen3_5ForConditionalGeneration`` (early fusion; hybrid Gated-DeltaNet / full
  attention text stack). On CPU transformers warns that the gated-delta rule falls back to its
  reference PyTorch code (no flash-linear-attention): correct, only slower.
* pi0: ``PaliGemmaForConditionalGeneration`` (SigLIP + Gemma).

The tokenizer goes with the backbone: the project's own (``tokenizer.py``) for random-init
sizes, the one saved beside the weights otherwise.
"""

from __future__ import annotations

from pathlib import Path

import torch.nn as nn

from unified_vla.errors import ConfigError
from unified_vla.models.configuration import QWEN_FULL_VOCAB, backbone_config
from unified_vla.models.tokenizer import SPECIAL_TOKENS, add_missing_special_tokens, load_tokenizer, special_token_ids
from unified_vla.presets import Preset


def backbone_class(preset: Preset) -> type[nn.Module]:
    from transformers import PaliGemmaForConditionalGeneration, Qwen3_5ForConditionalGeneration

    return Qwen3_5ForConditionalGeneration if preset.backbone.architecture == "qwen3_5" else PaliGemmaForConditionalGeneration


def placeholder_special_ids(vocab_size: int) -> dict[str, int]:
    """Ids for a full-size model built without a tokenizer (meta-device parameter counts only)."""
    return {token: vocab_size - len(SPECIAL_TOKENS) + i for i, token in enumerate(SPECIAL_TOKENS)}


def full_vocab_size(preset: Preset) -> int:
    return preset.backbone.vocab_size or QWEN_FULL_VOCAB


def build_backbone(preset: Preset, pretrained_path: str | None = None, tokenizer=None):
    """``(vlm, tokenizer)``: random-init from the preset, or loaded from ``pretrained_path``.

    ``pretrained_path`` defaults to ``preset.backbone.pretrained_path``. A full-size preset
    without one is built with the published dimensions and a placeholder vocabulary, which is
    what the meta-device parameter report needs (``tokenizer`` is then None).
    """
    path = pretrained_path or preset.backbone.pretrained_path
    cls = backbone_class(preset)
    if path is not None:
        folder = Path(path)
        if not folder.is_dir():
            raise ConfigError("backbone.pretrained_path", str(path), "must be a local folder saved with save_pretrained")
        tokenizer = tokenizer if tokenizer is not None else load_tokenizer(str(folder))
        vlm = cls.from_pretrained(str(folder), local_files_only=True)
        image_token = tokenizer.convert_ids_to_tokens(vlm.config.image_token_id)
        if add_missing_special_tokens(tokenizer, image_token):  # the camera-view tags are new rows
            rows = vlm.get_input_embeddings().num_embeddings
            if len(tokenizer) > rows:  # never shrink: released vocabularies are padded
                vlm.resize_token_embeddings(len(tokenizer))
        return vlm, tokenizer
    if preset.size == "full" and tokenizer is None:
        vocab = full_vocab_size(preset)
        return cls(backbone_config(preset, vocab, placeholder_special_ids(vocab))), None
    tokenizer = tokenizer if tokenizer is not None else load_tokenizer()
    vocab = preset.backbone.vocab_size or len(tokenizer)
    return cls(backbone_config(preset, vocab, special_token_ids(tokenizer))), tokenizer
