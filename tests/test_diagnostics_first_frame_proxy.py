"""diagnostics/first_frame_proxy.py's agreement metric separates a reading policy from a blind one."""

from __future__ import annotations

import numpy as np

from script_loader import load_script


def _proxy():
    return load_script("diagnostics", "first_frame_proxy")


def test_turn_agreement_separates_reading_and_blind_policies():
    proxy = _proxy()
    rng = np.random.default_rng(0)
    rooms = np.repeat(np.arange(20), 3)
    expert = rng.normal(size=60)
    room_mean = np.array([expert[rooms == r].mean() for r in rooms])
    reading = proxy.turn_agreement(0.5 * expert, expert, rooms)
    assert reading["within_room_correlation"] > 0.99
    assert np.isclose(reading["turn_spread"], 0.5 * reading["expert_turn_spread"], atol=2e-3)
    blind = proxy.turn_agreement(room_mean + 1e-9 * rng.normal(size=60), expert, rooms)
    assert blind["turn_spread"] < 1e-3 and blind["correlation"] > 0.3  # uses the image, not the words


def test_start_frames_hold_the_experts_chunk_for_every_allowed_target():
    proxy = _proxy()
    rows = proxy.start_frames(5, rooms=3, every_target=True)
    assert len(rows) > 3 and {r["room"] for r in rows} == {5, 6, 7}  # held-out pairs leave some rooms fewer targets
    assert all(r["chunk"].shape == (proxy.CHUNK_STEPS, 3) and np.abs(r["chunk"]).max() <= 1 + 1e-6 for r in rows)
    room = max({5, 6, 7}, key=lambda q: sum(r["room"] == q for r in rows))
    first_turns = [r["chunk"][0, 2] for r in rows if r["room"] == room]
    assert len(first_turns) >= 2 and np.ptp(first_turns) > 0.1  # another target, another turn


def test_tabletop_start_frames_hold_the_experts_plan_toward_the_named_cube():
    proxy = _proxy()
    from unified_vla.envs.tabletop import MAX_DELTA

    rows = proxy.tabletop_start_frames(3, layouts=4)
    assert [r["room"] for r in rows] == [3, 4, 5, 6]
    for r in rows:
        assert r["chunk"].shape == (proxy.TABLETOP_CHUNK, 4) and np.abs(r["chunk"]).max() <= 1 + 1e-6
        assert [view for view, _ in r["images"]] == ["third_person", "cam_wrist"]
        reach = r["chunk"][: proxy.TABLETOP_SCORED_STEPS, :2].sum(0) * MAX_DELTA  # the plan heads for cube_a
        assert np.linalg.norm(r["hand"] + reach - r["cube"]) < np.linalg.norm(r["hand"] + reach - r["other"])
    sample = proxy.tabletop_sample(rows[0], horizon=16, width=32)
    assert sample.embodiment == "sim_arm" and sample.action_mask.sum() == proxy.TABLETOP_CHUNK * 4
    assert np.array_equal(sample.actions[:, :4], rows[0]["chunk"]) and not sample.actions[:, 4:].any()


def test_reach_agreement_separates_reading_and_blind_policies():
    proxy = _proxy()
    from unified_vla.envs.tabletop import MAX_DELTA

    rows = proxy.tabletop_start_frames(0, layouts=40)
    expert = np.array([r["chunk"][: proxy.TABLETOP_SCORED_STEPS, :2].sum(0) * MAX_DELTA for r in rows])
    reading = proxy.reach_agreement(expert, rows)
    assert reading["xy_correlation"] > 0.999 and reading["xy_rmse_cm"] < 1e-6 and reading["toward_target"] == 1.0
    blind = proxy.reach_agreement(np.repeat(expert.mean(0, keepdims=True), len(rows), axis=0), rows)
    assert np.isclose(blind["xy_rmse_cm"], blind["mean_only_rmse_cm"]) and blind["toward_target"] < 0.8



class _PolicyTo:
    """A stand-in Policy whose native chunk steps 1/8 of the way from the hand to a point (rows in order)."""

    def __init__(self, rows, key):
        self.goals = iter([r[key] - r["hand"] for r in rows])
        self.seen = []

    def predict(self, observation):
        self.seen.append((observation["embodiment"], observation["dataset"], sorted(observation["images"])))
        return np.tile(np.array([*(next(self.goals) / 8), 0.0, 1.0]), (16, 1))  # [16, 4] native: m, gripper


def test_checkpoint_reach_scores_the_policys_own_native_chunks():
    proxy = _proxy()
    rows = proxy.tabletop_start_frames(0, layouts=20)
    to_named, to_other = _PolicyTo(rows, "cube"), _PolicyTo(rows, "other")
    named = proxy.checkpoint_reach(to_named, "sim_arm", "tab", rows)
    other = proxy.checkpoint_reach(to_other, "sim_arm", "tab", rows)
    assert named["toward_target"] == 1.0 and other["toward_target"] == 0.0
    assert named["xy_rmse_cm"] < other["xy_rmse_cm"] and named["xy_correlation"] > other["xy_correlation"]
    assert to_named.seen[0] == ("sim_arm", "tab", ["cam_wrist", "third_person"])
