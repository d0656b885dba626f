"""Does a MobileNav policy use the instruction and the image? Prints JSON.

Why: success alone cannot tell "drives badly" from "ignores which landmark is named". For each
of ``--rooms`` evaluation rooms, the first chunk is predicted once per landmark the room may name
(same image, same noise, only the instruction differs, via ``reset(options={"target": k})``) and
its first two turns (dtheta) are compared with the scripted expert's:

* ``within_room_turn_std``: spread of the policy's turn across instructions in one room (the
  expert's is ``expert_within_room_turn_std``, ~0.3 rad); ~0 means the instruction is ignored.
* ``turn_correlation``: correlation of the policy's and the expert's turns over all rows (uses
  the image at all?), ``within_room_turn_correlation`` the same after removing each room's mean.
* ``vl_exact``: with ``--vl N``, exact-match of the backbone's answers (teacher-forced argmax)
  to N fresh ego-view questions per kind (``unified_vla.envs.vl_scenes``); chance is about 1/3.

    .venv/bin/python diagnostics/grounding.py runs/nav --rooms 30 --vl 150 [--dataset NAME]
"""

from __future__ import annotations

import argparse
import json
from collections import defaultdict

import numpy as np
import torch


def instruction_sensitivity(policy, dataset: str, rooms: int, samples: int = 8, seed: int = 2_000_000) -> dict:
    from unified_vla.envs.experts import MobileNavExpert
    from unified_vla.envs.mobile_nav import INSTRUCTIONS, MobileNavEnv

    env = MobileNavEnv()
    expert = MobileNavExpert(env)
    rows = []  # (room, expert turn, policy turn)
    for room in range(rooms):
        env.reset(seed=seed + room)
        allowed = [i for i, lm in enumerate(env.landmarks) if INSTRUCTIONS.allows("train", (lm["colour"], lm["kind"]))]
        for k in range(len(allowed)):
            obs, _ = env.reset(seed=seed + room, options={"target": k})
            state = env.privileged()
            first = expert.rule(state)
            second = expert.rule(expert.predict(state, first))
            torch.manual_seed(0)  # the same flow noise for every instruction of the room
            chunks = policy.predict_batch([{"embodiment": "sim_base", "dataset": dataset, "instruction": obs["instruction"],
                                            "images": obs["images"]}] * samples)
            rows.append((room, float(first[2] + second[2]), float(np.mean([c[:2, 2].sum() for c in chunks]))))
    env.close()
    rows = np.array(rows)
    room_mean = {r: rows[rows[:, 0] == r, 1:].mean(axis=0) for r in np.unique(rows[:, 0])}
    centred = rows[:, 1:] - np.array([room_mean[r] for r in rows[:, 0]])
    return {
        "rows": len(rows),
        "turn_correlation": float(np.corrcoef(rows[:, 1], rows[:, 2])[0, 1]),
        "within_room_turn_correlation": float(np.corrcoef(centred[:, 0], centred[:, 1])[0, 1]),
        "expert_within_room_turn_std": float(centred[:, 0].std()),
        "within_room_turn_std": float(centred[:, 1].std()),
    }


def vl_exact_match(policy, per_kind: int, seed: int = 99) -> dict:
    from unified_vla.envs.vl_scenes import NAV_VL_KINDS, mobile_nav_samples
    from unified_vla.models.processing import VLASample

    model, processor = policy.model, policy.processor
    rows = list(mobile_nav_samples(per_kind * len(NAV_VL_KINDS), seed=seed))
    exact = defaultdict(list)
    for start in range(0, len(rows), 25):
        chunk = rows[start : start + 25]
        batch = processor([VLASample(None, r["question"], list(zip(r["views"], r["images"])), answer=r["answer"])
                           for r in chunk])
        with torch.no_grad():
            context = model.prepare_context(batch, use_cache=False)
            hidden, _ = model.context_states(context)
            predicted = model.vlm.lm_head(hidden)[:, :-1].argmax(-1)  # [B, T-1]
        labels = batch["labels"][:, 1:]
        for row, guess, label in zip(chunk, predicted, labels, strict=True):
            answer = label != -100
            exact[row["kind"]].append(bool((guess[answer] == label[answer]).all()))
    return {kind: float(np.mean(v)) for kind, v in exact.items()}


def main() -> None:
    from unified_vla.policy import dataset_for_embodiment, load_policy

    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("checkpoint")
    parser.add_argument("--rooms", type=int, default=30)
    parser.add_argument("--vl", type=int, default=0, help="VL questions per kind (0: skip)")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--dataset", default=None, help="whose normalisation to use, when the checkpoint has several sim_base datasets")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    policy, meta, stats = load_policy(args.checkpoint)
    dataset = dataset_for_embodiment(stats, "sim_base", args.dataset)
    out = {"checkpoint": args.checkpoint, "preset": meta.lineage.preset, "step": meta.step,
           **instruction_sensitivity(policy, dataset, args.rooms)}
    if args.vl:
        out["vl_exact"] = vl_exact_match(policy, args.vl)
    print(json.dumps(out))


if __name__ == "__main__":
    main()
