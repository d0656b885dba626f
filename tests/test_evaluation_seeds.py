"""Evaluation never scores a layout a collection trained on: eval seeds are 1_000_000 + i, and every
collection the shipped recipes run, at its worst-case number of attempts, stays below them (RL
rollouts lie above, from 10_000_000). The numbers are written out here, not read from the code's
own ranges; the closed-loop check compares the episodes evaluated with ``env.reset(seed)`` done here."""

from __future__ import annotations

import inspect

import gymnasium as gym
import numpy as np

import unified_vla.envs  # noqa: F401  (registers the ids)
from unified_vla.evaluation import runner

EVAL_BASE = 1_000_000
ROLLOUT_BASE = 10_000_000


def attempted(first_seed: int, episodes: int) -> range:
    """``uvla collect`` tries at most 2 x episodes + 10 seeds from its first one (failed episodes are skipped)."""
    return range(first_seed, first_seed + 2 * episodes + 10)


def shipped_collections() -> dict[str, range]:
    from unified_vla.recipes.budgets import BUDGETS, RESULTS_BUDGET, RESULTS_DEMOS
    from unified_vla.recipes.budgets import RL_RESULTS_BUDGET

    out = {}
    for budget in BUDGETS.values():  # the demo collects from seed 0 (uvla collect's and uvla data's default)
        out[f"demo {budget.name}"] = attempted(0, max(budget.eval_env_episodes, budget.other_episodes))
    for env_id, demos in RESULTS_DEMOS.items():
        out[f"results {env_id}"] = attempted(demos["seed"], max(RESULTS_BUDGET.episodes, RL_RESULTS_BUDGET.episodes))
    return out


def test_eval_seeds_are_disjoint_from_every_shipped_collection_and_from_rl_rollouts():
    from unified_vla.recipes.budgets import BUDGETS, RESULTS_BUDGET
    from unified_vla.recipes.budgets import RL_RESULTS_BUDGET
    from unified_vla.rl.rollout import rollout_seed

    assert runner.EVAL_SEED_BASE == EVAL_BASE
    assert inspect.signature(runner.evaluate).parameters["seed"].default == EVAL_BASE
    most = max([b.eval_episodes for b in BUDGETS.values()] + [RESULTS_BUDGET.eval_episodes, RL_RESULTS_BUDGET.eval_episodes])
    evaluated = range(EVAL_BASE, EVAL_BASE + 10 * most)  # with room: ten times the largest evaluation
    for name, seeds in shipped_collections().items():
        assert seeds.stop <= evaluated.start, f"{name} collects seeds up to {seeds.stop - 1}"
    assert rollout_seed(0, 0) == ROLLOUT_BASE >= evaluated.stop


class Still:
    """A policy that never moves (the closed loop is run for its seeds, not its success)."""

    class processor:  # noqa: N801  (the attribute Policy has)
        @staticmethod
        def chunk_steps(body):
            return body.chunk_size

    def predict_batch(self, observations):
        return [np.zeros((8, 3)) for _ in observations]


def test_evaluated_episodes_are_the_layouts_of_seeds_one_million_on():
    summary = runner.evaluate(Still(), "uvla/MobileNav-v0", 3, dataset="sim_base", num_envs=2, progress=False)
    assert [r["seed"] for r in summary["records"]] == [1_000_000, 1_000_001, 1_000_002]
    env = gym.make("uvla/MobileNav-v0")
    for record in summary["records"]:
        obs, info = env.reset(seed=record["seed"])
        assert record["instruction"] == obs["instruction"]
        assert record["goal"] == info["goal"]
    # the test can fail: the layouts of seeds 0, 1, 2 (a collection's) are other layouts
    assert [(env.reset(seed=s)[0]["instruction"], env.unwrapped.goal_xy().tolist()) for s in range(3)] != \
        [(env.reset(seed=r["seed"])[0]["instruction"], env.unwrapped.goal_xy().tolist()) for r in summary["records"]]
    env.close()
