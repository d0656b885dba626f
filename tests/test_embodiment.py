"""Embodiment prompts: every shipped YAML validates, renders the template exactly, bad files fail clearly."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from unified_vla.action_space import DEFAULT_ACTION_DIM
from unified_vla.embodiment import (
    CAMERA_VIEWS,
    SHIPPED_PROMPTS_DIR,
    camera_tag,
    list_embodiments,
    load_embodiment,
    load_embodiment_file,
)
from unified_vla.errors import ConfigError

SHIPPED = sorted(SHIPPED_PROMPTS_DIR.glob("*.yaml"))
REQUIRED = {"widowx", "franka", "aloha", "mobile_aloha", "humanoid_upper", "ground_robot", "car", "human_hands"}


def test_the_required_embodiments_ship():
    assert REQUIRED <= {p.stem for p in SHIPPED}


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.stem)
def test_every_shipped_yaml_validates(path):
    body = load_embodiment_file(path)
    assert body.name == path.stem
    assert 0 < body.num_action_channels <= DEFAULT_ACTION_DIM
    assert set(body.cameras) <= set(CAMERA_VIEWS)
    sentence = body.render_prompt("do the task")
    assert sentence.startswith(f"The robot is {body.robot_tag} ")
    assert sentence.endswith("to execute the following task: do the task.")


def test_widowx_renders_the_paper_example_exactly():
    assert load_embodiment("widowx").render_prompt("put the spoon on the towel") == (
        "The robot is widowx with single arm. The control frequency is 5 Hz. Please predict the next 16 "
        "control actions to execute the following task: put the spoon on the towel."
    )


def test_dual_arms_waist_and_base_render_in_template_order():
    assert "with dual arms, waist, and mobile base. " in load_embodiment("humanoid_upper").render_prompt("wave")
    assert "with dual arms, and mobile base. The control frequency is 50 Hz." in load_embodiment("mobile_aloha").render_prompt("x")
    assert "with dual arms. " in load_embodiment("aloha").render_prompt("x")


def test_navigation_prompt_states_convention_and_horizon():
    body = load_embodiment("ground_robot")
    sentence = body.render_prompt("go to the red door")
    assert body.navigation is not None and body.navigation.waypoint_convention in sentence
    assert "predict the next 8 waypoints, a horizon of 4 s" in sentence
    assert " arm" not in sentence


NAV_PROMPT = (
    "The robot is sim_base navigating on the ground with a mobile base. The waypoints are (dx, dy, dtheta) "
    "relative to the current pose in the robot's ground frame, x forward, y left, in metres and radians. "
    "The control frequency is 4 Hz. Please predict the next 8 waypoints, a horizon of 2 s, to execute the "
    "following task: go to the red door."
)
DUAL_PROMPT = (
    "The robot is sim_dual_arm with dual arms. The control frequency is 10 Hz. Please predict the next 16 "
    "control actions to execute the following task: lift the blue bar."
)
VIEW = "<|vision_start|>" + "<|image_pad|>" * 16 + "<|vision_end|>"  # 16 visual tokens per tiny view


def test_navigation_and_dual_arm_prompts_are_these_literal_sentences():
    assert load_embodiment("sim_base").render_prompt("go to the red door.") == NAV_PROMPT
    assert load_embodiment("sim_dual_arm").render_prompt("lift the blue bar") == DUAL_PROMPT


def test_pi0s_openpi_stream_is_this_literal_string():
    """openpi's PaliGemma prefix: the views' image tokens, untagged, then BOS + the raw task + newline."""
    import numpy as np

    from unified_vla.models.processing import VLAProcessor, VLASample
    from unified_vla.models.tokenizer import BOS_TOKEN, load_tokenizer
    from unified_vla.presets import get_preset

    processor = VLAProcessor(get_preset("pi0-tiny"), load_tokenizer())
    image = np.zeros((64, 64, 3), np.uint8)
    dual = load_embodiment("sim_dual_arm")
    cameras = ["ego", "cam_left_wrist", "cam_right_wrist"]
    text = processor.prompt_text(VLASample(dual, "lift the blue_bar.", [(v, image) for v in cameras]), dual)
    assert text == "<|image_pad|>" * (3 * 16) + BOS_TOKEN + "lift the blue bar.\n"


@pytest.mark.parametrize("name, prompt_first", [("qwen-vla-tiny", True), ("pi0-tiny-qwen-stream", False)])
def test_navigation_and_dual_arm_token_streams_are_these_literal_strings(name, prompt_first):
    """The processor's text for each body: the prompt, then (Qwen) or before (PaliGemma) each tagged view."""
    import numpy as np

    from unified_vla.models.processing import VLAProcessor, VLASample
    from unified_vla.models.tokenizer import load_tokenizer
    from unified_vla.presets import get_preset

    processor = VLAProcessor(get_preset(name), load_tokenizer())
    image = np.zeros((64, 64, 3), np.uint8)
    nav = load_embodiment("sim_base")
    views = "<|tag_start|>ego<|tag_end|>" + VIEW
    text = processor.prompt_text(VLASample(nav, "go to the red door", [("ego", image)]), nav)
    assert text == (NAV_PROMPT + views if prompt_first else views + NAV_PROMPT)
    dual = load_embodiment("sim_dual_arm")
    cameras = ["ego", "cam_left_wrist", "cam_right_wrist"]
    views = "".join(f"<|tag_start|>{view}<|tag_end|>{VIEW}" for view in cameras)
    text = processor.prompt_text(VLASample(dual, "lift the blue bar", [(v, image) for v in cameras]), dual)
    assert text == (DUAL_PROMPT + views if prompt_first else views + DUAL_PROMPT)
    # and the ids the model gets decode back to that string: 3 view tags, 3 x 16 image placeholders
    ids = processor([VLASample(dual, "lift the blue bar", [(v, image) for v in cameras])])["input_ids"][0]
    assert processor.tokenizer.decode(ids) == text
    assert int((ids == processor.image_token_id).sum()) == 3 * 16
    assert int((ids == processor.tokenizer.convert_tokens_to_ids("<|tag_start|>")).sum()) == 3


