"""Loader throughput next to the tiny preset's training step, so their ratio is visible.

Prints JSON: samples/s of ``MixtureLoader`` (batch 16, a single-arm dataset with two camera
views of random-noise images, the worst case for PNG decoding) at 64x64 and 224x224 with 0, 1
and 2 worker processes (best of 3 runs), and samples/s of one training step (forward + backward + AdamW, bf16
autocast) of ``qwen-vla-tiny`` on batches from the same loader. ``loader_over_train`` > 1 means
the loader keeps up with training at that setting.

    .venv/bin/python bench/data.py [--batches 10]
"""

from __future__ import annotations

import argparse
import json
import tempfile
import textwrap
import time
from pathlib import Path

BATCH = 16


def make_mixture(root: Path, image_size: int) -> Path:
    from unified_vla.data.fake import write_fake_dataset

    folder = root / f"arm{image_size}"
    write_fake_dataset(folder, "franka", [40] * 6, image_size=image_size, seed=image_size)
    path = folder.parent / f"bench{image_size}.yaml"
    path.write_text(textwrap.dedent(f"""\
        name: bench{image_size}
        datasets:
          - {{path: {folder.name}, weight: 1.0, stages: [cpt]}}
        """))
    return path


def loader_rate(mixture, workers: int, batches: int) -> float:
    from unified_vla.data.loader import MixtureLoader

    """Best of 3 timed runs (the 2 cores are shared, so the best run is the least disturbed)."""
    loader = iter(MixtureLoader(mixture, batch_size=BATCH, num_workers=workers, seed=0))
    for _ in range(2):  # worker start-up and first decode
        next(loader)
    best = 0.0
    for _ in range(3):
        start = time.perf_counter()
        for _ in range(batches):
            next(loader)
        best = max(best, batches * BATCH / (time.perf_counter() - start))
    return best


def train_rate(mixture, steps: int) -> dict:
    """Samples/s of the tiny preset's training step on loader batches (None if models are absent)."""
    try:
        import torch

        from unified_vla.models.modeling import build_model
        from unified_vla.presets import get_preset
        from unified_vla.training.batches import batch_converter
    except ImportError as err:  # the models / training packages have not landed
        return {"samples_per_s": None, "note": f"not measured: {err}"}
    from unified_vla.data.loader import MixtureLoader

    preset = get_preset("qwen-vla-tiny")
    torch.manual_seed(0)
    model = build_model(preset)
    model.train()
    convert = batch_converter(model.processor(), 0)
    optimizer = torch.optim.AdamW([p for p in model.parameters() if p.requires_grad], lr=1e-4)
    batches = [convert(b) for _, b in zip(range(steps + 2), MixtureLoader(mixture, batch_size=BATCH, seed=0))]

    def step(batch):
        with torch.autocast("cpu", dtype=torch.bfloat16):
            loss, _ = model.compute_loss(batch)
        loss.backward()
        optimizer.step()
        optimizer.zero_grad(set_to_none=True)

    for batch in batches[:2]:
        step(batch)
    start = time.perf_counter()
    for batch in batches[2:]:
        step(batch)
    return {"samples_per_s": round(steps * BATCH / (time.perf_counter() - start), 1), "preset": preset.name,
            "image_size": preset.backbone.image_size, "note": "forward + backward + AdamW, bf16 autocast, batches pre-loaded"}


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--batches", type=int, default=10)
    parser.add_argument("--train-steps", type=int, default=5)
    args = parser.parse_args()

    import torch

    from unified_vla.data.loader import open_mixture

    results: dict = {"batch_size": BATCH, "torch_threads": torch.get_num_threads(), "loader_samples_per_s": {}}
    with tempfile.TemporaryDirectory() as tmp:
        mixtures = {}
        for size in (64, 224):
            path = make_mixture(Path(tmp), size)
            mixtures[size] = open_mixture(path, data_root=Path(tmp), horizon=16, action_dim=32, image_size=size)
            results["loader_samples_per_s"][f"{size}x{size}"] = {
                f"workers_{w}": round(loader_rate(mixtures[size], w, args.batches), 1) for w in (0, 1, 2)
            }
        # The tiny preset resizes to 64x64 itself; feed it the 64x64 data.
        results["train_step_qwen_vla_tiny"] = train_rate(mixtures[64], args.train_steps)
    train = results["train_step_qwen_vla_tiny"]["samples_per_s"]
    if train:
        results["loader_over_train"] = {
            size: {w: round(rate / train, 2) for w, rate in rates.items()}
            for size, rates in results["loader_samples_per_s"].items()
        }
    print(json.dumps(results, indent=2))


if __name__ == "__main__":
    main()
