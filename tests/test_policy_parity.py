"""Train/inference parity and the policy's state normalisation, with independently derived numbers.

* A recorded frame fed to ``Policy`` as an observation (views in a gymnasium ``Dict``'s sorted
  order, native state, native image size) gives the model the inputs the data pipeline gave it
  in training: the same token stream (prompt sentence, fps included, view tags in the prompt's
  camera order), the same normalised state, the same pixels. The dataset is recorded at 20 Hz
  while its embodiment's YAML says 10 Hz, so a policy that rendered the YAML's default rate
  (the divergence of issue 22) fails here.
* ``Policy.sample`` normalises the state with the dataset's stats: z-score and quantile values
  worked by hand from docs/design.md, "The unified action space", not by calling the normaliser under test.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from unified_vla.action_space import ChannelStats
from unified_vla.data.collate import collate_samples
from unified_vla.data.fake import fake_episodes, write_fake_dataset
from unified_vla.data.loader import open_mixture_for_preset
from unified_vla.data.stats import DatasetStats
from unified_vla.models.modeling import build_model
from unified_vla.policy import Policy
from unified_vla.presets import get_preset
from unified_vla.training.batches import batch_converter

BODY = "sim_arm"  # cameras [third_person, cam_wrist]: a sorted Dict hands them the other way round
LENGTHS = [6, 5]
RECORDED_FPS = 20  # the embodiment's YAML says 10 Hz
SEED = 3
# The sentence the data pipeline renders for these frames, written out (docs/design.md, "The prompt and the token stream")
RECORDED_PROMPT = ("The robot is sim_arm with single arm. The control frequency is 20 Hz. Please predict the "
                   "next {steps} control actions to execute the following task: {task}.")  # steps: the label's


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    """Two datasets of the same frames: images at the presets' 64 px, and at 48 px (resized on the way in)."""
    root = tmp_path_factory.mktemp("parity")
    for size in (64, 48):
        write_fake_dataset(root / f"arm{size}", BODY, LENGTHS, image_size=size, seed=SEED, fps=RECORDED_FPS)
        (root / f"mix{size}.yaml").write_text(
            f"name: mix{size}\ndatasets:\n  - {{path: arm{size}, weight: 1, stages: [sft]}}\n")
    return root


def recorded_frame(size: int, episode: int, frame: int) -> dict:
    """The observation an env would hand the policy at that frame: regenerated from the fake writer's seed."""
    data = list(fake_episodes(BODY, LENGTHS, image_size=size, seed=SEED))[episode]
    images = {view: data["images"][view][frame] for view in sorted(data["images"])}  # gymnasium Dict order
    assert list(images) == ["cam_wrist", "third_person"]
    return {"embodiment": BODY, "dataset": f"arm{size}", "instruction": data["task"],
            "images": images, "state": data["state"][frame]}


@torch.no_grad()
@pytest.mark.parametrize("name", ["qwen-vla-tiny", "pi0-tiny"])
@pytest.mark.parametrize("size", [64, 48])
def test_policy_inputs_of_a_recorded_frame_equal_the_training_inputs(recorded, name, size):
    preset = get_preset(name)
    torch.manual_seed(0)
    model = build_model(preset)
    opened = open_mixture_for_preset(recorded / f"mix{size}.yaml", preset, data_root=recorded)
    source = opened.sources[0]
    stored = json.loads(json.dumps(opened.stats_dict()))  # what a checkpoint's lineage.json holds
    policy = Policy.from_stats(model, {n: DatasetStats.from_dict(d) for n, d in stored.items()})

    episode, frame = 1, 2
    row = LENGTHS[0] + frame
    sample = source.sample(row)
    obs = recorded_frame(size, episode, frame)
    assert sample["task"] == obs["instruction"]
    prompt = RECORDED_PROMPT.format(task=obs["instruction"], steps=16 if name.startswith("qwen") else 50)
    assert sample["prompt"] == prompt
    assert policy.sample(obs).prompt == prompt
    assert [view for view, _ in policy.sample(obs).images] == [view for view, _ in sample["images"]] \
        == ["third_person", "cam_wrist"]

    train = batch_converter(model.processor(), seed=0)(collate_samples([sample]))
    infer, _ = policy.model_batch([obs])
    for key in ("input_ids", "attention_mask", "mm_token_type_ids", "num_views"):
        assert torch.equal(train[key], infer[key]), key
    # the action mask: the same 4 channels; inference asks for the whole 16-step chunk, the label
    # near an episode's end has fewer valid steps (here 5 - 2 = 3)
    # (pi0, openpi's "mean" loss: every cell is fed in training and at inference alike)
    if preset.loss.reduction == "mean":
        assert train["action_mask"].all() and infer["action_mask"].all()
    else:
        whole = torch.zeros_like(infer["action_mask"])
        whole[0, :16, :4] = True
        assert torch.equal(infer["action_mask"], whole)
        assert torch.equal(train["action_mask"], whole & (torch.arange(whole.shape[1]) < 3)[None, :, None])
    if "image_grid_thw" in train:
        assert torch.equal(train["image_grid_thw"], infer["image_grid_thw"])
    # Same size: the same pixels. Resized: the data pipeline rounds its resized image to uint8 and the
    # processor keeps floats, so they differ by at most one grey level (2/255 after the mean = std = 0.5 scaling).
    tolerance = 0.0 if size == preset.backbone.image_size else 2.0 / 255 + 1e-6
    assert train["pixel_values"].shape == infer["pixel_values"].shape
    assert (train["pixel_values"] - infer["pixel_values"]).abs().max() <= tolerance
    if preset.action.use_state:
        assert torch.equal(train["state_mask"], infer["state_mask"]) and int(infer["state_mask"].sum()) == 4
        torch.testing.assert_close(infer["state"], train["state"], rtol=0, atol=1e-6)
        assert infer["state"][0, :4].abs().max() > 0.1  # normalised values, not all zero
    # the stats that un-normalise the chunk are that dataset's, never another's
    assert policy.action_stats.keys() == {f"arm{size}"} and policy.fps == {f"arm{size}": RECORDED_FPS}


