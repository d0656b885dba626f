"""The lean data path (issue 17, part 4): what batch conversion costs, and where it runs.

Prints JSON, all from one process so the ratios compare like with like on a shared machine:

- ``convert_ms_per_batch``: the trainer's old job, data batch -> model batch (processor + seeded
  flow noise) for a batch of 32 in the calling process, with the embodiment cache disabled
  (every sample re-parses its prompt YAML and rescans ``prompts/``, as before) and enabled;
  best and median of interleaved rounds, wall and CPU time.
- ``prompt_lookup_us``: one ``load_embodiment(name)`` and one ``embodiment_files()`` call.
- ``trainer_ms_per_batch``: the training loop's process, per batch of 32 of ``qwen-vla-tiny``
  (fp32, 1 intra-op thread, forward + backward + AdamW on ``MixtureLoader.stream(convert)``),
  with ``num_workers`` 0 (conversion in the trainer) and 2 (conversion in the workers):
  ``data_wall`` is the time blocked in ``next()``, ``step_wall`` the whole iteration and
  ``trainer_cpu`` the CPU time of the trainer's process alone (workers excluded).

The data: two fake LeRobot datasets (``sim_arm`` with its cameras, ``sim_base``) at the preset's
64 x 64 image size, written with ``unified_vla.data.fake`` into a temporary folder.

    .venv/bin/python bench/data_path.py [--rounds 5] [--steps 6]
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import textwrap
import time
from contextlib import nullcontext
from pathlib import Path

BATCH = 32


def make_mixture(root: Path, image_size: int) -> Path:
    from unified_vla.data.fake import write_fake_dataset

    write_fake_dataset(root / "arm", "sim_arm", [40] * 4, image_size=image_size, seed=0)
    write_fake_dataset(root / "nav", "sim_base", [40] * 4, image_size=image_size, seed=1)
    path = root / "bench.yaml"
    path.write_text(textwrap.dedent("""\
        name: bench
        datasets:
          - {path: arm, weight: 1, stages: [cpt]}
          - {path: nav, weight: 1, stages: [cpt]}
        """))
    return path


def _summary(values: list[float]) -> dict:
    return {"best": round(min(values), 2), "median": round(statistics.median(values), 2)}


def convert_cost(convert, batches: list[dict], rounds: int) -> dict:
    """ms per batch of conversion in this process, cache off vs on, rounds interleaved."""
    from unified_vla.embodiment import clear_embodiment_cache, embodiment_cache_disabled

    timings: dict[str, dict[str, list[float]]] = {k: {"wall": [], "cpu": []} for k in ("uncached", "cached")}
    clear_embodiment_cache()
    convert(batches[0])  # warm: imports, the cache's first parse
    for _ in range(rounds):
        for mode in ("uncached", "cached"):
            with embodiment_cache_disabled() if mode == "uncached" else nullcontext():
                wall, cpu = time.perf_counter(), time.process_time()
                for batch in batches:
                    convert(batch)
                timings[mode]["wall"].append((time.perf_counter() - wall) * 1000 / len(batches))
                timings[mode]["cpu"].append((time.process_time() - cpu) * 1000 / len(batches))
    out = {mode: {clock: _summary(v) for clock, v in t.items()} for mode, t in timings.items()}
    out["speedup_median_cpu"] = round(
        statistics.median(timings["uncached"]["cpu"]) / statistics.median(timings["cached"]["cpu"]), 2)
    return out


def lookup_cost(repeats: int = 300) -> dict:
    from unified_vla.embodiment import embodiment_cache_disabled, embodiment_files, load_embodiment

    out = {}
    for mode in ("uncached", "cached"):
        with embodiment_cache_disabled() if mode == "uncached" else nullcontext():
            load_embodiment("sim_arm")
            start = time.perf_counter()
            for _ in range(repeats):
                load_embodiment("sim_arm")
            load_us = (time.perf_counter() - start) * 1e6 / repeats
            start = time.perf_counter()
            for _ in range(repeats):
                embodiment_files()
            files_us = (time.perf_counter() - start) * 1e6 / repeats
        out[mode] = {"load_embodiment": round(load_us, 1), "embodiment_files": round(files_us, 1)}
    return out


def trainer_cost(mixture, model, convert, workers: int, steps: int) -> dict:
    """Per batch in the trainer's process: blocked in next(), the whole step, its own CPU time."""
    import torch

    from unified_vla.data.loader import MixtureLoader

    optimizer = torch.optim.AdamW([p for p in model.parameters() if p.requires_grad], lr=1e-4)
    stream = MixtureLoader(mixture, batch_size=BATCH, num_workers=workers, seed=0).stream(convert)

    def step(batch):
        loss, _ = model.compute_loss(batch)
        loss.backward()
        optimizer.step()
        optimizer.zero_grad(set_to_none=True)

    for _ in range(2):  # worker start-up, first allocations
        step(next(stream))
    data = 0.0
    wall, cpu = time.perf_counter(), time.process_time()
    for _ in range(steps):
        fetch = time.perf_counter()
        batch = next(stream)
        data += time.perf_counter() - fetch
        step(batch)
    wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
    del stream  # stops the workers
    return {"data_wall": data * 1000 / steps, "step_wall": wall * 1000 / steps, "trainer_cpu": cpu * 1000 / steps}


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--rounds", type=int, default=5, help="interleaved rounds of the conversion timing")
    parser.add_argument("--convert-batches", type=int, default=4, help="batches of 32 per conversion round")
    parser.add_argument("--steps", type=int, default=6, help="timed training steps per trainer round")
    parser.add_argument("--trainer-rounds", type=int, default=2, help="interleaved rounds of workers 0 / 2")
    args = parser.parse_args()

    import torch

    from unified_vla.data.loader import MixtureLoader, open_mixture_for_preset
    from unified_vla.models.modeling import build_model
    from unified_vla.presets import get_preset
    from unified_vla.training.batches import batch_converter

    torch.set_num_threads(1)  # the tiny stage configs' threads: 1
    preset = get_preset("qwen-vla-tiny")
    torch.manual_seed(0)
    model = build_model(preset)
    model.train()
    convert = batch_converter(model.processor(), seed=0)
    results: dict = {"batch_size": BATCH, "preset": preset.name, "image_size": preset.backbone.image_size,
                     "noise_draws": preset.flow.noise_samples, "torch_threads": torch.get_num_threads()}
    with tempfile.TemporaryDirectory() as tmp:
        mixture = open_mixture_for_preset(make_mixture(Path(tmp), preset.backbone.image_size), preset,
                                          stage="cpt", data_root=tmp)
        stream = iter(MixtureLoader(mixture, batch_size=BATCH, seed=0))
        batches = [next(stream) for _ in range(args.convert_batches)]
        results["convert_ms_per_batch"] = convert_cost(convert, batches, args.rounds)
        results["prompt_lookup_us"] = lookup_cost()
        rounds: dict[int, list[dict]] = {0: [], 2: []}
        for _ in range(args.trainer_rounds):
            for workers in rounds:
                rounds[workers].append(trainer_cost(mixture, model, convert, workers, args.steps))
    results["trainer_ms_per_batch"] = {
        f"workers_{w}": {k: _summary([r[k] for r in runs]) for k in runs[0]} for w, runs in rounds.items()
    }
    cpu = {w: statistics.median(r["trainer_cpu"] for r in runs) for w, runs in rounds.items()}
    wall = {w: statistics.median(r["step_wall"] for r in runs) for w, runs in rounds.items()}
    results["trainer_cpu_ratio_workers0_over_2"] = round(cpu[0] / cpu[2], 3)
    results["step_wall_ratio_workers0_over_2"] = round(wall[0] / wall[2], 3)
    print(json.dumps(results, indent=2))


if __name__ == "__main__":
    main()
