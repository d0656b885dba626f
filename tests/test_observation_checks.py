"""One input check for ``Policy.predict`` and ``uvla serve`` (issue 36, item 2), for every preset family.

Before: qwen-vla-tiny (which feeds no state) took a 7-wide or an empty state for a 14-channel robot
without a word; pi0 refused one with a numpy broadcasting error that did not say ``state``; openpi's
``observation/image`` keys gave a ``KeyError``; a NaN in a 10000-wide state printed every value."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from unified_vla.errors import ConfigError

BODY = "aloha"  # 14 action and 14 state channels, cameras ego, cam_left_wrist, cam_right_wrist
PRESETS = ["qwen-vla-tiny", "pi0-tiny"]


@pytest.fixture(scope="module", params=PRESETS)
def policy(request):
    from unified_vla.action_space import ChannelStats
    from unified_vla.embodiment import load_embodiment
    from unified_vla.models.modeling import build_model
    from unified_vla.policy import Policy
    from unified_vla.presets import get_preset

    torch.manual_seed(0)
    body = load_embodiment(BODY)
    rng = np.random.default_rng(0)
    stats = ChannelStats.from_array(rng.normal(size=(50, 14)))
    return Policy(build_model(get_preset(request.param)), {BODY: stats}, {BODY: stats}, embodiments={BODY: body})


def good(state_width: int = 14) -> dict:
    rng = np.random.default_rng(0)
    return {"embodiment": BODY, "instruction": "hand over the cube",
            "images": {"ego": rng.integers(0, 256, (48, 64, 3), dtype=np.uint8),
                       "cam_left_wrist": rng.integers(0, 256, (24, 32, 3), dtype=np.uint8)},
            "state": rng.normal(size=state_width)}


def refused(policy, observation) -> ConfigError:
    with pytest.raises(ConfigError) as err:
        policy.predict(observation)
    assert "\n" not in str(err.value) and len(str(err.value)) < 400, str(err.value)
    return err.value


def test_a_good_observation_is_predicted(policy):
    assert policy.predict(good()).shape == (16, 14)


@pytest.mark.parametrize("width", [7, 0, 15])
def test_a_state_of_the_wrong_width_is_refused_naming_state_and_the_shape(policy, width):
    err = refused(policy, good(width))
    assert err.field == "state" and err.value == f"float64[{width}]"
    assert "expected shape [14]" in err.allowed and "aloha" in err.allowed


@pytest.mark.parametrize("state, says", [
    (np.array([True] * 14), "numeric"),
    (["a"] * 14, "numeric"),
    (np.zeros((14, 1)), "expected shape [14]"),
    (np.full(14, np.nan), "finite"),
])
def test_a_state_of_the_wrong_kind_is_refused_naming_state(policy, state, says):
    err = refused(policy, {**good(), "state": state})
    assert err.field == "state" and says in err.allowed


def test_a_missing_state_is_refused_only_where_the_model_feeds_it(policy):
    observation = {k: v for k, v in good().items() if k != "state"}
    if policy.model.preset.action.use_state:  # pi0: a state token; without the state it would be a zero one
        assert refused(policy, observation).field == "state"
    else:  # qwen-vla: the state is not an input of the model
        assert policy.predict(observation).shape == (16, 14)


@pytest.mark.parametrize("view, image, shape", [
    ("ego", np.zeros((48, 64), np.uint8), "uint8[48, 64]"),
    ("ego", np.zeros((48, 64, 3), np.float32), "float32[48, 64, 3]"),
    ("cam_left_wrist", np.zeros((48, 64, 4), np.uint8), "uint8[48, 64, 4]"),
    ("ego", np.zeros((0, 64, 3), np.uint8), "uint8[0, 64, 3]"),
])
def test_a_bad_image_is_refused_naming_the_view_and_the_expected_shape(policy, view, image, shape):
    observation = good()
    err = refused(policy, {**observation, "images": {**observation["images"], view: image}})
    assert err.field == f"images.{view}" and err.value == shape and "uint8 [H, W, 3]" in err.allowed


def test_an_unknown_view_names_the_cameras(policy):
    err = refused(policy, {**good(), "images": {"wrist": np.zeros((8, 8, 3), np.uint8)}})
    assert err.field == "images" and err.value == "wrist"
    assert "ego, cam_left_wrist, cam_right_wrist" in err.allowed


@pytest.mark.parametrize("key, points_to", [
    ("observation/image", "images"), ("observation/wrist_image", "images"), ("observation/state", "state"),
    ("prompt", "instruction"), ("observation.images.top", "images"), ("observation.state", "state"),
])
def test_keys_of_another_protocol_point_to_ours(policy, key, points_to):
    value = np.zeros((224, 224, 3), np.uint8) if "image" in key else np.zeros(14) if "state" in key else "pick"
    err = refused(policy, {**good(), key: value})
    assert err.field == key and f"'{points_to}'" in err.allowed
    assert "ego, cam_left_wrist, cam_right_wrist" in err.allowed  # where the images go
    assert "[[" not in str(err) and "array(" not in str(err)  # the value is described, not dumped


def test_an_openpi_observation_without_our_keys_is_named_by_its_first_foreign_key(policy):
    err = refused(policy, {"observation/image": np.zeros((224, 224, 3), np.uint8), "observation/state": np.zeros(14),
                           "prompt": "pick up the cube"})
    assert err.field == "observation/image" and "openpi" in err.allowed


@pytest.mark.parametrize("instruction", ["", "   ", 3, None])
def test_a_bad_instruction_is_refused(policy, instruction):
    assert refused(policy, {**good(), "instruction": instruction}).field == "instruction"


def test_an_error_never_dumps_a_large_array(policy):
    state = np.zeros(10_000)
    state[[3, 17]] = np.nan
    err = refused(policy, {**good(), "state": state})
    assert err.field == "state" and len(str(err)) < 300
    huge = np.zeros((14,), np.float64)
    huge[5] = np.inf
    err = refused(policy, {**good(), "state": huge})
    assert err.field == "state" and "channel 5" in str(err) and "finite" in err.allowed


def test_the_server_and_predict_refuse_alike():
    """``validate_request`` (the server's) runs the same check as ``Policy.predict``: the same field, value and text
    (given the server's bound on a view's side)."""
    from unified_vla.embodiment import load_embodiment
    from unified_vla.policy import check_observation
    from unified_vla.serving.protocol import RequestLimits, ServedEmbodiment, validate_request

    body = load_embodiment(BODY)
    served = {BODY: ServedEmbodiment(BODY, body.cameras, 14, ("a",), "a", body)}
    for bad in ({**good(), "state": np.zeros(7)}, {**good(), "images": {"ego": np.zeros((4, 4), np.uint8)}},
                {**good(), "observation/image": np.zeros((4, 4, 3), np.uint8)}):
        with pytest.raises(ConfigError) as served_err:
            validate_request(bad, served, (16, 32))
        with pytest.raises(ConfigError) as local_err:
            check_observation(bad, lambda name: body, max_image_side=RequestLimits().max_image_side)
        assert str(served_err.value) == str(local_err.value)
