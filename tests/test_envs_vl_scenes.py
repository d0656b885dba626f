"""VL questions about the navigation env's own ego views: answers agree with the geometry."""

from __future__ import annotations

import json

import numpy as np
import pytest

from unified_vla.data import vl_data
from unified_vla.envs import vl_scenes
from unified_vla.envs.mobile_nav import INSTRUCTIONS
from unified_vla.errors import ConfigError

ROOM = [  # a robot at the origin facing +x: the red door ahead-left, the blue crate right, the green pillar behind
    {"colour": "red", "kind": "door", "xy": np.array([2.0, 0.5])},
    {"colour": "blue", "kind": "crate", "xy": np.array([2.0, -1.0])},
    {"colour": "green", "kind": "pillar", "xy": np.array([-2.0, 0.0])},
]


def test_bearings_are_in_the_robot_frame():
    bearings = vl_scenes.landmark_bearings(np.array([0.0, 0.0, 0.0]), ROOM)
    np.testing.assert_allclose(bearings, [np.arctan2(0.5, 2.0), np.arctan2(-1.0, 2.0), np.pi], atol=1e-9)
    turned = vl_scenes.landmark_bearings(np.array([0.0, 0.0, np.pi / 2]), ROOM)  # now facing +y
    np.testing.assert_allclose(turned[0], np.arctan2(-2.0, 0.5), atol=1e-9)


@pytest.mark.parametrize("bearing, word", [(0.3, "to the left"), (-0.3, "to the right"), (0.05, "straight ahead"),
                                           (-0.09, "straight ahead")])
def test_bearing_words(bearing, word):
    assert vl_scenes.bearing_word(bearing) == word


def test_questions_answer_what_the_geometry_says():
    rng = np.random.default_rng(0)
    bearings = vl_scenes.landmark_bearings(np.zeros(3), ROOM)
    seen = {}
    for _ in range(60):
        for kind in vl_scenes.NAV_VL_KINDS:
            question, answer = vl_scenes.nav_question(ROOM, bearings, kind, lambda pair: True, rng,
                                                      INSTRUCTIONS.train_templates)
            seen[question] = answer
    assert seen["Where is the red door?"] == "to the left"
    assert seen["Where is the blue crate?"] == "to the right"
    assert "Where is the green pillar?" not in seen  # behind the robot: never asked
    assert seen["What colour is the leftmost landmark?"] == "red"
    assert seen["What colour is the rightmost landmark?"] == "blue"
    referring = {q: a for q, a in seen.items() if q.startswith("Which landmark")}
    assert referring and all(a in ("the red door, the left one", "the blue crate, the right one") for a in referring.values())
    assert any("red door" in q for q in referring) and any("blue crate" in q for q in referring)


def test_pairs_the_train_split_may_not_name_are_never_asked():
    rng = np.random.default_rng(1)
    bearings = vl_scenes.landmark_bearings(np.zeros(3), ROOM)
    only_blue = lambda pair: pair == ("blue", "crate")  # noqa: E731
    for _ in range(30):
        question, _ = vl_scenes.nav_question(ROOM, bearings, "position", only_blue, rng, INSTRUCTIONS.train_templates)
        assert question == "Where is the blue crate?"
    assert vl_scenes.nav_question(ROOM, bearings, "referring", lambda pair: False, rng, INSTRUCTIONS.train_templates) is None
    with pytest.raises(ConfigError, match="kind"):
        vl_scenes.nav_question(ROOM, bearings, "count", lambda pair: True, rng, INSTRUCTIONS.train_templates)


