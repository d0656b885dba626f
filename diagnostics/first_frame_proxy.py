"""Does the flow policy learn what the first chunk depends on, on the frames where it matters? Prints JSON.

Why: a closed-loop run takes an hour and most of its frames come after the decision is made.
This proxy trains the real model with its real loss (``compute_loss``) on *start* frames only and,
every ``--eval-every`` steps, samples the first chunk on fresh scenes with one shared noise.

``--env nav`` (MobileNav): one random target per room, the expert's 8-step chunk scaled by the
waypoint bound; evaluated for every allowed target of fresh rooms. ``within_room_correlation`` /
``turn_spread`` compare the policy's first two turns with the expert's after removing each room's
mean (the expert's spread is ``expert_turn_spread``; ~0 means the instruction is ignored).

``--env tabletop`` (TabletopPickPlace, both views): the expert's 16-step plan, positions scaled by
the per-step bound, gripper to [-1, 1]. What the first chunk needs is where the named cube is
relative to the hand: ``xy_correlation`` (mean over x and y) / ``xy_rmse_cm`` compare the policy's summed xy motion
over the first 8 steps with the expert's, ``toward_target`` is the share of layouts whose predicted
end point is nearer the named cube than the other one (0.5 = blind), ``midpoint_correlation`` the
same correlation with the motion to the midpoint of the two cubes (higher than ``xy_correlation``:
it localises the cubes but not the named one), ``mean_only_rmse_cm`` what predicting the mean
motion scores.

    .venv/bin/python diagnostics/first_frame_proxy.py --steps 800 [--set flow.noise_samples=1 ...]
    .venv/bin/python diagnostics/first_frame_proxy.py --env tabletop --steps 1000

``--checkpoint RUN_OR_CHECKPOINT`` trains nothing: it scores a stage checkpoint's first tabletop
chunk (native units, through its ``Policy``) on ``--test-rooms`` layouts from ``--first-layout``
(default fresh ones; 0 = the layouts ``uvla collect --seed 0`` trained it on).

    .venv/bin/python diagnostics/first_frame_proxy.py --env tabletop --checkpoint runs/tab --test-rooms 100 [--first-layout 0]
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np
import torch
import yaml

CHUNK_STEPS = 8
TABLETOP_CHUNK = 16
TABLETOP_SCORED_STEPS = 8  # the steps a receding-horizon eval executes of each chunk
FRESH_LAYOUTS = 10_000_000  # first seed of the scored rooms / layouts: never a training one


def start_frames(first_seed: int, rooms: int, every_target: bool) -> list[dict]:
    """``{room, image, instruction, chunk [8, 3]}``: one random allowed target per room, or all of them."""
    from unified_vla.envs.experts import MobileNavExpert
    from unified_vla.envs.mobile_nav import INSTRUCTIONS, MAX_WAYPOINT, MobileNavEnv

    env = MobileNavEnv()
    expert = MobileNavExpert(env, chunk_size=CHUNK_STEPS)
    rng = np.random.default_rng(first_seed)
    rows = []
    for room in range(first_seed, first_seed + rooms):
        env.reset(seed=room)
        allowed = sum(INSTRUCTIONS.allows("train", (lm["colour"], lm["kind"])) for lm in env.landmarks)
        for target in range(allowed) if every_target else [int(rng.integers(allowed))]:
            obs, _ = env.reset(seed=room, options={"target": target})
            rows.append({"room": room, "image": obs["images"]["ego"], "instruction": obs["instruction"],
                         "chunk": expert.act() / MAX_WAYPOINT})
    env.close()
    return rows


def tabletop_start_frames(first_seed: int, layouts: int) -> list[dict]:
    """``{room, images, instruction, chunk [16, 4], hand, cube, other}`` at each layout's reset."""
    from unified_vla.envs.experts import TabletopExpert
    from unified_vla.envs.tabletop import MAX_DELTA, TabletopPickPlaceEnv

    env = TabletopPickPlaceEnv()
    expert = TabletopExpert(env, chunk_size=TABLETOP_CHUNK)
    rows = []
    for layout in range(first_seed, first_seed + layouts):
        obs, _ = env.reset(seed=layout)
        plan = expert.act()  # [16, 4]: dx, dy, dz in m, gripper in [0, 1]
        chunk = np.concatenate([plan[:, :3] / MAX_DELTA, 2.0 * plan[:, 3:] - 1.0], axis=1)
        rows.append({"room": layout, "images": list(obs["images"].items()), "instruction": obs["instruction"],
                     "chunk": chunk.astype(np.float32), "hand": env.hand_position()[:2].copy(),
                     "cube": env.cube_position("cube_a")[:2], "other": env.cube_position("cube_b")[:2]})
    env.close()
    return rows


