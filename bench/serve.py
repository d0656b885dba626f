"""What serving costs: ``uvla serve`` latency and throughput beside in-process ``Policy.predict``. Prints JSON.

For each preset, a checkpoint is made the recipe's way (3 MobileNav demos, a 2-step SFT run: the
weights' values do not change the timing), then in the same run:

- in process: ``Policy.predict`` on one observation, per-call latency (the baseline);
- served: a real ``uvla serve`` process (``--threads`` as the baseline's), queried by 1, 4 and 16
  concurrent ``openpi_client.WebsocketClientPolicy`` clients (threads of this process), each
  sending requests back to back: per-request latency p50 / p90 / p99 as the client sees it
  (pack, send, queue, batch, predict, reply, unpack) and requests/s over all clients.

``overhead_1_client`` = served p50 / in-process p50 - 1 (the wire, msgpack and the event loop);
``outside_predict_p50_ms`` = the client's latency minus the server's own ``infer_ms`` for the same
request (pack, send, check, queue, reply, unpack), which a drifting model speed does not blur, and
``outside_predict_over_predict_1_client`` that over the in-process p50;
``throughput_16_over_1`` = requests/s with 16 clients / with 1 (what batching buys; its ceiling here is
``in_process_predict_batch_ms`` of 1 x 16 / that of 16, one in-process ``predict_batch`` per count). On a shared
machine the load drifts by tens of percent within a minute, so the counts run in ``--rounds``
rounds of [1, 4, 16] and each 1-client request alternates with one in-process predict: drift lands
on the baseline and on every count alike (the 1-client req/s is over its own requests' time).
Observations: one 224 x 224 ego view (what openpi clients resize to), 3-channel state, a seeded
noise per request.

    .venv/bin/python bench/serve.py                                   # qwen-vla-tiny and qwen-vla-small
    .venv/bin/python bench/serve.py --presets qwen-vla-tiny --requests 48 --rounds 2
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import platform
import signal
import subprocess
import sys
import tempfile
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

ENV = "uvla/MobileNav-v0"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--presets", default="qwen-vla-tiny,qwen-vla-small")
    parser.add_argument("--clients", default="1,4,16")
    parser.add_argument("--requests", type=int, default=96,
                        help="requests per client count, over all rounds and its clients (at least 2 each per round)")
    parser.add_argument("--rounds", type=int, default=3, help="rounds over the client counts (drift spread over all)")
    parser.add_argument("--threads", type=int, default=1, help="torch threads, of the server and of the baseline")
    parser.add_argument("--batch-window-ms", type=float, default=5.0)
    parser.add_argument("--device", default="cpu", help="torch device of the server and of the baseline")
    parser.add_argument("--max-seconds", type=float, default=40.0,
                        help="per (preset, client count): fewer requests when one takes longer")
    args = parser.parse_args()
    try:
        import openpi_client  # noqa: F401  (the clients are the real openpi ones)
    except ImportError:  # `make bench` goes on to the next bench; the JSON says why this one did not run
        print(json.dumps({"bench": "serve", "skipped": "openpi-client is not installed: "
                          ".venv/bin/pip install --no-deps -c requirements.lock openpi-client==0.1.2"}))
        return
    import torch

    torch.set_num_threads(args.threads)
    counts = [int(c) for c in args.clients.split(",")]
    with tempfile.TemporaryDirectory(prefix="uvla-bench-serve-") as tmp:
        root = Path(tmp)
        with contextlib.redirect_stdout(sys.stderr):  # collection and training report progress: stdout is the JSON's
            data = collect_demos(root)
            checkpoints = {name: make_checkpoint(name, data, root) for name in args.presets.split(",")}
        results = [bench_preset(name, checkpoint, counts, args) for name, checkpoint in checkpoints.items()]
    print(json.dumps({"bench": "serve", "cpu": platform.processor() or platform.machine(), "cpus": os.cpu_count(),
                      "threads": args.threads, "device": args.device, "batch_window_ms": args.batch_window_ms, "presets": results}, indent=2))


def collect_demos(root: Path) -> Path:
    from unified_vla.data.collect import collect

    collect(ENV, 3, root / "data" / "nav")
    (root / "nav.yaml").write_text("name: nav\ndescription: bench\ndatasets:\n"
                                   f"  - {{path: {root}/data/nav, weight: 1.0, loss: action, stages: [sft]}}\n")
    return root / "nav.yaml"


def make_checkpoint(preset: str, mixture: Path, root: Path) -> Path:
    from unified_vla.training.stage_scripts import load_stage_module
    from unified_vla.training.config import shipped_stage_config

    config = shipped_stage_config("sft", preset, {
        "batch_size": 2, "warmup_steps": 1, "steps": 2, "save_every": 2, "mixture": str(mixture), "branch": "teleop"})
    load_stage_module("sft").main(config, root / preset)
    return root / preset


def observation(i: int) -> dict:
    rng = np.random.default_rng(i)
    return {"embodiment": "sim_base", "instruction": "go to the red door",
            "images": {"ego": rng.integers(0, 256, (224, 224, 3), dtype=np.uint8)},
            "state": rng.normal(size=3), "seed": i}


def percentiles(seconds: list[float]) -> dict:
    ms = np.asarray(seconds) * 1e3
    return {"p50_ms": round(float(np.percentile(ms, 50)), 2), "p90_ms": round(float(np.percentile(ms, 90)), 2),
            "p99_ms": round(float(np.percentile(ms, 99)), 2), "n": len(seconds)}


def bench_preset(preset: str, checkpoint: Path, counts: list[int], args) -> dict:
    """Rounds of [1 client, 4 clients, 16 clients]: a drift of the shared machine lands in every count.
    The 1-client requests alternate with in-process predicts, so baseline and served see the same load."""
    import torch

    from unified_vla.policy import Policy

    policy = Policy.from_checkpoint(checkpoint, device=args.device)
    noise = torch.randn(16, 32)

    def predict_in_process() -> float:
        local = {k: v for k, v in observation(0).items() if k != "seed"} | {"dataset": "nav"}
        tick = time.perf_counter()
        policy.predict(local, noise=noise)
        return time.perf_counter() - tick

    predict_in_process()  # warm-up
    per_request = float(np.median([predict_in_process() for _ in range(3)]))
    # requests per (count, round): --requests over the rounds, fewer when they would take longer than
    # --max-seconds unbatched, and at least 2 per client
    total = max(1, min(args.requests, int(args.max_seconds / max(per_request, 1e-3))))
    rounds = max(1, args.rounds)
    in_process: list[float] = []
    runs = {count: {"latencies": [], "wall": 0.0, "batch_sizes": [], "outside_predict": []} for count in counts}
    process, url = start_server(checkpoint, args)
    try:
        for _ in range(rounds):
            for count in counts:
                each = max(2, total // rounds // count)
                burst(url, count, each, runs[count], predict_in_process if count == 1 else None, in_process)
    finally:
        process.send_signal(signal.SIGTERM)
        process.wait(timeout=60)
    # what batching can buy at most here: one predict_batch of each count vs one predict (no server involved)
    local = {k: v for k, v in observation(0).items() if k != "seed"} | {"dataset": "nav"}
    batch_cost = {}
    for count in counts:
        times = []
        for _ in range(3 if per_request * count < 1.0 else 1):  # best of 3 where that is cheap
            tick = time.perf_counter()
            policy.predict_batch([local] * count, noise.expand(count, -1, -1))
            times.append(time.perf_counter() - tick)
        batch_cost[str(count)] = round(min(times) * 1e3, 2)
    served = [{"clients": count, **percentiles(run["latencies"]),
               "req_per_s": round(len(run["latencies"]) / run["wall"], 2),
               "mean_batch_size": round(float(np.mean(run["batch_sizes"])), 2),
               "outside_predict_p50_ms": round(float(np.median(run["outside_predict"])) * 1e3, 2)}
              for count, run in runs.items()]
    baseline = percentiles(in_process) if in_process else None
    out = {"preset": preset, "in_process_predict": baseline, "in_process_predict_batch_ms": batch_cost, "served": served}
    one = next((r for r in served if r["clients"] == 1), None)
    many = max(served, key=lambda r: r["clients"])
    if one is not None and baseline is not None:
        out["overhead_1_client"] = round(one["p50_ms"] / baseline["p50_ms"] - 1, 4)
        out["outside_predict_over_predict_1_client"] = round(one["outside_predict_p50_ms"] / baseline["p50_ms"], 4)
        out["in_process_req_per_s"] = round(1e3 / baseline["p50_ms"], 2)
    if one is not None and many is not one:
        out[f"throughput_{many['clients']}_over_1"] = round(many["req_per_s"] / one["req_per_s"], 2)
    return out


def burst(url: str, count: int, each: int, run: dict, alternate=None, alternate_times: list | None = None) -> None:
    """``count`` clients, ``each`` requests each back to back; their latencies and wall time added to
    ``run``. Connections are closed after: an idle open one would hold every batch window open."""
    from openpi_client.websocket_client_policy import WebsocketClientPolicy

    clients = [WebsocketClientPolicy(url) for _ in range(count)]
    for client in clients:
        client.infer(observation(0))  # warm-up: the connection, the server's first batch of it
    lock = threading.Lock()

    def drive(k: int) -> None:
        for r in range(each):
            if alternate is not None:  # the in-process predict between two served requests (1 client only)
                alternate_times.append(alternate())
            obs = observation(1 + k * each + r)
            tick = time.perf_counter()
            reply = clients[k].infer(obs)
            elapsed = time.perf_counter() - tick
            with lock:
                run["latencies"].append(elapsed)
                run["batch_sizes"].append(reply["server_timing"]["batch_size"])
                run["outside_predict"].append(elapsed - reply["server_timing"]["infer_ms"] / 1e3)
                run["wall"] += elapsed if alternate is not None else 0.0

    start = time.perf_counter()
    with ThreadPoolExecutor(count) as pool:
        list(pool.map(drive, range(count)))
    if alternate is None:
        run["wall"] += time.perf_counter() - start
    for client in clients:
        client._ws.close()


def start_server(checkpoint: Path, args) -> tuple[subprocess.Popen, str]:
    cmd = [sys.executable, "-m", "unified_vla.cli.main", "serve", str(checkpoint), "--port", "0",
           "--threads", str(args.threads), "--batch-window-ms", str(args.batch_window_ms), "--device", args.device]
    process = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    for line in process.stdout:
        if "ws://" in line:
            return process, line[line.index("ws://"):].split()[0]
    raise SystemExit(f"uvla serve exited with {process.wait()} before listening: {' '.join(cmd)}")


if __name__ == "__main__":
    main()
