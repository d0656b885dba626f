"""diagnostics/grounding.py's instruction-sensitivity metric tells a policy that reads the instruction from one that does not."""

from __future__ import annotations

import numpy as np

from script_loader import load_script


def _grounding():
    return load_script("diagnostics", "grounding")


class TurnPolicy:
    """A stand-in policy: a chunk of 8 waypoints whose turn is ``turn(observation)``."""

    def __init__(self, turn) -> None:
        self.turn = turn

    def predict_batch(self, observations):
        return [np.tile([0.2, 0.0, self.turn(o)], (8, 1)) for o in observations]


def test_instruction_sensitivity_separates_blind_and_reading_policies():
    grounding = _grounding()
    blind = grounding.instruction_sensitivity(TurnPolicy(lambda o: 0.1), "sim_base", rooms=6, samples=1)
    assert blind["rows"] >= 12 and blind["expert_within_room_turn_std"] > 0.1
    assert blind["within_room_turn_std"] < 1e-9  # ignores the instruction: the same turn for every landmark

    colours = {"red": 0.3, "green": -0.3, "blue": 0.15, "yellow": -0.15}
    reads = lambda o: next(v for c, v in colours.items() if f" {c} " in f" {o['instruction']} ")  # noqa: E731
    reading = grounding.instruction_sensitivity(TurnPolicy(reads), "sim_base", rooms=6, samples=1)
    assert reading["within_room_turn_std"] > 0.05
    assert reading["rows"] == blind["rows"] and reading["expert_within_room_turn_std"] == blind["expert_within_room_turn_std"]
