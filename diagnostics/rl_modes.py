"""Which landmark does each sampled first chunk head to? Prints JSON (MobileNav, one or more checkpoints).

Why: closed-loop success mixes the choice of *where* to go with *how* to drive there, and 50-100
episodes move by +-10 points on noise alone. On MobileNav nearly every failure is a drive to the
wrong landmark, and in a flow policy that choice is made by the initial noise and the context. This
bench samples ``--samples`` first chunks per start frame (evaluation seeds, ``EVAL_SEED_BASE + i``),
integrates each chunk's waypoints in the robot frame, and calls the landmark whose bearing is nearest
the chunk's end point its choice. Per checkpoint:

* ``toward_target``: the share of sampled first chunks heading to the named landmark (what RL must raise);
* ``majority_correct``: the share of frames whose most-sampled choice is the named landmark;
* ``top_choice_share``: how peaked each frame's choice is (1/3 = uniform, 1 = one mode): RL that only
  sharpens raises this without raising ``toward_target``;
* ``toward_target_hist``: frames binned by their ``toward_target`` (bins 0, (0, .25), [.25, .5),
  [.5, .75), [.75, 1), 1): frames in the middle bins are those a sharpening RL can win.

    .venv/bin/python diagnostics/rl_modes.py runs/nav/sft runs/nav/rl [--frames 40] [--samples 16]
"""

from __future__ import annotations

import argparse
import json

import numpy as np
import torch

BINS = [0.0, 1e-9, 0.25, 0.5, 0.75, 1.0 - 1e-9, 1.0 + 1e-9]


def chunk_bearing(chunk: np.ndarray) -> float:
    """The bearing (rad, robot frame) of a chunk's end point: its (dx, dy, dtheta) waypoints integrated."""
    x = y = heading = 0.0
    for dx, dy, dtheta in chunk[:, :3]:
        x += np.cos(heading) * dx - np.sin(heading) * dy
        y += np.sin(heading) * dx + np.cos(heading) * dy
        heading += dtheta
    return float(np.arctan2(y, x))


def score(checkpoint: str, frames: int, samples: int, seed: int) -> dict:
    import gymnasium as gym

    from unified_vla.envs.mobile_nav import wrap_angle
    from unified_vla.envs.registration import register_all
    from unified_vla.evaluation.runner import EVAL_SEED_BASE
    from unified_vla.policy import dataset_for_embodiment, load_policy

    register_all()
    policy, _, stats = load_policy(checkpoint)
    env = gym.make("uvla/MobileNav-v0").unwrapped
    dataset = dataset_for_embodiment(stats, env.embodiment_name, None)
    toward, top_share = [], []
    torch.manual_seed(seed)
    for frame in range(frames):
        obs, _ = env.reset(seed=EVAL_SEED_BASE + frame)
        x, y, yaw = env.pose()
        bearings = [float(np.arctan2(m["xy"][1] - y, m["xy"][0] - x) - yaw) for m in env.landmarks]
        observation = {"embodiment": env.embodiment_name, "dataset": dataset, "instruction": obs["instruction"],
                       "images": dict(obs["images"]), "state": obs["state"]}
        chunks = policy.predict_batch([observation] * samples)  # [samples] x [H, c] native
        choices = [int(np.argmin([abs(wrap_angle(chunk_bearing(np.asarray(c)) - b)) for b in bearings])) for c in chunks]
        toward.append(float(np.mean([c == env.target for c in choices])))
        top_share.append(float(np.bincount(choices, minlength=len(bearings)).max() / samples))
    env.close()
    return {"checkpoint": checkpoint, "frames": frames, "samples": samples,
            "toward_target": float(np.mean(toward)),
            "majority_correct": float(np.mean([t > 0.5 for t in toward])),
            "top_choice_share": float(np.mean(top_share)),
            "toward_target_hist": np.histogram(toward, bins=BINS)[0].tolist()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("checkpoints", nargs="+", help="checkpoint or run folders (a run: its newest checkpoint)")
    parser.add_argument("--frames", type=int, default=40, help="start frames (evaluation seeds from EVAL_SEED_BASE)")
    parser.add_argument("--samples", type=int, default=16, help="first chunks sampled per frame")
    parser.add_argument("--seed", type=int, default=0, help="torch seed of the flow noise")
    args = parser.parse_args()
    torch.set_num_threads(1)
    print(json.dumps([score(c, args.frames, args.samples, args.seed) for c in args.checkpoints], indent=2))


if __name__ == "__main__":
    main()
