"""Mixed-embodiment batches: collation, masks, prompts decoded back; workers and resume are exact."""

from __future__ import annotations

import dataclasses
import json
import textwrap

import numpy as np
import pytest
import torch

from unified_vla.data.collate import collate_samples
from unified_vla.embodiment import load_embodiment
from unified_vla.errors import ConfigError

BODIES = {"franka": [4, 9], "aloha": [6, 5], "ground_robot": [10, 3]}  # single arm, dual arms, navigation


@pytest.fixture(scope="module")
def mixture_path(tmp_path_factory):
    from unified_vla.data.fake import write_fake_dataset
    from unified_vla.data.human_hands import generate_human_hands_dataset
    from unified_vla.data.vl_data import generate_vl_dataset

    root = tmp_path_factory.mktemp("mix")
    for body, lengths in BODIES.items():
        write_fake_dataset(root / body, body, lengths, image_size=16, seed=len(body))
    generate_human_hands_dataset(root / "hands", episodes=2, frames=(6, 9), image_size=16, corpus_size=400)
    generate_vl_dataset(root / "vl", samples=24, image_size=16)
    path = root / "mixed.yaml"
    path.write_text(textwrap.dedent("""\
        name: mixed
        groups: {manipulation: 0.5, navigation: 0.2, human: 0.2, vision_language: 0.1}
        datasets:
          - {path: franka, weight: n^alpha, group: manipulation, stages: [cpt, t2a]}
          - {path: aloha, weight: n^alpha, group: manipulation, stages: [cpt, t2a]}
          - {path: ground_robot, name: nav, weight: 1, group: navigation, stages: [cpt, t2a]}
          - {path: hands, embodiment: human_hands, weight: 1, group: human, stages: [cpt]}
          - {path: vl, weight: 1, loss: vl, group: vision_language, stages: [cpt]}
        """))
    return path


@pytest.fixture(scope="module")
def opened(mixture_path):
    from unified_vla.data.loader import open_mixture

    return open_mixture(mixture_path, data_root=mixture_path.parent, horizon=16, action_dim=32, image_size=16)


def one_of_each(opened):
    return [source.sample(1, draw) for draw, source in enumerate(opened.sources)]


def test_mixed_batch_collates_with_correct_masks_and_prompts(opened):
    batch = collate_samples(one_of_each(opened))
    assert batch["actions"].shape == (5, 16, 32) and batch["actions"].dtype == torch.float32
    assert batch["action_mask"].shape == (5, 16, 32) and batch["action_mask"].dtype == torch.bool
    assert batch["state"].shape == (5, 32) and batch["state_mask"].shape == (5, 32)
    assert batch["embodiment"] == ["franka", "aloha", "ground_robot", "human_hands", None]
    assert batch["is_vl"].tolist() == [False, False, False, False, True]
    for i, name in enumerate(batch["embodiment"]):
        channels = batch["action_mask"][i].any(dim=0)  # [K]
        steps = batch["action_mask"][i].any(dim=1)  # [H]
        if name is None:  # VL sample: nothing to predict
            assert not batch["action_mask"][i].any() and batch["vl_answer"][i] and batch["prompt"][i] == ""
            assert [v for v, _ in batch["images"][i]] == ["third_person"]
            continue
        body = load_embodiment(name)
        c = body.num_action_channels
        assert channels.tolist() == [k < c for k in range(32)]
        # frame 1 of episode 0: valid steps = min(chunk, H, frames left in the episode)
        source = opened.sources[i]
        frames_left = int(source.lerobot.meta.episodes[0]["length"]) - 1
        assert int(steps.sum()) == min(body.chunk_size, 16, frames_left)
        assert torch.all(batch["actions"][i][~batch["action_mask"][i]] == 0)
        assert int(batch["state_mask"][i].sum()) == body.num_state_channels
        # decode the prompt back: it is the embodiment sentence of this frame's task
        assert batch["prompt"][i] == body.render_prompt(batch["task"][i], fps=source.fps, chunk_size=min(body.chunk_size, 16))
        assert [v for v, _ in batch["images"][i]] == list(body.cameras)
        assert all(img.shape == (16, 16, 3) and img.dtype == np.uint8 for _, img in batch["images"][i])
    assert batch["action_mask"][3].any(dim=0).sum() == 32  # human hands fill all 32 channels


def test_collate_refuses_mixed_action_shapes(opened):
    samples = one_of_each(opened)[:2]
    samples[1] = {**samples[1], "actions": np.zeros((50, 32), np.float32)}
    with pytest.raises(ConfigError, match="same preset"):
        collate_samples(samples)


def test_stage_filter_and_text_only_mode(mixture_path):
    from unified_vla.data.loader import open_mixture

    t2a = open_mixture(mixture_path, stage="t2a", data_root=mixture_path.parent, with_images=False)
    assert [s.name for s in t2a.sources] == ["franka", "aloha", "nav"]
    np.testing.assert_allclose(t2a.shares.sum(), 1.0)
    np.testing.assert_allclose(t2a.shares[2] / t2a.shares[:2].sum(), 0.2 / 0.5)  # group ratio kept
    assert t2a.sources[0].sample(0)["images"] == []
    assert set(t2a.stats_dict()) == {"franka", "aloha", "nav"}


