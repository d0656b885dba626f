"""Model throughput on this machine: training steps/s (fp32 vs bf16 autocast) and sampling latency.

    .venv/bin/python bench/models.py                       # tiny presets, batch 8
    .venv/bin/python bench/models.py --presets qwen-vla-small pi0-small --steps 5

Prints one JSON object. Each training step is forward + backward + AdamW on one fixed
mixed-embodiment batch (``unified_vla.models.fake``), with images unless ``--text-only``;
sampling is one chunk for the whole batch (prefix / context computed once, default Euler steps).
The first ``--warmup`` steps are not timed. Numbers on a shared CPU vary run to run: report the
median and the spread, never assert on them.
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import time
from contextlib import nullcontext

import torch

from unified_vla.models.fake import fake_samples
from unified_vla.models.modeling import build_model
from unified_vla.presets import get_preset


def time_training(name: str, batch_size: int, steps: int, warmup: int, bf16: bool, images: bool) -> dict:
    torch.manual_seed(0)
    model = build_model(get_preset(name)).train()
    batch = model.processor()(fake_samples(model.preset, batch_size, seed=0, images=images))
    optimizer = torch.optim.AdamW(model.parameters(), lr=1e-4)
    autocast = torch.autocast("cpu", dtype=torch.bfloat16) if bf16 else nullcontext()
    times = []
    for i in range(warmup + steps):
        start = time.perf_counter()
        with autocast:
            loss, _ = model.compute_loss(batch)
        loss.backward()
        optimizer.step()
        optimizer.zero_grad(set_to_none=True)
        if i >= warmup:
            times.append(time.perf_counter() - start)
    model.eval()
    sample_times = []
    with torch.no_grad(), autocast:
        for i in range(warmup + 3):
            start = time.perf_counter()
            model.sample_actions(batch)
            if i >= warmup:
                sample_times.append(time.perf_counter() - start)
    median = statistics.median(times)
    return {
        "step_s_median": round(median, 4),
        "step_s_min": round(min(times), 4),
        "step_s_max": round(max(times), 4),
        "steps_per_s": round(1.0 / median, 2),
        "sample_chunk_s_median": round(statistics.median(sample_times), 4),
        "parameters": sum(p.numel() for p in model.parameters()),
        "tokens_per_sample": int(batch["attention_mask"].sum(1).float().mean()),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--presets", nargs="+", default=["qwen-vla-tiny", "pi0-tiny"])
    parser.add_argument("--batch-size", type=int, default=8)
    parser.add_argument("--steps", type=int, default=10)
    parser.add_argument("--warmup", type=int, default=2)
    parser.add_argument("--text-only", action="store_true", help="T2A-style batches without images")
    parser.add_argument("--threads", type=int, default=None,
                        help="intra-op threads (default: torch's); on a shared CPU 1 is often faster for tiny sizes")
    args = parser.parse_args()
    if args.threads is not None:
        torch.set_num_threads(args.threads)
    results = {}
    for name in args.presets:
        results[name] = {
            precision: time_training(name, args.batch_size, args.steps, args.warmup, precision == "bf16_autocast",
                                     not args.text_only)
            for precision in ("fp32", "bf16_autocast")
        }
    print(json.dumps({
        "benchmark": "models",
        "batch_size": args.batch_size,
        "images": not args.text_only,
        "torch": torch.__version__,
        "threads": torch.get_num_threads(),
        "machine": platform.processor() or platform.machine(),
        "results": results,
    }, indent=2))


if __name__ == "__main__":
    main()