def test_mobile_nav_samples_are_real_ego_views_about_train_pairs():
    samples = list(vl_scenes.mobile_nav_samples(9, image_size=64, seed=3))
    assert [s["kind"] for s in samples] == list(vl_scenes.NAV_VL_KINDS) * 3
    heldout_words = {f"{c} {k}" for c, k in INSTRUCTIONS.heldout_pairs}
    for sample in samples:
        (image,) = sample["images"]
        assert sample["views"] == ["ego"] and image.shape == (64, 64, 3) and image.dtype == np.uint8
        assert image.std() > 10  # a rendered room, not a blank frame
        assert not any(words in sample["question"] for words in heldout_words)
    again = list(vl_scenes.mobile_nav_samples(9, image_size=64, seed=3))
    assert [s["question"] for s in again] == [s["question"] for s in samples]
    np.testing.assert_array_equal(again[4]["images"][0], samples[4]["images"][0])


def test_generate_mobile_nav_vl_dataset_round_trip(tmp_path):
    root = vl_data.generate_vl_dataset(tmp_path / "vl_nav", samples=6, image_size=64, seed=0, scenes="mobile_nav")
    source = vl_data.VLSource(root, horizon=16, action_dim=32)
    sample = source.sample(2)
    assert len(source) == 6 and sample["loss"] == "vl" and sample["images"][0][0] == "ego"
    assert json.loads((root / vl_data.VL_INFO_FILE).read_text())["scenes"] == "mobile_nav"
    with pytest.raises(ConfigError, match="scenes"):
        vl_data.generate_vl_dataset(tmp_path / "bad", samples=2, scenes="kitchen")


# ---- single-arm tabletop -------------------------------------------------------------------------


@pytest.mark.parametrize("offset, word", [((0.05, 0.01, 0), "to the right"), ((-0.05, 0.03, 0), "to the left"),
                                          ((0.01, 0.06, 0), "further away"), ((0.0, -0.04, 0.1), "closer"),
                                          ((0.01, -0.01, -0.08), "right there")])
def test_direction_words_follow_the_third_person_camera(offset, word):
    assert vl_scenes.direction_word(np.array(offset)) == word


def test_grid_words():
    assert vl_scenes._grid_word(np.array([-0.13, 0.13])) == "at the far left"
    assert vl_scenes._grid_word(np.array([0.0, 0.0])) == "in the middle"
    assert vl_scenes._grid_word(np.array([0.12, -0.1])) == "at the near right"


def test_tabletop_answers_track_the_scene_and_the_grasp():
    from unified_vla.envs.experts import TabletopExpert
    from unified_vla.envs.tabletop import TabletopPickPlaceEnv

    env = TabletopPickPlaceEnv(resolution=64)
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    colour = env.colours["cube_a"]
    for _ in range(20):
        question, answer = vl_scenes.tabletop_question(env, "reach", rng)
        if question == f"Which way is the {colour} cube from the gripper?":
            assert answer == vl_scenes.direction_word(env.cube_position("cube_a") - env.hand_position())
    holding = f"Is the gripper holding the {colour} cube?"
    answers = {vl_scenes.tabletop_question(env, "holding", rng) for _ in range(20)}
    assert (holding, "no") in answers
    expert = TabletopExpert(env)
    for _ in range(60):  # until the cube is carried above the table
        env.step(expert.act()[0])
        if env.cube_position("cube_a")[2] > 0.06:
            break
    answers = {vl_scenes.tabletop_question(env, "holding", rng) for _ in range(20)}
    assert (holding, "yes") in answers
    env.close()


def test_tabletop_samples_show_both_views_and_no_heldout_pair():
    from unified_vla.envs.tabletop import INSTRUCTIONS as TABLETOP

    samples = list(vl_scenes.tabletop_samples(16, image_size=64, seed=2))
    assert [s["kind"] for s in samples] == list(vl_scenes.TABLETOP_VL_KINDS) * 4
    for sample in samples:
        assert sample["views"] == list(vl_scenes.TABLETOP_VIEWS)
        assert all(image.shape == (64, 64, 3) and image.std() > 5 for image in sample["images"])
        if sample["kind"] == "place":
            for cube, pad in TABLETOP.heldout_pairs:
                assert f"the {pad} square from the {cube} cube" not in sample["question"]
