"""Processor: (embodiment, instruction, camera views, packed actions) -> the model's batch dict.

The token stream of one sample (docs/design.md, "The prompt and the token stream" and "Flow matching": the context is [prompt + tagged images])::

    backbone.prompt_format "qwen_vla" (Qwen-VLA; every Qwen3.5 preset, the pi0-tiny-qwen-stream ablation):
    Qwen3.5:    prompt sentence, then the views, then [answer <|endoftext|>]
    PaliGemma:  the views, then the prompt sentence, then [answer <|endoftext|>]

    view   = <|tag_start|>view<|tag_end|><|vision_start|><|image_pad|> x N<|vision_end|>
    prompt = the embodiment's template + instruction (a VL sample: its question)
    answer = vision-language samples only: the L_vl targets

    backbone.prompt_format "openpi" (the pi0 presets; openpi's PaliGemma prefix, ``PaligemmaTokenizer``):
    PaliGemma:  <image> x N per view (untagged, in the prompt's camera order), then
                <bos> + task + "\n"  (task: the raw instruction, stripped, "_" and "\n" as spaces)

openpi's pi0 has no embodiment sentence and no view markers: with real PaliGemma weights, markers
would be tokens it never saw.

Why the prompt comes first for Qwen3.5: its attention is causal over the whole stream, so only
tokens *after* the instruction can condition on it. Prompt-first, every visual token is computed
knowing which object the instruction names ("is this patch the blue door?"), the fusion the seed
describes; views-first, the few instruction tokens at the end must find the object among all the
visual tokens themselves. Measured on MobileNav with the tiny preset, views-first policies ignored
the instruction entirely (README, Results). PaliGemma's prefix is bidirectional, so its order does
not change what a token can see; it keeps its usual images-then-text. ``N`` is the backbone's visual tokens per view
(``configuration.visual_tokens_per_image``). Images are resized to ``image_size`` squared
(bilinear, antialiased), scaled to [0, 1] and normalised with mean = std = 0.5 (Qwen3.5 and
SigLIP); for Qwen3.5 they are then cut into its flat patch layout (temporal patch 2, 2 x 2
merge windows) exactly as ``transformers``' ``Qwen2VLImageProcessor`` does (tested).

The batch (every value a tensor; ``B`` samples, ``T`` tokens after right padding)::

    input_ids       long[B, T]     attention_mask  long[B, T]     mm_token_type_ids int[B, T] (1 = image)
    num_views       long[B]        views of each sample (a batch mixes embodiments and view counts)
    pixel_values    Qwen3.5: float[sum patches, 3 * 2 * P * P] + image_grid_thw long[N_img, 3]
                    PaliGemma: float[N_img, 3, S, S]           (absent when no sample has images)
    action_mask     bool[B, H, K]  from the embodiment (c channels, min(chunk_size, H) steps); all ones
                                   for a sample with a body under loss.reduction "mean" (openpi: every cell
                                   of the chunk is fed and supervised, padding included)
    actions         float[B, H, K] normalised, packed (training only)
    state, state_mask float[B, K], bool[B, K]  (when the preset uses state)
    labels          long[B, T]     -100 except answer tokens (only when a sample has an answer)

Right padding: both backbones are causal over the text (PaliGemma's prefix is padding-masked),
so tokens after a sample's end never change its hidden states.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import torch
import torch.nn.functional as F

from unified_vla.action_space import action_mask as make_action_mask
from unified_vla.embodiment import TAG_END, TAG_START, Embodiment, load_embodiment
from unified_vla.errors import ConfigError
from unified_vla.images import letterbox_geometry
from unified_vla.losses import IGNORE_INDEX
from unified_vla.models.configuration import (
    IMAGE_MEAN,
    IMAGE_STD,
    QWEN_SPATIAL_MERGE,
    QWEN_TEMPORAL_PATCH,
    visual_tokens_per_image,
)
from unified_vla.models.tokenizer import (
    IMAGE_PAD_TOKEN,
    VISION_END_TOKEN,
    VISION_START_TOKEN,
    special_token_ids,
)
from unified_vla.presets import Preset


# What a checkpoint's weights mean besides their shapes: the token stream's order and the backbone's
# positional encoding. Bump it when either changes; a checkpoint of another layout is refused
# (its weights would load and silently compute something else).
#   1: views before the prompt, Qwen3.5 rotary over 1/4 of each head (before 2026-12-16)
#   2: prompt before the views (Qwen3.5), >= 16 rotary dims interleaved t/h/w
#   3: qwen-vla-tiny's expert has the spatial readout (expert.spatial_readout_views = 3)
#   4: the pi0 presets feed openpi's prefix (prompt_format "openpi"); Qwen-VLA unchanged (3 still loads)
MODEL_LAYOUT = 4
LAYOUTS_STILL_VALID = {"qwen-vla": (3,)}  # family -> earlier layouts whose weights mean the same today


@dataclass
class VLASample:
    """One example before batching.

    ``embodiment`` None means a pure vision-language sample: ``instruction`` is the question,
    ``answer`` the target text, and its action mask is all zero. ``images`` are
    ``(view, uint8[H, W, 3])`` in the order they are fed. ``actions`` / ``action_mask`` are the
    packed, normalised ``[H, K]`` arrays from the data pipeline (omit at inference).
    """

    embodiment: str | Embodiment | None
    instruction: str
    images: Sequence[tuple[str, np.ndarray]] = ()
    actions: np.ndarray | None = None
    action_mask: np.ndarray | None = None
    state: np.ndarray | None = None  # packed [K]
    state_mask: np.ndarray | None = None
    answer: str | None = None
    extras: dict = field(default_factory=dict)
    # The embodiment sentence as the data pipeline rendered it (dataset fps, instruction
    # templates); None: render it here from ``embodiment`` + ``instruction``.
    prompt: str | None = None


def openpi_clean_text(instruction: str) -> str:
    """openpi's ``PaligemmaTokenizer.tokenize`` text: stripped, underscores and newlines as spaces."""
    return str(instruction).strip().replace("_", " ").replace("\n", " ")


