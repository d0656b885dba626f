"""From a ``Preset`` to the Hugging Face configs of the backbone classes (no weights, no I/O).

The preset names the sizes a researcher compares (widths, depths, heads); the few extra
numbers the ``transformers`` classes need are derived here by documented rules, so the tiny
and small sizes are the *same classes* as the published models, only smaller:

* Qwen3.5 (Qwen-VLA): hybrid text stack, 3 Gated-DeltaNet layers per full-attention layer
  (``full_attention_interval = 4``, the published pattern). The linear-attention geometry keeps
  the published ratios: ``text_heads`` key heads, ``2 x text_heads`` value heads, head dim
  ``text_head_dim / 2`` (full size: 16 / 32 / 128, as released). Vision: patch 16, spatial merge
  2, temporal patch 2, output projected to the text width.
  Rotary positions (``qwen_rope_parameters``): the released model rotates 1/4 of each 256-dim head,
  32 frequencies interleaved over the (time, height, width) of the token grid as 11 / 11 / 10.
  That fraction of a tiny 16-dim head would be 2 frequencies, time and height only: visual
  tokens would carry no width position at all inside the language model. Smaller heads
  therefore rotate at least 16 dims (8 frequencies, 3 / 3 / 2), by the same interleaving rule.
* PaliGemma (pi0): SigLIP vision tower + Gemma decoder, ``image_size / patch_size`` squared
  visual tokens per image (256 at 224 / 14).
"""

from __future__ import annotations

from typing import Any

from unified_vla.presets import Preset

QWEN_FULL_VOCAB = 248320  # Qwen3.5's released vocabulary (the user's tokenizer comes with the weights)
QWEN_FULL_POSITION_EMBEDDINGS = 2304  # learned 48 x 48 vision position table of the released tower
IMAGE_MEAN = (0.5, 0.5, 0.5)  # both Qwen3.5 and SigLIP normalise RGB in [0, 1] with mean 0.5, std 0.5
IMAGE_STD = (0.5, 0.5, 0.5)
QWEN_SPATIAL_MERGE = 2
QWEN_TEMPORAL_PATCH = 2


