"""Counterfactual evaluation (``uvla eval --counterfactual``): every room once per target it may name.

Why: an ordinary evaluation draws one target per room, so a policy that ignores the instruction and
always goes to, say, the nearest landmark still scores what chance and the room generator give it (33% on
MobileNav's train split, ~55% when held-out pairs stood in its rooms: ``unified_vla.baselines.blind``), and its success cannot be told from
grounding. Here room ``i`` (the layout of episode seed ``seed + i``) is run once per admissible target,
through the env's ``reset(options={"target": k, "scope": ...})`` (the same room, start and template
draw; only what the instruction names changes), and the report gives:

* success over the (room, target) pairs, with the Wilson interval and results JSON of ``uvla eval``
  (one record per pair: ``room``, ``target``, the outcome and the env's end-of-episode info);
* the **blind bound** ``rooms / pairs``: the flow noise of a decision is keyed by (room seed, decision),
  not by target, so a policy that ignores the instruction sees the same observations and noise for
  every target of a room and ends the same way each time -- it succeeds on at most one target per
  room (for a policy that commits to one object and stops, as the demonstrations do; one that swept
  past every landmark could pass through several success regions). ``blind_bound_per_room`` is the
  mean over rooms of ``1 / targets``, the same bound averaged per room instead of per pair;
* the share of rooms where the policy reached two or more different targets (the end state meets the
  success predicate of another object in different runs), which a blind policy cannot do;
* where failures ended (``info["at"]``: at the named target, at another object, nowhere).

Targets: on the train split those the split admits (the train pairs, as a plain reset draws them); on
the held-out split every target of the room ("scope" ``all``), all phrased with held-out templates, so
held-out templates on train pairs and held-out templates on held-out pairs are scored separately
(``groups``) as well as together (the top-level rate).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from unified_vla.envs.base import ENDINGS, TARGETED_ENVS, check_split
from unified_vla.errors import ConfigError
from unified_vla.evaluation.runner import EVAL_SEED_BASE, EvalEnvs, Episode, save_results
from unified_vla.evaluation.stats import summarize, wilson_interval

__all__ = ["counterfactual_evaluate", "counterfactual_summary", "save_results", "target_scope"]


def target_scope(split: str) -> str:
    """The targets run per room: the split's own pairs on train (in distribution), every one on held-out."""
    try:
        return "split" if check_split(split) == "train" else "all"
    except ConfigError:
        raise ConfigError("--split", split, "allowed: train, heldout") from None


RUN_OPTIONS = ("execute_steps", "env_kwargs", "recorder", "progress")  # as ``runner.evaluate`` takes them


def counterfactual_evaluate(policy, env_id: str, rooms: int, *, dataset: str, split: str = "train", num_envs: int = 1,
                            seed: int = EVAL_SEED_BASE, **options: Any) -> dict:
    """Run ``rooms`` rooms (episode seeds ``seed + i``) once per target; the summary and one record per pair.
    ``options``: ``runner.evaluate``'s ``execute_steps``, ``env_kwargs``, ``recorder`` and ``progress``."""
    unknown = sorted(set(options) - set(RUN_OPTIONS))
    if unknown:
        raise TypeError(f"counterfactual_evaluate() got unexpected options {unknown}; it takes {RUN_OPTIONS}")
    execute_steps, env_kwargs, recorder = (options.get(k) for k in RUN_OPTIONS[:3])
    progress = options.get("progress", True)
    if env_id not in TARGETED_ENVS:
        raise ConfigError("--env", env_id, "its instruction names no target among alternatives; --counterfactual "
                          f"runs {', '.join(TARGETED_ENVS)}")
    if isinstance(rooms, bool) or not isinstance(rooms, int) or rooms < 1:
        raise ConfigError("--episodes", rooms, "the number of rooms: at least 1")
    if seed < 0:
        raise ConfigError("--seed", seed, "at least 0")
    scope = target_scope(split)
    seeds = [seed + room for room in range(rooms)]
    with EvalEnvs(policy, env_id, min(num_envs, rooms * TARGETED_ENVS[env_id]), split=split,
                  execute_steps=execute_steps, env_kwargs=env_kwargs) as run:
        targets = [int(info["targets"]) for info in run.reset_infos(seeds, {"scope": scope})]
        episodes = [Episode(room_seed, {"target": k, "scope": scope}, {"room": room, "target": k})
                    for room, (room_seed, count) in enumerate(zip(seeds, targets, strict=True)) for k in range(count)]
        records = run.episodes(episodes, dataset=dataset, recorder=recorder, progress=progress)
    summary = counterfactual_summary(records, targets, split)
    summary.update(env=env_id, split=split, dataset=dataset, execute_steps=run.steps, seed=seed, scope=scope,
                   records=records)
    return summary


def counterfactual_summary(records: list[dict], targets: list[int], split: str = "train") -> dict:
    """Success over pairs (``summarize``'s keys), the blind bound, the rooms that reached 2+ targets, the failures'
    endings and the template/pair groups, from the per-pair records (each with ``room``) and each room's targets."""
    summary = summarize(records)
    rooms, pairs = len(targets), len(records)
    per_room = []
    for room, count in enumerate(targets):
        runs = [r for r in records if r["room"] == room]
        per_room.append({"room": room, "seed": runs[0]["seed"] if runs else None, "targets": count,
                         "successes": sum(r["success"] for r in runs),
                         "reached": sorted({r["reached"] for r in runs if r.get("reached")})})
    offering = sum(count >= 2 for count in targets)
    multi = sum(len(room["reached"]) >= 2 for room in per_room)
    template = "train template" if check_split(split) == "train" else "heldout template"
    groups = {}
    for heldout_pair in (False, True):
        group = [r for r in records if bool(r.get("heldout_pair")) == heldout_pair]
        if group:
            label = f"{template} and pair" if heldout_pair == (split == "heldout") else \
                f"{template}, {'heldout' if heldout_pair else 'train'} pair"
            groups[label] = {k: v for k, v in summarize(group).items() if k != "per_instruction"}
    summary.update(
        counterfactual=True, rooms=rooms, pairs=pairs,
        blind_bound=rooms / pairs if pairs else 0.0,
        blind_bound_per_room=float(np.mean([1 / c for c in targets])) if rooms else 0.0,
        reached_two_or_more={"rooms": multi, "share": multi / rooms if rooms else 0.0,
                             "ci95": list(wilson_interval(multi, rooms)), "rooms_offering": offering,
                             "of_offering": multi / offering if offering else 0.0},
        failures={ending: sum(1 for r in records if not r["success"] and r.get("at") == ending) for ending in ENDINGS},
        groups=groups, per_room=per_room,
    )
    return summary
