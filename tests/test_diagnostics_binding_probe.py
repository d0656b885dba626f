"""diagnostics/binding_probe.py's labels agree with the scripted expert, and its readouts have the documented shapes."""

from __future__ import annotations

import numpy as np
import torch

from script_loader import load_script


def _probe():
    return load_script("diagnostics", "binding_probe")


def test_direction_labels_agree_with_the_experts_first_turn():
    """Left means the expert turns left (+dtheta) first, right means it turns right; all three occur."""
    from unified_vla.envs.experts import MobileNavExpert
    from unified_vla.envs.mobile_nav import MobileNavEnv

    probe = _probe()
    rows = probe.start_rooms(40, first_seed=123)
    env = MobileNavEnv()
    expert = MobileNavExpert(env)
    rng = np.random.default_rng(123)  # start_rooms draws the targets from this same sequence
    for seed, row in zip(range(123, 163), rows, strict=True):
        env.reset(seed=seed, options={"target": int(rng.integers(3))})
        turn = float(expert.rule(env.privileged())[2])
        if row["label"] == 0:
            assert turn > 0, (seed, turn)
        elif row["label"] == 2:
            assert turn < 0, (seed, turn)
    env.close()
    assert set(r["label"] for r in rows) == {0, 1, 2}


def test_each_readout_gives_three_logits_per_row():
    probe = _probe()
    rows = probe.start_rooms(3, first_seed=7)
    torch.manual_seed(0)
    for readout in ("last", "mean", "flat", "gate"):
        assert probe.VLMReadout(readout)(rows).shape == (3, 3)
    words = sorted({w for r in rows for w in r["instruction"].split()})
    assert probe.FiLMCNN(words)(rows).shape == (3, 3)