def check_views(body: Embodiment, views) -> None:
    """Refuse a view the embodiment's prompt does not name (its cameras are what the prompt tags)."""
    for view in views:
        if view not in body.cameras:
            raise ConfigError("images.view", view, f"{body.name} has cameras: {', '.join(body.cameras)}")


def instruction_tokens(text: str, instruction: str, offsets) -> list[bool]:
    """Per token of ``text``: whether it overlaps the instruction's characters (its last occurrence: the prompt
    ends with the task). All False if the instruction is not in the text as written."""
    start = text.rfind(instruction) if instruction else -1
    if start < 0:
        return [False] * len(offsets)
    end = start + len(instruction)
    return [bool(b > start and a < end) for a, b in offsets]


class VLAProcessor:
    """Turns ``VLASample``s into the batch dict the models take (see the module docstring)."""

    def __init__(self, preset: Preset, tokenizer, image_token_id: int | None = None) -> None:
        """``image_token_id``: the placeholder the backbone's config names (default: ours)."""
        self.preset = preset
        self.tokenizer = tokenizer
        special_token_ids(tokenizer, (TAG_START, TAG_END, VISION_START_TOKEN, VISION_END_TOKEN))  # clear error if absent
        if image_token_id is None:
            image_token_id = special_token_ids(tokenizer, (IMAGE_PAD_TOKEN,))[IMAGE_PAD_TOKEN]
        self.image_token_id = int(image_token_id)
        self.image_token = tokenizer.convert_ids_to_tokens(self.image_token_id)
        self.pad_token_id = tokenizer.pad_token_id
        self.tokens_per_image = visual_tokens_per_image(preset)
        self.image_size = preset.backbone.image_size
        self.patch_size = preset.backbone.patch_size
        self.is_qwen = preset.backbone.architecture == "qwen3_5"
        self._mean = torch.tensor(IMAGE_MEAN).view(3, 1, 1)
        self._std = torch.tensor(IMAGE_STD).view(3, 1, 1)

    # ---- text -------------------------------------------------------------------------------
    def view_marker(self, view: str) -> str:
        image = f"{VISION_START_TOKEN}{self.image_token * self.tokens_per_image}{VISION_END_TOKEN}"
        return f"{TAG_START}{view}{TAG_END}{image}"

    def prompt_text(self, sample: VLASample, body: Embodiment | None) -> str:
        if body is not None:
            check_views(body, [view for view, _ in sample.images])
        if self.preset.backbone.prompt_format == "openpi":
            images = "".join(self.image_token * self.tokens_per_image for _ in sample.images)
            return images + self.tokenizer.bos_token + openpi_clean_text(sample.instruction) + "\n"
        views = "".join(self.view_marker(view) for view, _ in sample.images)
        if body is None:
            prompt = sample.instruction
        else:
            prompt = sample.prompt if sample.prompt is not None else body.render_prompt(
                sample.instruction, chunk_size=self.label_steps(body))
        return prompt + views if self.is_qwen else views + prompt

    def chunk_steps(self, body: Embodiment) -> int:
        """Steps of a predicted chunk an env receives: the embodiment's chunk, at most H."""
        return min(body.chunk_size, self.preset.action.horizon)

    def label_steps(self, body: Embodiment) -> int:
        """Steps a training label covers (``action.supervised_horizon``): the chunk, or all H (openpi)."""
        return self.preset.action.horizon if self.preset.action.supervised_horizon == "horizon" else self.chunk_steps(body)

    # ---- images -----------------------------------------------------------------------------
    def image_tensor(self, image: np.ndarray) -> torch.Tensor:
        """uint8 ``[H, W, 3]`` (any H, W) -> normalised float ``[3, S, S]``, letterboxed if not square."""
        image = np.asarray(image)
        if image.dtype != np.uint8 or image.ndim != 3 or image.shape[-1] != 3:
            raise ConfigError("image", f"{image.dtype}{list(image.shape)}", "expected a uint8 [H, W, 3] RGB image")
        x = torch.from_numpy(np.ascontiguousarray(image)).permute(2, 0, 1).float().div(255.0)  # [3, H, W]
        size = self.image_size
        if x.shape[-2:] != (size, size):  # keep the aspect ratio: fit, then pad with black (unified_vla/images.py)
            height, width, top, left = letterbox_geometry(x.shape[-2], x.shape[-1], size)
            x = F.interpolate(x[None], size=(height, width), mode="bilinear", antialias=True, align_corners=False)[0]
            if (height, width) != (size, size):
                x = F.pad(x, (left, size - width - left, top, size - height - top))  # [3, S, S]
        return (x - self._mean) / self._std

    def qwen_patches(self, image: torch.Tensor) -> torch.Tensor:
        """``[3, S, S] -> [g * g, 3 * 2 * P * P]`` in Qwen's merge-window order (temporal patch repeated)."""
        p, m, t = self.patch_size, QWEN_SPATIAL_MERGE, QWEN_TEMPORAL_PATCH
        c, h, w = image.shape
        gh, gw = h // p, w // p
        x = image.reshape(c, gh // m, m, p, gw // m, m, p).permute(1, 4, 2, 5, 0, 3, 6)  # [gh/m, gw/m, m, m, c, p, p]
        x = x.unsqueeze(5).expand(-1, -1, -1, -1, -1, t, -1, -1)
        return x.reshape(gh * gw, c * t * p * p)

    # ---- batch ------------------------------------------------------------------------------
    def __call__(self, samples: Sequence[VLASample]) -> dict[str, torch.Tensor]:
        if not samples:
            raise ConfigError("samples", [], "a batch needs at least one sample")
        h, k = self.preset.action.horizon, self.preset.action.action_dim
        rows, label_rows, masks, num_views, images, instruction_rows = [], [], [], [], [], []
        mark_instruction = self.preset.expert.readout_conditioning == "instruction"
        for sample in samples:
            body = load_embodiment(sample.embodiment) if isinstance(sample.embodiment, str) else sample.embodiment
            text = self.prompt_text(sample, body)
            encoded = self.tokenizer(text, add_special_tokens=False, return_offsets_mapping=mark_instruction)
            ids = encoded["input_ids"]
            if mark_instruction:
                instruction_rows.append(instruction_tokens(text, sample.instruction, encoded["offset_mapping"]))
            labels = [IGNORE_INDEX] * len(ids)
            if sample.answer is not None:
                answer = self.tokenizer(" " + sample.answer + self.tokenizer.eos_token, add_special_tokens=False)["input_ids"]
                ids, labels = ids + answer, labels + answer
            rows.append(ids)
            label_rows.append(labels)
            num_views.append(len(sample.images))
            images += [self.image_tensor(image) for _, image in sample.images]
            if sample.action_mask is not None:
                mask = np.asarray(sample.action_mask, dtype=bool)
            elif body is not None:
                mask = make_action_mask(body.num_action_channels, self.label_steps(body), h, k)
            else:
                mask = np.zeros((h, k), dtype=bool)
            if mask.shape != (h, k):
                raise ConfigError("action_mask.shape", mask.shape, f"the preset's action tensor is [{h}, {k}]")
            if body is not None and self.preset.loss.reduction == "mean":
                mask = np.ones((h, k), dtype=bool)  # openpi: every cell fed and supervised
            masks.append(mask)

        length = max(len(r) for r in rows)
        input_ids = torch.full((len(rows), length), self.pad_token_id, dtype=torch.long)
        attention_mask = torch.zeros((len(rows), length), dtype=torch.long)
        labels = torch.full((len(rows), length), IGNORE_INDEX, dtype=torch.long)
        for i, (ids, lab) in enumerate(zip(rows, label_rows, strict=True)):
            input_ids[i, : len(ids)] = torch.tensor(ids)
            attention_mask[i, : len(ids)] = 1
            labels[i, : len(lab)] = torch.tensor(lab)
        batch: dict[str, torch.Tensor] = {
            "input_ids": input_ids,
            "attention_mask": attention_mask,
            "mm_token_type_ids": (input_ids == self.image_token_id).int(),
            "num_views": torch.tensor(num_views, dtype=torch.long),
            "action_mask": torch.from_numpy(np.stack(masks)),
        }
        if images:
            if self.is_qwen:
                batch["pixel_values"] = torch.cat([self.qwen_patches(x) for x in images])
                grid = self.image_size // self.patch_size
                batch["image_grid_thw"] = torch.tensor([[1, grid, grid]] * len(images), dtype=torch.long)
            else:
                batch["pixel_values"] = torch.stack(images)
        if mark_instruction:  # [B, T] bool: the instruction's own tokens (what the readout's FiLM is conditioned on)
            batch["instruction_mask"] = torch.zeros((len(rows), length), dtype=torch.bool)
            for i, marked in enumerate(instruction_rows):
                batch["instruction_mask"][i, : len(marked)] = torch.tensor(marked, dtype=torch.bool)
        if any(s.answer is not None for s in samples):
            batch["labels"] = labels
        if any(s.actions is not None for s in samples):
            batch["actions"] = torch.from_numpy(np.stack([
                np.zeros((h, k), np.float32) if s.actions is None else np.asarray(s.actions, np.float32)
                for s in samples
            ]))
        if self.preset.action.use_state:
            batch["state"] = torch.from_numpy(np.stack([
                np.zeros(k, np.float32) if s.state is None else np.asarray(s.state, np.float32) for s in samples
            ]))
            batch["state_mask"] = torch.from_numpy(np.stack([
                np.zeros(k, bool) if s.state_mask is None else np.asarray(s.state_mask, bool) for s in samples
            ]))
        return batch
