"""One chain for every recipe: ``uvla demo`` plans its stages with ``preset.chain`` as ``uvla compare`` does.

Before the recipes moved into ``unified_vla.recipes``, ``uvla demo --preset pi0-tiny`` trained a T2A stage that
``uvla compare`` skipped for pi0 (``chain.t2a`` was read only by the comparison). The recipe's own steps are
recorded here with the training, data and evaluation replaced by stand-ins, so nothing trains.
"""

from __future__ import annotations

from types import SimpleNamespace

import pytest

from unified_vla.recipes import demo
from unified_vla.recipes.budgets import BUDGETS


@pytest.fixture
def planned(monkeypatch, tmp_path):
    calls = []

    def train_stage(stage, preset, overrides, run_dir, init, label=None):
        calls.append((stage, overrides["steps"], None if init is None else init.rsplit("/", 1)[-1]))
        return SimpleNamespace(final_loss=1.0, step=overrides["steps"], checkpoint=run_dir)

    monkeypatch.setattr(demo, "train_stage", train_stage)
    monkeypatch.setattr(demo, "prepare_data", lambda *args, **kwargs: None)
    monkeypatch.setattr(demo, "evaluate_checkpoint", lambda *args, **kwargs: [])
    monkeypatch.setattr(demo, "plot_losses", lambda *args, **kwargs: None)

    def run(preset):
        calls.clear()
        (tmp_path / preset).mkdir()
        demo.run_recipe(BUDGETS["quick"], preset, tmp_path / preset, num_envs=1)
        return list(calls)

    return run


def test_the_demo_runs_each_presets_own_chain_at_the_same_budget(planned):
    steps = BUDGETS["quick"].steps
    assert planned("qwen-vla-tiny") == [("t2a", steps["t2a"], None), ("cpt", steps["cpt"], "t2a"),
                                        ("sft", steps["sft"], "cpt")]
    no_t2a = [("cpt", steps["t2a"] + steps["cpt"], None), ("sft", steps["sft"], "cpt")]
    assert planned("pi0-tiny") == no_t2a
    assert planned("qwen-vla-tiny-no-t2a") == no_t2a
