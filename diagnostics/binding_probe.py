"""Can a readout of the tiny VLM tell which way the named landmark is? Prints JSON.

Why: closed-loop success cannot say *where* grounding breaks. This supervised probe isolates it:
one MobileNav ego view at the start pose plus the instruction -> is the named landmark to the
left, ahead or right (3 classes by its bearing, +-0.25 rad), trained with cross-entropy on a
fixed set of rooms and scored on fresh ones. Readouts (``--readout``):

* ``cnn``: a small CNN whose features are FiLM-ed by the instruction's words (the reference).
* ``last`` / ``mean``: a linear head on the VLM's last token / the mean of its states.
* ``flat``: a linear head on the VLM's visual-token states flattened (a token's slot = its cell).
* ``gate``: the expert's spatial readout, ``Linear(mean_j G[j] * h_j)``, then a linear head.

Measured (README, Results): cnn 97% at 600 steps, flat 96.5% and gate 87.5% at 1000, last and
mean stay at the majority class (~41-45%) through 3000.

    .venv/bin/python diagnostics/binding_probe.py --readout gate --steps 1000
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

AHEAD_HALF_ANGLE = 0.25  # rad: |bearing| below this is "ahead"
DIRECTIONS = ("left", "ahead", "right")


def bearing_class(bearing: float) -> int:
    """0 left (positive bearing, y is left), 1 ahead, 2 right."""
    return 0 if bearing > AHEAD_HALF_ANGLE else (1 if bearing > -AHEAD_HALF_ANGLE else 2)


def start_rooms(count: int, first_seed: int) -> list[dict]:
    """``{image, instruction, label}`` per room, the target drawn at random among those allowed."""
    from unified_vla.envs.mobile_nav import MobileNavEnv, wrap_angle

    env = MobileNavEnv()
    rng = np.random.default_rng(first_seed)
    rows = []
    for seed in range(first_seed, first_seed + count):
        obs, _ = env.reset(seed=seed, options={"target": int(rng.integers(3))})
        x, y, yaw = env.pose()
        gx, gy = env.goal_xy()
        bearing = wrap_angle(float(np.arctan2(gy - y, gx - x)) - yaw)
        rows.append({"image": obs["images"]["ego"], "instruction": obs["instruction"], "label": bearing_class(bearing)})
    env.close()
    return rows


class FiLMCNN(nn.Module):
    def __init__(self, words: list[str]) -> None:
        super().__init__()
        self.vocab = {w: i for i, w in enumerate(words)}
        self.words = nn.EmbeddingBag(len(words), 64)
        self.convs = nn.Sequential(nn.Conv2d(3, 32, 5, 2, 2), nn.ReLU(), nn.Conv2d(32, 64, 3, 2, 1), nn.ReLU(),
                                   nn.Conv2d(64, 64, 3, 2, 1))
        self.film = nn.Linear(64, 128)
        self.head = nn.Linear(64 * 8 * 8, 3)

    def forward(self, rows: list[dict]) -> torch.Tensor:
        x = torch.from_numpy(np.stack([r["image"] for r in rows])).permute(0, 3, 1, 2).float() / 127.5 - 1
        x = self.convs(x)  # [B, 64, 8, 8]
        ids = [torch.tensor([self.vocab[w] for w in r["instruction"].split()]) for r in rows]
        offsets = torch.tensor([0] + [len(i) for i in ids[:-1]]).cumsum(0)
        scale, shift = self.film(self.words(torch.cat(ids), offsets)).chunk(2, dim=-1)  # [B, 64] each
        return self.head(F.relu(x * (1 + scale[..., None, None]) + shift[..., None, None]).flatten(1))


class VLMReadout(nn.Module):
    def __init__(self, readout: str) -> None:
        super().__init__()
        from unified_vla.models.configuration import visual_tokens_per_image
        from unified_vla.models.modeling import build_model
        from unified_vla.presets import get_preset

        preset = get_preset("qwen-vla-tiny")
        model = build_model(preset)
        self.vlm, self.processor, self.readout = model.vlm, model.processor(), readout
        width, cells = self.vlm.config.text_config.hidden_size, visual_tokens_per_image(preset)
        self.cells = cells
        self.gate = nn.Parameter(torch.randn(cells, width))  # as the expert's readout_gate
        self.gate_proj = nn.Linear(width, width)
        self.head = nn.Linear(width * cells if readout == "flat" else width, 3)

    def forward(self, rows: list[dict]) -> torch.Tensor:
        from unified_vla.models.processing import VLASample

        batch = self.processor([VLASample("sim_base", r["instruction"], [("ego", r["image"])]) for r in rows])
        kwargs = {k: batch[k] for k in ("pixel_values", "image_grid_thw", "mm_token_type_ids")}
        hidden = self.vlm.model(input_ids=batch["input_ids"], attention_mask=batch["attention_mask"],
                                use_cache=False, **kwargs).last_hidden_state  # [B, T, d]
        valid = batch["attention_mask"].bool()
        visual = hidden[batch["mm_token_type_ids"].bool()].view(len(rows), self.cells, -1)  # [B, N, d]
        if self.readout == "last":
            return self.head(hidden[torch.arange(len(rows)), valid.sum(1) - 1])
        if self.readout == "mean":
            return self.head((hidden * valid[..., None]).sum(1) / valid.sum(1, keepdim=True))
        if self.readout == "flat":
            return self.head(visual.flatten(1))
        return self.head(self.gate_proj((self.gate * visual).mean(1)))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--readout", choices=["cnn", "last", "mean", "flat", "gate"], default="gate")
    parser.add_argument("--steps", type=int, default=1000)
    parser.add_argument("--batch-size", type=int, default=16)
    parser.add_argument("--lr", type=float, default=1e-3)
    parser.add_argument("--rooms", type=int, default=4000)
    parser.add_argument("--test-rooms", type=int, default=400)
    parser.add_argument("--eval-every", type=int, default=100)
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    train, test = start_rooms(args.rooms, 0), start_rooms(args.test_rooms, 10_000_000)
    if args.readout == "cnn":
        net: nn.Module = FiLMCNN(sorted({w for r in train + test for w in r["instruction"].split()}))
    else:
        net = VLMReadout(args.readout)
    optimizer = torch.optim.AdamW(net.parameters(), lr=args.lr, weight_decay=0.01)
    rng = np.random.default_rng(0)

    def accuracy() -> float:
        net.eval()
        with torch.no_grad():
            hits = [int(net(test[i : i + 50]).argmax(-1).eq(torch.tensor([r["label"] for r in test[i : i + 50]])).sum())
                    for i in range(0, len(test), 50)]
        net.train()
        return sum(hits) / len(test)

    history, started = [], time.perf_counter()
    for step in range(1, args.steps + 1):
        rows = [train[j] for j in rng.integers(len(train), size=args.batch_size)]
        loss = F.cross_entropy(net(rows), torch.tensor([r["label"] for r in rows]))
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        if step % args.eval_every == 0 or step == args.steps:
            history.append({"step": step, "loss": round(float(loss.detach()), 4), "test_accuracy": accuracy()})
    majority = max(np.bincount([r["label"] for r in test], minlength=3)) / len(test)
    print(json.dumps({"readout": args.readout, "steps": args.steps, "batch_size": args.batch_size, "lr": args.lr,
                      "rooms": args.rooms, "majority_class": majority, "history": history,
                      "seconds": round(time.perf_counter() - started, 1)}))


if __name__ == "__main__":
    main()