def test_overrides_and_instruction_normalisation():
    body = load_embodiment("widowx")
    sentence = body.render_prompt("  Put the spoon\n on the towel.  ", fps=12.5, chunk_size=8)
    assert "The control frequency is 12.5 Hz. Please predict the next 8 control actions" in sentence
    assert sentence.endswith("task: Put the spoon on the towel.")
    with pytest.raises(ConfigError) as err:
        body.render_prompt("   ")
    assert err.value.field == "instruction"
    with pytest.raises(ConfigError) as err:
        body.render_prompt("x", fps=0)
    assert err.value.field == "fps"


def test_human_hands_has_32_channels_of_wrist_and_eigengrasp():
    body = load_embodiment("human_hands")
    families = [c.family for c in body.action_channels]
    assert body.num_action_channels == 32
    assert families == (["wrist_se3"] * 6 + ["eigengrasp"] * 10) * 2


def test_camera_tags():
    assert camera_tag("ego") == "<|tag_start|>ego<|tag_end|><image>"
    aloha = load_embodiment("aloha")
    assert aloha.render_camera_tags() == "".join(camera_tag(v) for v in ("ego", "cam_left_wrist", "cam_right_wrist"))
    with pytest.raises(ConfigError) as err:
        aloha.render_camera_tags(["cam_wrist"])
    assert err.value.value == "cam_wrist"


def test_a_prompt_names_its_views_freely_and_they_are_text_in_the_token_stream(tmp_path):
    """A view outside the conventional names is accepted and spelled out between the tag markers,
    so the shipped byte-level tokenizer encodes it (no unknown token)."""
    from unified_vla.models.tokenizer import load_tokenizer

    path = _write(tmp_path, _breaks(lambda d: d.update(cameras=["front", "gripper"])))
    body = load_embodiment_file(path)
    assert body.cameras == ("front", "gripper")
    tags = body.render_camera_tags()
    assert tags == "<|tag_start|>front<|tag_end|><image><|tag_start|>gripper<|tag_end|><image>"
    tokenizer = load_tokenizer()
    ids = tokenizer(tags, add_special_tokens=False)["input_ids"]
    assert tokenizer.unk_token_id not in ids
    assert tokenizer.decode(ids) == tags


def test_unknown_name_suggests_close_names():
    with pytest.raises(ConfigError) as err:
        load_embodiment("widowz")
    assert "widowx" in err.value.suggestions and "widowz" in str(err.value)