def tabletop_sample(row: dict, horizon: int, width: int, with_actions: bool = True):
    from unified_vla.models.processing import VLASample

    actions = np.zeros((horizon, width), np.float32)
    actions[:TABLETOP_CHUNK, :4] = row["chunk"]
    mask = np.zeros((horizon, width), bool)
    mask[:TABLETOP_CHUNK, :4] = True
    return VLASample("sim_arm", row["instruction"], row["images"],
                     actions=actions if with_actions else None, action_mask=mask)


def reach_agreement(predicted: np.ndarray, rows: list[dict]) -> dict:
    """Predicted vs expert summed xy motion ([N, 2] m) over the scored steps, and which cube it heads for."""
    from unified_vla.envs.tabletop import MAX_DELTA

    expert = np.array([r["chunk"][:TABLETOP_SCORED_STEPS, :2].sum(0) * MAX_DELTA for r in rows])  # [N, 2]
    hand, cube, other = (np.array([r[key] for r in rows]) for key in ("hand", "cube", "other"))  # [N, 2] each
    end = hand + predicted
    to_target, to_other = np.linalg.norm(end - cube, axis=1), np.linalg.norm(end - other, axis=1)
    rmse = lambda error: round(float(np.sqrt((error ** 2).sum(1).mean())) * 100, 2)  # noqa: E731  (cm)
    midpoint = (cube + other) / 2 - hand

    def correlation(a, b):
        return round(float(np.mean([np.corrcoef(a[:, i], b[:, i])[0, 1] for i in range(2)])), 3)

    return {"xy_correlation": correlation(predicted, expert),
            "midpoint_correlation": correlation(predicted, midpoint),  # > xy_correlation: it finds cubes, not the named one
            "xy_rmse_cm": rmse(predicted - expert), "mean_only_rmse_cm": rmse(expert - expert.mean(0)),
            "toward_target": round(float((to_target < to_other).mean()), 3),
            "predicted_motion_cm": round(float(np.linalg.norm(predicted, axis=1).mean()) * 100, 2),
            "expert_motion_cm": round(float(np.linalg.norm(expert, axis=1).mean()) * 100, 2)}


def to_sample(row: dict, horizon: int, width: int, with_actions: bool = True):
    from unified_vla.models.processing import VLASample

    actions = np.zeros((horizon, width), np.float32)
    actions[:CHUNK_STEPS, :3] = row["chunk"]
    mask = np.zeros((horizon, width), bool)
    mask[:CHUNK_STEPS, [0, 2]] = True  # dx and dtheta (the expert never strafes)
    return VLASample("sim_base", row["instruction"], [("ego", row["image"])],
                     actions=actions if with_actions else None, action_mask=mask)


def turn_agreement(predicted: np.ndarray, expert: np.ndarray, rooms: np.ndarray) -> dict:
    """Correlation of the turns over all rows and within rooms, and the within-room spreads."""
    def centred(values):
        return values - np.array([values[rooms == r].mean() for r in rooms])

    return {"correlation": round(float(np.corrcoef(predicted, expert)[0, 1]), 3),
            "within_room_correlation": round(float(np.corrcoef(centred(predicted), centred(expert))[0, 1]), 3),
            "turn_spread": round(float(centred(predicted).std()), 3),
            "expert_turn_spread": round(float(centred(expert).std()), 3)}


def checkpoint_reach(policy, embodiment: str, dataset: str, rows: list[dict]) -> dict:
    """``reach_agreement`` of a trained policy's own first chunks (one sampled chunk a layout)."""
    reaches = [policy.predict({"embodiment": embodiment, "dataset": dataset, "instruction": r["instruction"],
                               "images": dict(r["images"])})[:TABLETOP_SCORED_STEPS, :2].sum(0) for r in rows]  # [2] m each
    return reach_agreement(np.array(reaches), rows)


