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
        out[f"results {env_id}"] = attempted(demos["seed"], max(RESULTS_BUDGET.episodes[env_id], RL_RESULTS_BUDGET.episodes))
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


class NoiseSpy:
    """The checkpoint's policy, keeping the flow noise each observation was given (by its instruction and image)."""

    def __init__(self, policy) -> None:
        self.policy, self.processor, self.model = policy, policy.processor, policy.model
        self.noise: dict[tuple[str, bytes], object] = {}  # -> the [H, K] noise tensor

    def embodiment(self, name):
        return self.policy.embodiment(name)

    def predict_batch(self, observations, noise=None):
        assert noise is not None, "evaluate draws each decision's noise itself (per episode seed and decision)"
        for obs, row in zip(observations, noise, strict=True):
            self.noise[(obs["instruction"], obs["images"]["ego"].tobytes())] = row.clone()
        return self.policy.predict_batch(observations, noise=noise)


def test_the_same_checkpoint_scores_the_same_episodes_with_the_same_noise_whatever_num_envs(tiny_nav_sft):
    """Noise drawn per (episode seed, decision), not from one stream the batch shares: 1 env and 2 envs give the
    same episodes (outcome, length, where it ended) and every decision the same noise, which is the one
    ``decision_noise`` names, so another checkpoint on these seeds starts each decision from the same numbers."""
    import torch

    from unified_vla.policy import load_policy

    policy, _, _ = load_policy(tiny_nav_sft)
    runs = {}
    for num_envs in (1, 2):
        spy = NoiseSpy(policy)
        summary = runner.evaluate(spy, "uvla/MobileNav-v0", 3, dataset="nav", num_envs=num_envs, progress=False)
        runs[num_envs] = ([(r["seed"], r["success"], r["decisions"], r["distance"]) for r in summary["records"]], spy.noise)
    assert runs[1][0] == runs[2][0]
    assert runs[1][1].keys() == runs[2][1].keys()  # the same observations at every decision: the same trajectories
    assert all(torch.equal(runs[1][1][key], runs[2][1][key]) for key in runs[1][1])
    action = policy.model.preset.action
    shape = (action.horizon, action.action_dim)
    env = gym.make("uvla/MobileNav-v0")
    firsts = []
    for seed, *_ in runs[1][0]:
        obs, _ = env.reset(seed=seed)
        first = runs[1][1][(obs["instruction"], obs["images"]["ego"].tobytes())]
        assert torch.equal(first, runner.decision_noise(seed, 0, shape))
        firsts.append(first)
    env.close()
    # one draw per episode and decision, not one reused
    assert not torch.equal(firsts[0], firsts[1])
    assert not torch.equal(runner.decision_noise(EVAL_BASE, 0, shape), runner.decision_noise(EVAL_BASE, 1, shape))


def test_an_rl_noise_actor_steers_the_per_decision_noise_instead_of_being_bypassed(tiny_nav_sft):
    """An ``actor: noise`` checkpoint's chunk starts from ``mean + std * eps``: evaluation's per-decision draw is the
    ``eps``, so passing it as the noise itself would silently evaluate the SFT policy under the RL checkpoint's name."""
    import torch

    from conftest import nav_observations
    from unified_vla.policy import load_policy
    from unified_vla.rl.noise_actor import noise_actor_for

    policy, _, _ = load_policy(tiny_nav_sft)
    actor = noise_actor_for(policy.model, hidden_width=8, init_std=0.5)
    with torch.no_grad():
        actor.net[-1].bias.fill_(0.7)  # a mean away from 0
    policy.noise_actor = actor
    observations = nav_observations(2, seed=EVAL_BASE)
    action = policy.model.preset.action
    eps = torch.stack([runner.decision_noise(EVAL_BASE + i, 0, (action.horizon, action.action_dim)) for i in range(2)])
    got = runner.predict(policy, observations, eps)
    steered = policy.predict_batch(observations, noise=0.7 + 0.5 * eps)
    plain = policy.predict_batch(observations, noise=eps)
    assert all(np.allclose(a, b, atol=1e-5) for a, b in zip(got, steered, strict=True))
    assert not any(np.allclose(a, b, atol=1e-3) for a, b in zip(got, plain, strict=True))
