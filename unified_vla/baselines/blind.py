"""The blind baseline: the best success a policy can expect when it ignores the instruction.

The peer rows (LeRobot's ACT and Diffusion Policy, ``unified_vla.baselines.lerobot_peers``) read
no instruction, so their success has a ceiling that is not "one landmark in three". In
``uvla/MobileNav-v0`` the target is drawn uniformly among the room's landmarks whose
(colour, kind) pair the split admits (``INSTRUCTIONS.allows``: the train split never targets the
four held-out pairs). A policy trained on the train split's demonstrations sees only train-split
targets, so from the image alone it can rule out the landmarks whose pair is never a training
target; committing uniformly to one of the remaining ones is then the best it can do, because
given the room the target is uniform among them. Its expected success on episode ``i`` is
``[target allowed] / |allowed landmarks|``; averaged over the evaluation seeds (``1000000 + i``)
this was ~55% on the train split while held-out pairs stood in train rooms as distractors; since they never do
(``envs.mobile_nav``), every landmark of a train room may be the target and the ceiling is chance, 33.3%.

The numbers come from the env's own generator: each evaluation episode is reset with its seed
and the landmarks present and the drawn target are read back, so they follow any change to the
room generator. They are a ceiling for a policy that drives to one landmark and stops (what the
scripted expert's demonstrations show); a policy that swept past every landmark within the
40-step limit could do better, which no imitation of these demos does.

Computed only for ``uvla/MobileNav-v0``: in the tabletop the instruction always names ``cube_a``
and ``pad_a`` (the task is the same every episode, the layout varies), so the instruction carries
no choice to guess; the other suite envs have no instruction-dependent target either.
"""

from __future__ import annotations

from itertools import product

import numpy as np

from unified_vla.envs.base import check_split
from unified_vla.errors import ConfigError
from unified_vla.evaluation.runner import EVAL_SEED_BASE

BLIND_ENVS = ("uvla/MobileNav-v0",)
NOT_COMPUTED = {
    "uvla/TabletopPickPlace-v0": "the instruction always names cube_a and pad_a: there is no target choice to guess",
}
TRAINING_SPLIT = "train"  # the split every demonstration (uvla collect's default) is drawn from


def training_target_pairs() -> frozenset[tuple[str, str]]:
    """The (colour, kind) pairs that ever are a MobileNav target in the training split's episodes."""
    from unified_vla.envs.mobile_nav import COLOURS, INSTRUCTIONS, KINDS

    return frozenset(pair for pair in product(COLOURS, KINDS) if INSTRUCTIONS.allows(TRAINING_SPLIT, pair))


def not_computed_reason(env_id: str) -> str | None:
    """Why the blind baseline is not computed for ``env_id`` (None where it is)."""
    from unified_vla.envs.registration import SUITE

    if env_id in BLIND_ENVS:
        return None
    if env_id not in SUITE:
        raise ConfigError("--env", env_id, f"not a suite env; known: {', '.join(SUITE)}")
    return NOT_COMPUTED.get(env_id, "its instruction selects no target among visible alternatives")


def episode_blind_success(landmarks: list[dict], target: int, known_targets: frozenset[tuple[str, str]]) -> float:
    """Expected success of committing uniformly to one of the landmarks a blind policy cannot rule out.

    ``landmarks``: the room's, each with ``colour`` and ``kind``; ``target``: the index drawn. The
    candidates are those whose pair is in ``known_targets``; with none (never the case on the train
    split) the policy has nothing to go on and picks among all.
    """
    candidates = [i for i, lm in enumerate(landmarks) if (lm["colour"], lm["kind"]) in known_targets]
    candidates = candidates or list(range(len(landmarks)))
    return (target in candidates) / len(candidates)


def blind_baseline(env_id: str = "uvla/MobileNav-v0", episodes: int = 100, split: str = "train",
                   seed: int = EVAL_SEED_BASE) -> dict:
    """The blind baseline over the evaluation episodes ``seed + i``: the summary and one record each.

    Each record holds the episode's seed, its landmarks (``colour kind``), the target and three
    expected successes: ``blind`` (uniform among landmarks whose pair is a training target: the
    ceiling of an instruction-blind policy trained on the train split), ``split_aware`` (uniform
    among those the evaluated split admits: a blind policy that knew the evaluated split's pairs)
    and ``uniform`` (one landmark in the room's three).
    """
    import gymnasium as gym

    from unified_vla.envs.registration import register_all

    reason = not_computed_reason(env_id)
    if reason is not None:
        raise ConfigError("--env", env_id, f"the blind baseline is not computed for it ({reason}); "
                          f"computed for: {', '.join(BLIND_ENVS)}")
    if not isinstance(episodes, int) or isinstance(episodes, bool) or episodes < 1:
        raise ConfigError("--episodes", episodes, "must be a whole number of at least 1")
    try:
        check_split(split)
    except ConfigError:
        raise ConfigError("--split", split, "allowed: train, heldout") from None
    from unified_vla.envs.mobile_nav import COLOURS, INSTRUCTIONS, KINDS

    register_all()
    known = training_target_pairs()
    admitted = frozenset(pair for pair in product(COLOURS, KINDS) if INSTRUCTIONS.allows(split, pair))
    env = gym.make(env_id, split=split).unwrapped  # the generator is the env's reset; nothing is stepped
    records = []
    try:
        for episode in range(episodes):
            env.reset(seed=seed + episode)
            landmarks = [{"colour": lm["colour"], "kind": lm["kind"]} for lm in env.landmarks]
            records.append({
                "episode": episode, "seed": seed + episode,
                "landmarks": [f"{lm['colour']} {lm['kind']}" for lm in landmarks],
                "target": f"{landmarks[env.target]['colour']} {landmarks[env.target]['kind']}",
                "blind": episode_blind_success(landmarks, env.target, known),
                "split_aware": episode_blind_success(landmarks, env.target, admitted),
                "uniform": 1 / len(landmarks),
            })
    finally:
        env.close()
    mean = {key: float(np.mean([r[key] for r in records])) for key in ("blind", "split_aware", "uniform")}
    return {"env": env_id, "split": split, "episodes": episodes, "seed": seed, "method": "blind-uniform",
            "training_split": TRAINING_SPLIT, "training_target_pairs": sorted(" ".join(p) for p in known),
            "success_rate": mean["blind"], "split_aware_success_rate": mean["split_aware"],
            "uniform_success_rate": mean["uniform"], "records": records}


def blind_line(env_id: str, episodes: int, split: str, seed: int = EVAL_SEED_BASE) -> str:
    """One line for a results table: the blind baseline of this env and split, or why there is none."""
    reason = not_computed_reason(env_id)
    if reason is not None:
        return f"blind baseline: not computed for {env_id} ({reason})"
    result = blind_baseline(env_id, episodes, split, seed)
    return (f"blind baseline ({env_id}, {split}, {episodes} episodes from seed {seed}): "
            f"{result['success_rate']:.1%} expected success committing uniformly to a landmark whose pair is a "
            f"training target (uniform over all three: {result['uniform_success_rate']:.1%}; knowing the "
            f"{split} split's pairs: {result['split_aware_success_rate']:.1%})")