def test_a_dataset_without_a_recorded_rate_gets_the_embodiments_default(recorded):
    """Stats written before the fps field (or a hand-built Policy): the YAML's 10 Hz, as before."""
    model = build_model(get_preset("qwen-vla-tiny"))
    stats = ChannelStats.from_array(np.arange(12.0).reshape(3, 4))
    obs = recorded_frame(64, 0, 0)
    prompt = Policy(model, {"arm64": stats}).sample(obs).prompt
    assert prompt == RECORDED_PROMPT.format(task=obs["instruction"], steps=16).replace("20 Hz", "10 Hz")
    assert Policy(model, {"arm64": stats}, fps={"arm64": 20}).sample(obs).prompt == \
        RECORDED_PROMPT.format(task=obs["instruction"], steps=16)
    old = {"format": "uvla-dataset-stats-v1", "dataset": "arm64", "embodiment": BODY, "frames": 3, "episodes": 1,
           "action": stats.to_dict(), "state": None}  # a record from before the fps field
    assert DatasetStats.from_dict(old).fps is None


def _stats(**values) -> ChannelStats:
    arrays = {k: np.asarray(values.get(k, [0.0, 0.0, 0.0]), dtype=np.float64) for k in ("mean", "std", "q01", "q99")}
    return ChannelStats(min=arrays["q01"] - 1, max=arrays["q99"] + 1, count=100, **arrays)


@pytest.mark.parametrize("name, stats, state, expected", [
    # z-score (pi0): (s - mean) / std = ((3 - 1) / 2, (2 + 2) / 4, (1 - 0.5) / 0.25)
    ("pi0-tiny", _stats(mean=[1.0, -2.0, 0.5], std=[2.0, 4.0, 0.25]), [3.0, 2.0, 1.0], [1.0, 1.0, 2.0]),
    # quantile: 2 (s - q01) / (q99 - q01) - 1, clipped: 2 * 1/4 - 1, 2 * 1.5/2 - 1, 2 * 15/10 - 1 = 2 -> 1
    ("qwen-vla-tiny", _stats(q01=[0.0, -1.0, 10.0], q99=[4.0, 1.0, 20.0]), [1.0, 0.5, 25.0], [-0.5, 0.5, 1.0]),
])
def test_policy_normalises_the_state_with_the_datasets_stats(name, stats, state, expected):
    overrides = None if name == "pi0-tiny" else {"action.use_state": True}
    model = build_model(get_preset(name, overrides))
    policy = Policy(model, {"nav": stats}, {"nav": stats})
    obs = {"embodiment": "sim_base", "dataset": "nav", "instruction": "go to the red door", "state": state}
    sample = policy.sample(obs)
    np.testing.assert_allclose(sample.state[:3], expected, rtol=0, atol=1e-12)
    assert not sample.state[3:].any() and sample.state_mask.tolist() == [True] * 3 + [False] * 29
    batch, _ = policy.model_batch([obs])
    np.testing.assert_allclose(batch["state"][0, :3].numpy(), expected, rtol=0, atol=1e-6)
    # the observation's dataset picks the stats: another dataset's (identity here) give other numbers
    identity = _stats(mean=[0.0] * 3, std=[1.0] * 3, q01=[-100.0] * 3, q99=[100.0] * 3)
    both = Policy(model, {"nav": stats, "other": identity}, {"nav": stats, "other": identity})
    scale = 1.0 if name == "pi0-tiny" else 100.0  # z-score (s - 0) / 1; quantile 2 (s + 100) / 200 - 1 = s / 100
    np.testing.assert_allclose(both.sample({**obs, "dataset": "other"}).state[:3], np.asarray(state) / scale, atol=1e-12)