def test_open_errors_name_file_field_and_value(mixture_path, tmp_path):
    from unified_vla.data.loader import open_mixture

    with pytest.raises(ConfigError) as err:
        open_mixture(mixture_path, data_root=tmp_path)  # nothing there
    assert err.value.field == "datasets[0].path" and err.value.value == "franka"
    assert str(mixture_path) in str(err.value)
    wrong = mixture_path.parent / "wrong.yaml"
    wrong.write_text("name: wrong\ndatasets:\n  - {path: aloha, embodiment: franka, weight: 1, stages: [cpt]}\n")
    with pytest.raises(ConfigError) as err:
        open_mixture(wrong, data_root=mixture_path.parent)
    assert err.value.field == "datasets[0].embodiment" and err.value.value == "franka"
    assert str(wrong) in str(err.value)
    width = mixture_path.parent / "width.yaml"  # metadata silent, the mixture names a body of another width
    from unified_vla.data.fake import write_fake_dataset
    from unified_vla.data.writer import update_info

    update_info(write_fake_dataset(mixture_path.parent / "silent", "widowx", [3], image_size=8), {"uvla_embodiment": None})
    width.write_text("name: width\ndatasets:\n  - {path: silent, embodiment: franka, weight: 1, stages: [cpt]}\n")
    with pytest.raises(ConfigError, match="action channels but the dataset") as err:
        open_mixture(width, data_root=mixture_path.parent)
    assert err.value.field == "datasets[0].embodiment" and err.value.source == str(width)


def test_an_episode_frames_window_samples_only_that_phase_with_the_whole_datasets_stats(mixture_path, opened):
    from unified_vla.data.loader import open_mixture
    from unified_vla.policy import dataset_for_embodiment

    window = mixture_path.parent / "window.yaml"  # franka's episodes have 4 and 9 frames: rows 0-3, 4-12
    window.write_text("name: window\ndatasets:\n  - {path: franka, weight: 1, stages: [sft]}\n"
                      "  - {path: franka, name: franka_start, weight: 1, stages: [sft], episode_frames: [1, 3]}\n")
    full, start = open_mixture(window, data_root=mixture_path.parent, image_size=16).sources
    assert len(full) == 13 and len(start) == 4 and start.rows.tolist() == [1, 2, 5, 6]
    for i, row in enumerate(start.rows):
        a, b = start.sample(i), full.sample(int(row))
        assert np.array_equal(a["actions"], b["actions"]) and a["prompt"] == b["prompt"]
        assert all(np.array_equal(x[1], y[1]) for x, y in zip(a["images"], b["images"], strict=True))
    assert start.stats.action.to_dict() == full.stats.action.to_dict()  # one normalisation for both entries
    assert start.stats.state.to_dict() == full.stats.state.to_dict()
    both = {s.name: s.stats for s in (full, start)}  # what eval finds in such a checkpoint: either will do
    assert dataset_for_embodiment(both, "franka", None) == "franka"
    other = dataclasses.replace(opened.sources[1].stats, dataset="other", embodiment="franka")  # aloha's numbers
    with pytest.raises(ConfigError, match="name one with --dataset"):
        dataset_for_embodiment({"franka": full.stats, "other": other}, "franka", None)
    beyond = mixture_path.parent / "beyond.yaml"
    beyond.write_text("name: beyond\ndatasets:\n  - {path: franka, weight: 1, stages: [sft], episode_frames: [9, 12]}\n")
    with pytest.raises(ConfigError, match="longest episode has 9 frames") as err:
        open_mixture(beyond, data_root=mixture_path.parent, image_size=16)
    assert err.value.field == "datasets[0].episode_frames" and err.value.source == str(beyond)


def batches(loader, n):
    return [b for _, b in zip(range(n), loader)]


def same_batches(a, b):
    for x, y in zip(a, b, strict=True):
        assert x["draw"].tolist() == y["draw"].tolist() and x["dataset"] == y["dataset"] and x["prompt"] == y["prompt"]
        for key in ("actions", "action_mask", "state", "state_mask"):
            assert torch.equal(x[key], y[key])
        for imgs_x, imgs_y in zip(x["images"], y["images"], strict=True):
            assert all(np.array_equal(p[1], q[1]) for p, q in zip(imgs_x, imgs_y, strict=True))


def test_workers_give_the_same_batches_and_resume_continues_exactly(opened):
    from unified_vla.data.loader import MixtureLoader

    reference = batches(MixtureLoader(opened, batch_size=4, num_workers=0, seed=1), 5)
    assert [b["draw"].tolist() for b in reference] == [list(range(4 * i, 4 * i + 4)) for i in range(5)]
    same_batches(batches(MixtureLoader(opened, batch_size=4, num_workers=2, seed=1), 5), reference)
    first = MixtureLoader(opened, batch_size=4, num_workers=2, seed=1)
    same_batches(batches(first, 2), reference[:2])  # workers prefetched further; state counts consumed only
    state = json.loads(json.dumps(first.state_dict()))  # a checkpoint stores it as JSON
    assert state["position"] == 8
    resumed = MixtureLoader(opened, batch_size=4, num_workers=0, seed=0)
    resumed.load_state_dict(state)
    same_batches(batches(resumed, 3), reference[2:])


@pytest.mark.parametrize("workers", [-1, 257, 10**9])
def test_a_direct_caller_gets_the_stage_configs_bound_on_workers(opened, workers):
    """The stage config refuses num_workers outside 0..256; a loader built by hand (a notebook, a bench) must too,
    naming the field, before any worker process is forked."""
    from unified_vla.data.loader import MAX_NUM_WORKERS, MixtureLoader
    from unified_vla.training.config import StageConfig

    with pytest.raises(ConfigError, match="num_workers"):
        MixtureLoader(opened, batch_size=4, num_workers=workers)
    assert StageConfig.model_fields["num_workers"].metadata[-1].le == MAX_NUM_WORKERS
    assert MixtureLoader(opened, batch_size=4, num_workers=MAX_NUM_WORKERS).num_workers == MAX_NUM_WORKERS
