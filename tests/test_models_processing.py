"""Tokenizer and processor: special tokens, camera tags, image layout, mixed batches, padding."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from unified_vla.embodiment import TAG_END, TAG_START, load_embodiment
from unified_vla.errors import ConfigError
from unified_vla.losses import IGNORE_INDEX
from unified_vla.models.configuration import visual_tokens_per_image
from unified_vla.models.fake import fake_samples
from unified_vla.models.modeling import build_model
from unified_vla.models.processing import VLAProcessor, VLASample
from unified_vla.models.tokenizer import (
    ASSET_DIR,
    IMAGE_PAD_TOKEN,
    SPECIAL_TOKENS,
    build_tokenizer,
    load_tokenizer,
    special_token_ids,
)
from unified_vla.presets import get_preset




def test_shipped_tokenizer_equals_a_fresh_build():
    """Regenerate with: python -m unified_vla.models.tokenizer --rebuild"""
    fresh = json.loads(build_tokenizer().backend_tokenizer.to_str())
    shipped = json.loads((ASSET_DIR / "tokenizer.json").read_text())
    assert fresh["model"]["vocab"] == shipped["model"]["vocab"]
    assert fresh["model"]["merges"] == shipped["model"]["merges"]


def test_tokenizer_round_trips_through_auto_tokenizer(tmp_path):
    from transformers import AutoTokenizer

    tokenizer = load_tokenizer()
    tokenizer.save_pretrained(str(tmp_path))
    again = AutoTokenizer.from_pretrained(str(tmp_path), local_files_only=True)
    text = f"{TAG_START}cam_left_wrist{TAG_END}{IMAGE_PAD_TOKEN * 3}The robot is aloha. Schwer-ünicode ok"
    assert again(text)["input_ids"] == tokenizer(text)["input_ids"]
    assert again.decode(tokenizer(text)["input_ids"]) == text
    ids = special_token_ids(tokenizer)
    assert set(ids) == set(SPECIAL_TOKENS) and len(set(ids.values())) == len(SPECIAL_TOKENS)
    # every special token is one id, never split
    for token, token_id in ids.items():
        assert tokenizer(token, add_special_tokens=False)["input_ids"] == [token_id]
    assert len(tokenizer) < 4096  # keeps the tiny LM head cheap


def test_qwen_patch_layout_matches_transformers_image_processor():
    from transformers import Qwen2VLImageProcessor

    preset = get_preset("qwen-vla-tiny")
    processor = VLAProcessor(preset, load_tokenizer())
    image = np.random.default_rng(0).integers(0, 256, (64, 64, 3), dtype=np.uint8)
    # Qwen3-VL / Qwen3.5 preprocessor settings (patch 16 released, the preset's patch here), merge 2,
    # mean = std = 0.5
    patch = preset.backbone.patch_size
    theirs = Qwen2VLImageProcessor(patch_size=patch, merge_size=2, temporal_patch_size=2, image_mean=[0.5] * 3,
                                   image_std=[0.5] * 3, min_pixels=64 * 64, max_pixels=64 * 64)(
        images=[image], return_tensors="pt")
    ours = processor.qwen_patches(processor.image_tensor(image))
    assert theirs["image_grid_thw"].tolist() == [[1, 64 // patch, 64 // patch]]
    assert ours.shape == theirs["pixel_values"].shape
    assert torch.allclose(ours, theirs["pixel_values"].float(), atol=1e-5)


@pytest.mark.parametrize("name", ["qwen-vla-tiny", "pi0-tiny-qwen-stream"])
def test_mixed_batch_shapes_tags_and_masks(name):
    preset = get_preset(name)
    processor = VLAProcessor(preset, load_tokenizer())
    samples = fake_samples(preset, 5, seed=0)
    batch = processor(samples)
    views = [len(s.images) for s in samples]
    n_tok = visual_tokens_per_image(preset)
    assert batch["num_views"].tolist() == views
    image_id = processor.image_token_id
    assert (batch["input_ids"] == image_id).sum(1).tolist() == [v * n_tok for v in views]
    assert torch.equal(batch["mm_token_type_ids"].bool(), batch["input_ids"] == image_id)
    n_images = sum(views)
    if preset.backbone.architecture == "qwen3_5":
        grid = preset.backbone.image_size // preset.backbone.patch_size
        assert batch["image_grid_thw"].tolist() == [[1, grid, grid]] * n_images
        patch = preset.backbone.patch_size
        assert batch["pixel_values"].shape == (n_images * grid * grid, 3 * 2 * patch * patch)
    else:
        assert batch["pixel_values"].shape == (n_images, 3, 64, 64)
    # right padding, attention mask = real tokens
    lengths = batch["attention_mask"].sum(1)
    for i in range(5):
        assert batch["attention_mask"][i, : lengths[i]].all() and not batch["attention_mask"][i, lengths[i]:].any()
    # the prompt sentence and the camera tags are in the stream
    text = processor.tokenizer.decode(batch["input_ids"][2, : lengths[2]])
    assert text.count(TAG_START) == 3 and f"{TAG_START}cam_left_wrist{TAG_END}" in text
    assert "The robot is aloha with dual arms." in text
    # action mask from the embodiment: c channels, min(chunk, H) steps
    body = load_embodiment("aloha")
    steps = min(body.chunk_size, preset.action.horizon)
    mask = batch["action_mask"][2]
    assert mask[:steps, : body.num_action_channels].all() and mask.sum() == steps * body.num_action_channels
    assert ("state" in batch) == preset.action.use_state


def test_pi0_feeds_openpis_prefix_token_for_token():
    """openpi's PaligemmaTokenizer: images (256 tokens each there, N here), then
    ``encode(cleaned_task, add_bos=True) + encode("\\n")``; no view tags, no embodiment sentence."""
    from unified_vla.models.processing import openpi_clean_text

    preset = get_preset("pi0-tiny")
    processor = VLAProcessor(preset, load_tokenizer())
    tokenizer = processor.tokenizer
    samples = fake_samples(preset, 5, seed=0)
    batch = processor(samples)
    n_tok = visual_tokens_per_image(preset)
    for i, sample in enumerate(samples):
        task = openpi_clean_text(sample.instruction)
        theirs = ([processor.image_token_id] * (n_tok * len(sample.images)) + [tokenizer.bos_token_id]
                  + tokenizer(task, add_special_tokens=False)["input_ids"] + tokenizer("\n", add_special_tokens=False)["input_ids"])
        length = int(batch["attention_mask"][i].sum())
        assert batch["input_ids"][i, :length].tolist() == theirs
    assert openpi_clean_text("  pick_up the\ncube ") == "pick up the cube"
    # every cell of a sample with a body is fed and supervised (openpi's plain MSE); a VL sample has none
    assert batch["action_mask"].all()


def test_vl_sample_labels_only_the_answer():
    preset = get_preset("qwen-vla-tiny")
    processor = VLAProcessor(preset, load_tokenizer())
    image = np.zeros((32, 32, 3), np.uint8)
    batch = processor([
        VLASample(None, "What colour is the cup?", [("ego", image)], answer="The cup is red."),
        VLASample("widowx", "put the spoon on the towel"),
    ])
    labels, ids = batch["labels"], batch["input_ids"]
    labelled = labels[0] != IGNORE_INDEX
    assert processor.tokenizer.decode(ids[0][labelled]) == " The cup is red.<|endoftext|>"
    assert torch.equal(labels[0][labelled], ids[0][labelled])
    assert (labels[1] == IGNORE_INDEX).all()
    assert not batch["action_mask"][0].any()  # a VL sample has no action cells


def test_bad_inputs_name_the_field():
    processor = VLAProcessor(get_preset("qwen-vla-tiny"), load_tokenizer())
    with pytest.raises(ConfigError, match="images.view.*widowx has cameras"):
        processor([VLASample("widowx", "x", [("ego", np.zeros((8, 8, 3), np.uint8))])])
    with pytest.raises(ConfigError, match="uint8"):
        processor([VLASample("widowx", "x", [("cam_wrist", np.zeros((8, 8, 3), np.float32))])])
    with pytest.raises(ConfigError, match="embodiment"):
        processor([VLASample("widowz", "x")])


@torch.no_grad()
@pytest.mark.parametrize("name", ["qwen-vla-tiny", "pi0-tiny"])
def test_a_sample_encodes_the_same_alone_or_padded_in_a_mixed_batch(name):
    torch.manual_seed(0)
    model = build_model(get_preset(name)).eval()
    for param_name, param in model.named_parameters():  # leave adaLN-Zero: a fresh DiT samples noise * mask
        if not param_name.startswith("vlm."):
            param.add_(torch.randn_like(param) * 0.05)
    processor = model.processor()
    samples = fake_samples(model.preset, 5, seed=1)
    batch = processor(samples)
    i = int(batch["attention_mask"].sum(1).argmin())  # the shortest sample: padded in the batch
    alone = processor([samples[i]])
    assert alone["input_ids"].shape[1] < batch["input_ids"].shape[1]
    if name.startswith("qwen"):
        together, single = model.encode(batch)[i], model.encode(alone)[0]
    else:
        together, single = model.prefix_hidden_states(batch)[i], model.prefix_hidden_states(alone)[0]
    n = single.shape[0]
    assert torch.allclose(together[:n], single, atol=1e-5)
    noise = torch.randn(1, *batch["actions"].shape[1:])
    full_noise = torch.randn(batch["actions"].shape)
    full_noise[i] = noise[0]
    single_chunk = model.sample_actions(alone, noise=noise)[0]
    assert torch.allclose(model.sample_actions(batch, noise=full_noise)[i], single_chunk, atol=1e-4)
    # the test can fail: the expert moved the chunk away from its noise, and by the context
    assert (single_chunk - noise[0] * alone["action_mask"][0]).abs().max() > 0.1


@pytest.mark.parametrize("name, prompt_first", [("qwen-vla-tiny", True), ("pi0-tiny-qwen-stream", False)])
def test_stream_order_puts_the_prompt_where_the_backbone_sees_it(name, prompt_first):
    preset = get_preset(name)
    processor = VLAProcessor(preset, load_tokenizer())
    body = load_embodiment("sim_base")
    image = np.zeros((preset.backbone.image_size,) * 2 + (3,), np.uint8)
    text = processor.prompt_text(VLASample(body, "go to the red door", [("ego", image)]), body)
    prompt = body.render_prompt("go to the red door", chunk_size=processor.chunk_steps(body))
    marker = processor.view_marker("ego")
    assert text == (prompt + marker if prompt_first else marker + prompt)


def test_qwen_visual_tokens_are_conditioned_on_the_instruction():
    """Prompt-first on a causal backbone: the same image gives other visual states under another instruction."""
    preset = get_preset("qwen-vla-tiny")
    torch.manual_seed(0)
    model = build_model(preset).eval()
    processor = model.processor()
    body = load_embodiment("sim_base")
    image = np.random.default_rng(0).integers(0, 255, (64, 64, 3), dtype=np.uint8)
    batch = processor([VLASample(body, "go to the red door", [("ego", image)]),
                       VLASample(body, "go to the blue crate", [("ego", image)])])
    with torch.no_grad():
        hidden = model.encode(batch)  # [2, T, d]
    visual = batch["input_ids"] == processor.image_token_id  # [2, T]
    first, second = hidden[0][visual[0]], hidden[1][visual[1]]  # [N, d] each
    assert first.shape == second.shape and first.shape[0] == processor.tokens_per_image
    assert (first - second).abs().max() > 1e-3