def main() -> None:
    from unified_vla.models.modeling import build_model
    from unified_vla.presets import get_preset

    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--env", choices=("nav", "tabletop"), default="nav")
    parser.add_argument("--preset", default="qwen-vla-tiny")
    parser.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE", help="preset override (repeatable)")
    parser.add_argument("--steps", type=int, default=800)
    parser.add_argument("--batch-size", type=int, default=32)
    parser.add_argument("--lr", type=float, default=1e-3)
    parser.add_argument("--rooms", type=int, default=6000, help="training rooms / tabletop layouts")
    parser.add_argument("--paired", action="store_true", help="nav: train on every allowed target of each room")
    parser.add_argument("--room-batches", action="store_true",
                        help="with --paired: each batch holds whole rooms (every target of a room together)")
    parser.add_argument("--test-rooms", type=int, default=60)
    parser.add_argument("--eval-every", type=int, default=100)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--checkpoint", help="score this tabletop run / checkpoint instead of training (see above)")
    parser.add_argument("--first-layout", type=int, default=FRESH_LAYOUTS, help="first scored layout seed")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    if args.checkpoint:
        from unified_vla.policy import dataset_for_embodiment, load_policy
        from unified_vla.envs.registration import suite_spec

        if args.env != "tabletop":
            parser.error("--checkpoint scores tabletop checkpoints (navigation has diagnostics/grounding.py)")
        policy, meta, stats = load_policy(args.checkpoint)
        embodiment = suite_spec("uvla/TabletopPickPlace-v0").embodiment
        dataset = dataset_for_embodiment(stats, embodiment, None)
        rows = tabletop_start_frames(args.first_layout, args.test_rooms)
        print(json.dumps({"checkpoint": args.checkpoint, "step": meta.step, "first_layout": args.first_layout,
                          "layouts": args.test_rooms, **checkpoint_reach(policy, embodiment, dataset, rows)}))
        return
    overrides = {k: yaml.safe_load(v) for k, v in (item.split("=", 1) for item in args.set)}
    model = build_model(get_preset(args.preset, overrides or None))
    processor = model.processor()
    h, k = model.preset.action.horizon, model.preset.action.action_dim
    tabletop = args.env == "tabletop"
    if tabletop:
        train, test = tabletop_start_frames(0, args.rooms), tabletop_start_frames(FRESH_LAYOUTS, args.test_rooms)
        make_sample = tabletop_sample
    else:
        train = start_frames(0, args.rooms, every_target=args.paired)
        test = start_frames(FRESH_LAYOUTS, args.test_rooms, every_target=True)
        make_sample = to_sample
    optimizer = torch.optim.AdamW(model.parameters(), lr=args.lr, weight_decay=0.01)
    warmup = torch.optim.lr_scheduler.LambdaLR(optimizer, lambda s: min(1.0, (s + 1) / 50))
    rng = np.random.default_rng(0)

    def evaluate() -> dict:
        model.eval()
        noise = torch.randn((1, h, k), generator=torch.Generator().manual_seed(0))
        turns, reaches = [], []
        with torch.no_grad():
            for i in range(0, len(test), 60):
                rows = test[i : i + 60]
                batch = processor([make_sample(r, h, k, with_actions=False) for r in rows])
                chunk = model.sample_actions(batch, noise=noise.expand(len(rows), h, k).contiguous())
                turns += chunk[:, :2, 2].sum(1).tolist()
                reaches += chunk[:, :TABLETOP_SCORED_STEPS, :2].sum(1).tolist()
        model.train()
        if tabletop:
            from unified_vla.envs.tabletop import MAX_DELTA

            return reach_agreement(np.array(reaches) * MAX_DELTA, test)
        expert = np.array([r["chunk"][:2, 2].sum() for r in test])
        return turn_agreement(np.array(turns), expert, np.array([r["room"] for r in test]))

    by_room: list[list[dict]] = []
    for row in train:
        if not by_room or by_room[-1][0]["room"] != row["room"]:
            by_room.append([])
        by_room[-1].append(row)
    history, losses, started = [], [], time.perf_counter()
    for step in range(1, args.steps + 1):
        if args.room_batches:
            rows = []
            while len(rows) < args.batch_size:
                rows += by_room[int(rng.integers(len(by_room)))]
            rows = rows[: args.batch_size]
        else:
            rows = [train[j] for j in rng.integers(len(train), size=args.batch_size)]
        loss, _ = model.compute_loss(processor([make_sample(r, h, k) for r in rows]))
        optimizer.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
        optimizer.step()
        warmup.step()
        losses.append(float(loss.detach()))
        if step % args.eval_every == 0 or step == args.steps:
            history.append({"step": step, "loss": round(float(np.mean(losses[-args.eval_every:])), 4), **evaluate()})
            print(json.dumps(history[-1]), file=sys.stderr, flush=True)  # progress; the result is stdout's JSON
    print(json.dumps({"env": args.env, "preset": args.preset, "overrides": overrides, "steps": args.steps, "batch_size": args.batch_size,
                      "lr": args.lr, "rooms": args.rooms, "paired": args.paired, "room_batches": args.room_batches, "history": history,
                      "seconds": round(time.perf_counter() - started, 1)}))


if __name__ == "__main__":
    main()
