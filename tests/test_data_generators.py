"""The synthetic human-hands generator (32 channels, PCA basis saved) and the VL scene generator."""

from __future__ import annotations

import json
import re

import numpy as np
import pytest

from unified_vla.data import human_hands as hh
from unified_vla.data import vl_data as vl


def test_eigengrasp_pca_captures_the_synergies():
    rng = np.random.default_rng(0)
    corpus = hh.finger_pose_corpus(4000, rng)
    assert corpus.shape == (4000, 45)
    basis = hh.fit_eigengrasps(corpus)
    assert basis.components.shape == (10, 45)
    np.testing.assert_allclose(basis.components @ basis.components.T, np.eye(10), atol=1e-10)
    assert basis.explained_variance_ratio.sum() > 0.95  # 6 synergies + small noise
    held_out = hh.finger_pose_corpus(500, rng)
    residual = held_out - basis.decode(basis.encode(held_out))
    assert np.sqrt((residual**2).mean()) < 1.5 * hh.FINGER_NOISE  # only the isotropic noise is lost


def test_relative_wrist_is_se3_relative_to_the_first_frame():
    r0 = np.array([0.0, 0.0, np.pi / 2])  # frame 0 rotated 90 degrees about z
    positions = np.array([[1.0, 2.0, 0.0], [1.0, 3.0, 0.0]])  # then moves +1 along world y
    rotvecs = np.array([r0, r0 + np.array([0.0, 0.0, 0.3])])
    rel = hh.relative_wrist(positions, rotvecs)
    np.testing.assert_allclose(rel[0], np.zeros(6), atol=1e-12)
    np.testing.assert_allclose(rel[1, :3], [1.0, 0.0, 0.0], atol=1e-12)  # world +y is the wrist's own +x
    np.testing.assert_allclose(rel[1, 3:], [0.0, 0.0, 0.3], atol=1e-12)
    vec = np.array([0.3, -0.2, 0.5])
    np.testing.assert_allclose(hh.axis_angle_from_rotation(hh.rotation_from_axis_angle(vec)), vec, atol=1e-12)


@pytest.fixture(scope="module")
def hands_root(tmp_path_factory):
    return hh.generate_human_hands_dataset(tmp_path_factory.mktemp("hands") / "hands", episodes=3, frames=(5, 8),
                                           image_size=16, corpus_size=600, seed=2)


def test_human_hands_dataset_is_labelled_and_carries_its_basis(hands_root):
    info = json.loads((hands_root / "meta" / "info.json").read_text())
    assert info["uvla_embodiment"] == "human_hands" and info["uvla_synthetic"] is True
    assert info["features"]["action"]["shape"] == [32]
    basis = hh.EigengraspBasis.load(hands_root / info["uvla_eigengrasp_basis"])
    assert basis.components.shape == (10, 45) and basis.mean.shape == (45,)


def test_human_hands_flow_to_32_active_channels(hands_root):
    from unified_vla.data.dataset import LeRobotSource

    source = LeRobotSource(hands_root, image_size=16)
    sample = source.sample(0)
    assert sample["action_mask"].any(axis=0).sum() == 32
    assert sample["state_mask"].sum() == 0  # the human body declares no proprio
    native = source.action_normalizer.unnormalize(sample["actions"][:1])  # frame 0
    np.testing.assert_allclose(native[0, 0:6], 0.0, atol=1e-5)  # left wrist relative to itself
    np.testing.assert_allclose(native[0, 16:22], 0.0, atol=1e-5)  # right wrist too
    assert [v for v, _ in sample["images"]] == ["ego"]
    assert sample["prompt"].startswith("The robot is human with dual arms.")


def test_vl_answers_match_the_rendered_scene():
    rng = np.random.default_rng(5)
    for _ in range(50):
        objects = vl.random_scene(rng)
        image = vl.render_scene(objects, 48)
        for obj in objects:  # the centre pixel of each cell shows the object's colour
            cy, cx = int((obj["row"] + 0.5) * 16), int((obj["column"] + 0.5) * 16)
            assert tuple(image[cy, cx]) == vl.COLOURS[obj["colour"]]
        question, answer = vl.make_question(objects, "count", rng)
        colour = question.split()[2]
        assert answer == vl.NUMBER_WORDS[sum(o["colour"] == colour for o in objects)]
        question, answer = vl.make_question(objects, "colour", rng)
        assert answer in vl.COLOURS
        matching = [o for o in objects if o["colour"] == answer and question ==
                    f"What colour is the {o['shape']} {vl.cell_name(o['row'], o['column'])}?"]
        assert matching


def test_vl_caption_describes_the_move_between_the_two_images():
    rng = np.random.default_rng(8)
    for _ in range(30):
        sample = vl.make_sample("caption", rng, 48)
        before, after = sample["images"]
        changed = np.argwhere((before != after).any(axis=2))  # [n, 2] pixels that differ
        cells = {(int(y) // 16, int(x) // 16) for y, x in changed}
        assert len(cells) == 2  # one object left one cell and appeared in another
        colour, shape, source_at, target_at = re.fullmatch(r"it moved the (\w+) (\w+) from (.+) to (.+)", sample["answer"]).groups()
        src = next(c for c in cells if tuple(before[c[0] * 16 + 8, c[1] * 16 + 8]) == vl.COLOURS[colour])
        dst = next(c for c in cells if c != src)
        assert source_at == vl.cell_name(*src).split(" ", 1)[1] and target_at == vl.cell_name(*dst).split(" ", 1)[1]
        assert tuple(after[dst[0] * 16 + 8, dst[1] * 16 + 8]) == vl.COLOURS[colour] and shape in vl.SHAPES


def test_vl_dataset_round_trip(tmp_path):
    root = vl.generate_vl_dataset(tmp_path / "vl", samples=12, image_size=24, seed=1)
    source = vl.VLSource(root, horizon=16, action_dim=32)
    assert len(source) == 12
    kinds = [source.table[i]["kind"] for i in range(12)]
    caption = source.sample(kinds.index("caption"))
    assert [v for v, _ in caption["images"]] == ["third_person", "third_person"]
    assert set(kinds) == set(vl.VL_KINDS)
    sample = source.sample(3, draw=9)
    assert sample["loss"] == "vl" and sample["vl_question"].endswith("?") and sample["vl_answer"]
    assert not sample["action_mask"].any() and sample["actions"].shape == (16, 32) and sample["draw"] == 9
    view, image = sample["images"][0]
    assert view == "third_person" and image.shape == (24, 24, 3) and image.dtype == np.uint8
    info = json.loads((root / vl.VL_INFO_FILE).read_text())
    assert info["synthetic"] is True and info["samples"] == 12