# ---- malformed files: each names file, field and value -------------------------------------


def _write(tmp_path: Path, data: dict, name: str = "bad_robot") -> Path:
    path = tmp_path / f"{name}.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def _widowx_data(name: str = "bad_robot") -> dict:
    data = yaml.safe_load((SHIPPED_PROMPTS_DIR / "widowx.yaml").read_text())
    data["name"] = name
    return data


def _breaks(mutate) -> dict:
    data = _widowx_data()
    mutate(data)
    return data


MALFORMED = {
    "missing field": (lambda d: d.pop("robot_tag"), "robot_tag", "<missing>"),
    "wrong type (string fps)": (lambda d: d.update(control_frequency_hz="fast"), "control_frequency_hz", "fast"),
    "wrong type (string bool)": (lambda d: d.update(waist="yes"), "waist", "yes"),
    "wrong type (float chunk)": (lambda d: d.update(chunk_size=16.5), "chunk_size", 16.5),
    "unknown family": (lambda d: d["action_channels"][3].update(family="rotation"), "action_channels[3].family", "rotation"),
    "unit not of family": (lambda d: d["action_channels"][0].update(unit="rad"), "action_channels[0].unit", "rad"),
    "channel count over K": (
        lambda d: d.update(action_channels=[{"name": f"j{i}", "unit": "rad", "family": "joint_position"} for i in range(33)]),
        "action_channels", "33 channels",
    ),
    "duplicate channel": (lambda d: d["action_channels"][1].update(name="dx"), "action_channels", ["dx"]),
    "camera name not lowercase text": (lambda d: d.update(cameras=["ego", "Top View"]), "cameras[1]", "Top View"),
    "camera name with a tag marker": (lambda d: d.update(cameras=["ego<|tag_end|>"]), "cameras[0]", "ego<|tag_end|>"),
    "camera listed twice": (lambda d: d.update(cameras=["front", "front"]), "cameras", ["front", "front"]),
    "inverted channel range": (lambda d: d["action_channels"][0].update(range=[1.0, -1.0]), "action_channels[0].range", [1.0, -1.0]),
    "unknown field": (lambda d: d.update(colour="red"), "colour", "red"),
    "arms of a navigation robot": (lambda d: d.update(kind="navigation", navigation={"waypoint_convention": "dx dy dtheta in metres"}), "arms", "single"),
    "navigation without convention": (lambda d: d.update(kind="navigation", arms="none"), "navigation", None),
    "name differs from file": (lambda d: d.update(name="other_robot"), "name", "other_robot"),
    "negative fps": (lambda d: d.update(control_frequency_hz=-5), "control_frequency_hz", -5),
}


@pytest.mark.parametrize("case", list(MALFORMED), ids=list(MALFORMED))
def test_malformed_yaml_names_file_field_and_value(tmp_path, case):
    mutate, field, value = MALFORMED[case]
    path = _write(tmp_path, _breaks(mutate))
    with pytest.raises(ConfigError) as err:
        load_embodiment_file(path)
    assert err.value.source == str(path)
    assert err.value.field == field
    assert err.value.value == value
    message = str(err.value)
    assert str(path) in message and field in message


def test_not_yaml_and_not_a_mapping(tmp_path):
    broken = tmp_path / "broken.yaml"
    broken.write_text("name: [unclosed\n")
    with pytest.raises(ConfigError, match="not valid YAML"):
        load_embodiment_file(broken)
    listing = tmp_path / "listing.yaml"
    listing.write_text("- a\n- b\n")
    with pytest.raises(ConfigError, match="mapping"):
        load_embodiment_file(listing)
    with pytest.raises(ConfigError, match="cannot read"):
        load_embodiment_file(tmp_path / "absent.yaml")


def test_user_prompt_folder_is_searched_first(tmp_path, monkeypatch):
    data = _widowx_data("widowx")
    data["robot_tag"] = "my_widowx"
    (tmp_path / "widowx.yaml").write_text(yaml.safe_dump(data))
    monkeypatch.setenv("UVLA_PROMPTS_PATH", str(tmp_path))
    assert load_embodiment("widowx").robot_tag == "my_widowx"
    assert {b.name for b in list_embodiments()} >= REQUIRED
