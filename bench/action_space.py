"""Throughput of the shared contracts on the data path: normalise + pack one sample per call.

Prints JSON: samples/s per embodiment for quantile and z-score, and the ratio of packing to
normalising, so a regression shows up as a ratio measured in the same run (timings are noisy).

    .venv/bin/python bench/action_space.py
"""

from __future__ import annotations

import json
import time

import numpy as np

from unified_vla.action_space import ChannelStats, make_normalizer, pack_actions
from unified_vla.embodiment import list_embodiments


def _rate(fn, repeats: int = 2000) -> float:
    fn()
    start = time.perf_counter()
    for _ in range(repeats):
        fn()
    return repeats / (time.perf_counter() - start)


def main() -> None:
    rng = np.random.default_rng(0)
    results = {}
    for body in list_embodiments():
        c, steps = body.num_action_channels, min(body.chunk_size, 16)
        data = rng.normal(size=(2000, c))
        chunk = data[:steps]
        row = {}
        for mode in ("quantile", "zscore"):
            normalizer = make_normalizer(mode, ChannelStats.from_array(data))
            row[f"{mode}_normalize_per_s"] = round(_rate(lambda n=normalizer: n.normalize(chunk)))
        row["pack_per_s"] = round(_rate(lambda: pack_actions(chunk)))
        row["pack_over_quantile"] = round(row["pack_per_s"] / row["quantile_normalize_per_s"], 3)
        results[body.name] = row
    print(json.dumps({"bench": "action_space", "unit": "samples/s", "results": results}, indent=2))


if __name__ == "__main__":
    main()
