"""bench/first_frame_proxy.py's agreement metric separates a reading policy from a blind one."""

from __future__ import annotations

import numpy as np

from bench_loader import load_bench


def _proxy():
    return load_bench("first_frame_proxy")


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
