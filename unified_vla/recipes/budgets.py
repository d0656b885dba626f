"""The recipes' budgets, as plain data: how many demos, steps, batch and evaluation episodes each one spends.

``BUDGETS`` are ``uvla demo``'s staged recipe (``quick``: the CI budget that proves every step runs; ``demo``: the
default); ``RESULTS_BUDGET`` / ``RESULTS_DEMOS`` are ``make results`` (per evaluated env: its DART-noised demos, a
start-frame stage, then SFT on whole episodes); ``RL_RESULTS_BUDGET`` is ``make results-rl``. ``uvla compare``'s
named recipes are built from these same numbers (``recipes.compare.recipe``).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

STAGE_MIXTURES = {"t2a": "data_mixtures/t2a.yaml", "cpt": "data_mixtures/cpt.yaml", "sft": "data_mixtures/sft-multitask.yaml"}
EVAL_ENVS = ("uvla/TabletopPickPlace-v0", "uvla/MobileNav-v0")  # the families the results table reports


@dataclass(frozen=True)
class Budget:
    name: str
    eval_env_episodes: int  # demonstrations for the envs that are evaluated
    other_episodes: int  # demonstrations for every other env of the mixtures
    hands_episodes: int
    vl_samples: int
    steps: dict
    batch_size: int
    eval_episodes: int
    save_every: int
    counterfactual_rooms: int = 0  # train rooms run once per target in the envs that name one (0: none)


BUDGETS = {
    "quick": Budget("quick", eval_env_episodes=4, other_episodes=2, hands_episodes=2, vl_samples=32,
                    steps={"t2a": 6, "cpt": 6, "sft": 6}, batch_size=4, eval_episodes=2, save_every=3,
                    counterfactual_rooms=1),
    "demo": Budget("demo", eval_env_episodes=60, other_episodes=10, hands_episodes=8, vl_samples=256,
                   steps={"t2a": 200, "cpt": 200, "sft": 300}, batch_size=16, eval_episodes=20, save_every=100,
                   counterfactual_rooms=10),
}


@dataclass(frozen=True)
class ResultsBudget:
    name: str
    episodes: dict  # env id -> its demonstrations (rooms: one episode each)
    start_steps: dict  # env id -> steps of its start-frame stage
    steps: dict  # env id -> steps of its SFT on whole episodes
    batch_size: int
    start_lr: float
    lr: float
    warmup_steps: int
    eval_episodes: int  # per split
    save_every: int
    counterfactual_rooms: int = 100  # train rooms run once per target (MobileNav, the tabletop)
    # training seeds: one chain per (env, seed), ``--set seed=K`` on both its stages (the same demos for every seed);
    # the project judges a learning claim on 3 seeds, mean ± std beside each seed's row
    seeds: tuple[int, ...] = (0, 1, 2)
    # env id -> its start-frame stage's schedule floor (StageConfig.min_lr_ratio; an env not named keeps its stage
    # config's): the first decision is learnt only while the learning rate stays high (docs/results.md, 2026-12-24)
    start_min_lr_ratio: dict = field(default_factory=dict)

    def start_floor(self, env_id: str) -> dict:
        """The start-frame stage's ``min_lr_ratio`` override for ``env_id`` ({} where its config's floor stays)."""
        return {"min_lr_ratio": self.start_min_lr_ratio[env_id]} if env_id in self.start_min_lr_ratio else {}


# Each evaluated env's demonstrations: DART noise and the first episode seed (those of the README rows).
RESULTS_DEMOS = {"uvla/TabletopPickPlace-v0": {"noise": 0.1, "seed": 0},
                 "uvla/MobileNav-v0": {"noise": 0.3, "seed": 100_000}}
# Start-frame steps: where each env's first decision had been learnt when measured (README, Results). SFT steps, on
# the old rooms (2026-12-16): the tabletop's 3000-step schedule beat its 2000-step one (71% at its step 2000 vs
# 60%); a tabletop chain (4500 steps) took ~2 h 40 min at one thread. MobileNav (2026-12-24, docs/results.md): the
# start-frame stage read the instruction only while its lr stayed high (a constant 3e-3) and on many rooms (3000
# rooms: within-room turn correlation 0.52 at step 800 where 1000 rooms gave 0.11, same seed); when it begins to
# depends on the seed (seeds 1 and 2 by step 1200-1600, seed 0 between 1600 and 2000), so its demos are 3000 rooms,
# its start stage 2000 steps at a constant lr, and a short SFT (500) follows. Six chains (2 envs x 3 seeds), at
# most one per ``nproc`` cores (``recipes.chain.train_chains``; make results: each on both); 200 + 200 eval episodes.
# The tabletop (2026-12-25, seed 0 run piece by piece): the same two levers, 2000 rooms and a start stage at a
# constant lr, then SFT 2000 scored 90% train / 61% held-out / 91% counterfactual (blind 25%) where 1000 rooms, a
# decaying start lr and SFT 3000 had scored 39% / 2% on its last re-run. MobileNav's SFT is 500 steps (was 1000):
# the 1000-step runs' step-500 checkpoints had scored as their step 1000 (train 200/200/199, held-out 174/113/196 of
# 200; 2026-12-25), and 500 fewer steps bring a seed's chain under 30 min on 2 cores.
RESULTS_BUDGET = ResultsBudget("results", episodes={"uvla/TabletopPickPlace-v0": 2000, "uvla/MobileNav-v0": 3000},
                               start_steps={"uvla/TabletopPickPlace-v0": 1500, "uvla/MobileNav-v0": 2000},
                               steps={"uvla/TabletopPickPlace-v0": 2000, "uvla/MobileNav-v0": 500},
                               batch_size=32, start_lr=3e-3, lr=1e-3, warmup_steps=50, eval_episodes=200, save_every=500,
                               seeds=(0, 1, 2), start_min_lr_ratio={"uvla/MobileNav-v0": 1.0,
                                                                      "uvla/TabletopPickPlace-v0": 1.0})


RL_ENV = "uvla/MobileNav-v0"  # the env of make results-rl


@dataclass(frozen=True)
class RLResultsBudget:
    name: str
    episodes: int  # demonstrations
    start_steps: int  # start-frame stage
    sft_steps: int  # SFT teleop on whole episodes, stopped early (see the module docstring)
    batch_size: int
    start_lr: float
    sft_lr: float
    warmup_steps: int
    seeds: tuple[int, ...]  # RL seeds
    rl_overrides: dict  # --set pairs for uvla stage rl (over the preset's shipped rl.yaml)
    eval_episodes: int  # the final evaluation of the SFT start and of each RL run
    sb3_timesteps: int  # the SB3 baseline's training steps (0: no SB3 row)
    # the SFT's schedule floor (StageConfig.min_lr_ratio); 1.0: constant after warm-up, so the early-stopped
    # SFT is the same checkpoint as that step of a longer run at the same learning rate
    sft_min_lr_ratio: float = 0.1
    # --sft-from RESULTS_OUT (RL from make results' SFT checkpoints): its envs, the headline rows on the sparse success
    # reward (progress_reward 0 over rl_overrides), env_overrides (env id -> --set pairs over rl_overrides for that
    # env), and progress_row_reward > 0: a row of RL runs (the same seeds) with that progress term, in the envs that
    # report a goal distance (MobileNav; the tabletop reports none)
    sft_from_envs: tuple[str, ...] = ("uvla/MobileNav-v0", "uvla/TabletopPickPlace-v0")
    env_overrides: dict = field(default_factory=dict)
    progress_row_reward: float = 0.0
    # the equal-wall-clock SFT control's learning rate (constant after its warm-up); None: the lr the SFT it
    # continues ended at (the early SFT's constant 1e-3; make results' cosine from 1e-3 ended at 1e-4)
    control_lr: float | None = None
    # --sft-from a uvla transfer folder: the init whose fewest-demos SFT (training seed 0) RL starts from
    transfer_init: str = "cpt-only"


# The SFT stops after 25 steps of a constant 1e-3 (warm-up 20) on the start-frame stage: a policy that has begun to
# drive whole episodes but not yet to finish them (26-40% on 50 episodes; 48% at step 100, 67% at 1400). RL with
# GRPO pairs sharing layout and initial noise, lr 5e-5, 32 envs, raised a pilot of this start from 40% to 60% on its
# 50-episode evaluations in 30 iterations (docs/results.md, "RL from an early SFT checkpoint"). From grounded starts
# (SFT 1400, 61-66%) the same machinery gained +3 to +6 points, inside the noise: what RL adds here is finishing the
# drives, not reading the instruction. 40 iterations gained +11.3 (3 seeds); neither 80 iterations (+10.7) nor lr 1e-4
# (+10.0) gained more (docs/results.md, "RL: longer, or a larger step"), nor did the SDE noise (1.0: +13, 2.0: +14).
# What passed the bar: GAE with the critic (group_size 1) on the sparse reward plus a distance-progress term
# (progress_reward 0.5: each chunk also scores 0.5 x its decrease of the distance to the named landmark), +22.3 on
# 3 seeds of 15 min each (docs/results.md, "RL: a progress term in the reward"); the same term with GRPO pairs
# gained +13: the per-chunk credit of GAE is what the term feeds. With --sft-from (issue 33: RL from the recipe's
# best SFT, MobileNav and the tabletop) the headline rows take the sparse reward alone, the progress term its own row.
# From the tabletop's 90% make results SFT these settings lowered success (67.5 / 76.5%, 2 seeds, 2026-12-25), and
# sde_steps one or lr 1e-5 held it (86.5 / 88.5%, one seed each): not changed here until 3 seeds say which.
RL_RESULTS_BUDGET = RLResultsBudget(
    "results-rl", episodes=1000, start_steps=800, sft_steps=25, batch_size=32, start_lr=3e-3, sft_lr=1e-3,
    warmup_steps=20, seeds=(0, 1, 2), eval_episodes=200, sb3_timesteps=200_000, sft_min_lr_ratio=1.0,
    progress_row_reward=0.5,
    rl_overrides={"num_envs": 32, "lr": 5e-5, "value_warmup_iterations": 2, "progress_reward": 0.5,
                  "iterations": 40, "eval_every": 10, "save_every": 10})

# RL from a uvla transfer's few-shot SFT (``--sft-from TRANSFER_OUT``, make results-rl-transfer): the held-out robot
# after 25 demos (cpt-only, seed 0: 78.5% on 200 episodes), whose failures are reading errors (it drives to another
# landmark). One-seed pilots from it on the sparse reward (2026-12-25, docs/results.md): sde_steps first fell to 62%
# by iteration 10, one to 72% by 20, GRPO groups of 4 to 64% by 20 (50-episode evaluations); all (every denoising step
# stochastic, their log-probs averaged, so the ratio sees every step the update moves) held and scored 82.5% on 200
# episodes after 60 iterations. No SB3 row: the diff-drive robot has no privileged-state observation. On 3 seeds
# (2026-12-25): 82.5 / 88.0 / 89.0%, the equal-time SFT control 78.5% (the start); on seed 0, 90 iterations (83%),
# lr 1e-4 (77%) and Flow-CPS at eta 1 (80.5%, 30 iterations) added nothing.
RL_TRANSFER_BUDGET = replace(RL_RESULTS_BUDGET, name="results-rl-transfer", sb3_timesteps=0, progress_row_reward=0.0,
                             rl_overrides={**RL_RESULTS_BUDGET.rl_overrides, "progress_reward": 0.0, "sde_steps": "all",
                                           "iterations": 60})