def visual_tokens_per_image(preset: Preset) -> int:
    """Tokens one ``image_size x image_size`` view occupies in the backbone's stream."""
    grid = preset.backbone.image_size // preset.backbone.patch_size
    if preset.backbone.architecture == "qwen3_5":
        return (grid // QWEN_SPATIAL_MERGE) ** 2
    return grid * grid


def backbone_config(preset: Preset, vocab_size: int, special_ids: dict[str, int]):
    """The ``transformers`` config of the preset's VLM (``Qwen3_5Config`` or ``PaliGemmaConfig``)."""
    if preset.backbone.architecture == "qwen3_5":
        return _qwen3_5_config(preset, vocab_size, special_ids)
    return _paligemma_config(preset, vocab_size, special_ids)


def _text_dims(b, vocab_size: int) -> dict[str, Any]:
    """The language-model sizes both backbones take from the preset, under transformers' names."""
    return {
        "vocab_size": vocab_size,
        "hidden_size": b.text_hidden_size,
        "intermediate_size": b.text_intermediate_size,
        "num_hidden_layers": b.text_layers,
        "num_attention_heads": b.text_heads,
        "num_key_value_heads": b.text_kv_heads,
        "head_dim": b.text_head_dim,
    }


QWEN_PARTIAL_ROTARY = 0.25  # released Qwen3.5: 64 of 256 head dims rotate
QWEN_MIN_ROTARY_DIMS = 16


def qwen_rope_parameters(head_dim: int, theta: float = 10000.0) -> dict[str, Any]:
    """M-RoPE settings: rotated dims (>= 16, 1/4 of the head at full size) and their t / h / w split."""
    dims = min(head_dim, max(int(head_dim * QWEN_PARTIAL_ROTARY), QWEN_MIN_ROTARY_DIMS))
    frequencies = dims // 2
    t = h = -(-frequencies // 3)  # ceil: 32 -> 11 / 11 / 10 as released, 8 -> 3 / 3 / 2
    return {"rope_type": "default", "rope_theta": theta, "partial_rotary_factor": dims / head_dim,
            "mrope_section": [t, h, frequencies - t - h], "mrope_interleaved": True}


def _qwen3_5_config(preset: Preset, vocab_size: int, special_ids: dict[str, int]):
    from transformers import Qwen3_5Config

    b = preset.backbone
    full = preset.size == "full"
    text: dict[str, Any] = {
        **_text_dims(b, vocab_size),
        "linear_num_key_heads": b.text_heads,
        "linear_num_value_heads": 2 * b.text_heads,
        "linear_key_head_dim": max(4, b.text_head_dim // 2),
        "linear_value_head_dim": max(4, b.text_head_dim // 2),
        "layer_types": [
            "full_attention" if (i + 1) % b.full_attention_interval == 0 else "linear_attention"
            for i in range(b.text_layers)
        ],
        "pad_token_id": special_ids.get("<|pad|>"),
        "rope_parameters": qwen_rope_parameters(b.text_head_dim, b.rope_theta),
        "tie_word_embeddings": full,  # the released small Qwen3.5 checkpoints tie embeddings and LM head
    }
    vision = {
        "depth": b.vision_layers,
        "hidden_size": b.vision_hidden_size,
        "intermediate_size": b.vision_intermediate_size,
        "num_heads": b.vision_heads,
        "patch_size": b.patch_size,
        "spatial_merge_size": QWEN_SPATIAL_MERGE,
        "temporal_patch_size": QWEN_TEMPORAL_PATCH,
        "out_hidden_size": b.text_hidden_size,
        "num_position_embeddings": QWEN_FULL_POSITION_EMBEDDINGS if full else (b.image_size // b.patch_size) ** 2,
    }
    return Qwen3_5Config(
        text_config=text,
        vision_config=vision,
        image_token_id=special_ids["<|image_pad|>"],
        video_token_id=special_ids["<|video_pad|>"],
        vision_start_token_id=special_ids["<|vision_start|>"],
        vision_end_token_id=special_ids["<|vision_end|>"],
        tie_word_embeddings=full,
    )


def _paligemma_config(preset: Preset, vocab_size: int, special_ids: dict[str, int]):
    from transformers import PaliGemmaConfig

    b = preset.backbone
    text = {
        "model_type": "gemma",
        **_text_dims(b, vocab_size),
        "hidden_activation": "gelu_pytorch_tanh",
        "pad_token_id": special_ids.get("<|pad|>"),
    }
    vision = {
        "model_type": "siglip_vision_model",
        "hidden_size": b.vision_hidden_size,
        "intermediate_size": b.vision_intermediate_size,
        "num_hidden_layers": b.vision_layers,
        "num_attention_heads": b.vision_heads,
        "patch_size": b.patch_size,
        "image_size": b.image_size,
        "vision_use_head": False,
    }
    return PaliGemmaConfig(
        text_config=text,
        vision_config=vision,
        image_token_index=special_ids["<|image_pad|>"],
        vocab_size=vocab_size,
        projection_dim=b.text_hidden_size,
        hidden_size=b.text_hidden_size,
    )


def expert_gemma_config(preset: Preset):
    """pi0's action expert: a Gemma decoder of the expert's width sharing the backbone's attention geometry."""
    from transformers import GemmaConfig

    b, e = preset.backbone, preset.expert
    return GemmaConfig(
        vocab_size=8,  # the expert has no token embedding (removed after construction)
        hidden_size=e.width,
        intermediate_size=e.mlp_dim,
        num_hidden_layers=e.depth,
        num_attention_heads=e.num_heads,
        num_key_value_heads=b.text_kv_heads,
        head_dim=e.head_dim,
        hidden_activation="gelu_pytorch_tanh",
    )
