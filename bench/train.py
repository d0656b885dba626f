"""Training throughput per preset and precision, against the base commit in the same run (issue 17, part 5).

For each preset (qwen-vla-tiny B 32, qwen-vla-small B 8, pi0-tiny B 32, pi0-small B 8) and mode
(``fp32``; ``bf16``: autocast, which on this tree keeps attention and convolutions in fp32 and on
the base commit is plain autocast; ``fp32+compile`` / ``bf16+compile``: ``FlowVLA.enable_compile``,
this tree only) one training step = forward + backward + AdamW on a fixed fake batch carrying its
own noise / tau draws (``unified_vla.models.fake``), 1 intra-op thread, as the stage configs run.

Two worker processes, one importing this working tree and one importing a ``git worktree`` of
``--base`` (default: the commit this work started from), serve the measurements over stdin /
stdout; every round asks both for every (preset, mode) in turn, so the ratios compare timings
taken minutes apart at most on a shared machine. Reported per (preset, mode, tree):

- ``samples_per_s``: batch / median step wall time (and the best);
- ``flop_per_step`` (``torch.utils.flop_counter``: matmuls, convolutions, attention, forward +
  backward) and ``achieved_gflops``; ``mfu`` = achieved / the matmul peak measured in the same
  worker at the mode's dtype (a 512^3 ``a @ b``: ``matmul_peak_gflops``);
- ``profile_share``: one profiled step's self CPU time by kind (matmul incl. convolutions,
  attention, elementwise incl. norms and reductions, copies incl. cat / repeat / casts, optimizer,
  other aten ops, and ``python_overhead`` = the step's wall time not spent inside aten ops);
- ``mfu_vs_fp32_peak``: the same against the fp32 peak (a bf16 step still runs attention in fp32);
- ``speedup``: this tree over the base, same mode and against the base's shipped stage-config
  precision (``bf16`` true for the small presets at the base commit).

``--nproc 2`` adds 1 vs 2 DDP processes (gloo, 1 thread each, B per process, this tree, fp32):
samples/s of the pair over one process alone.

    .venv/bin/python bench/train.py [--presets qwen-vla-tiny ...] [--modes fp32 bf16 fp32+compile]
        [--base 578a62c] [--rounds 3] [--steps 3] [--nproc 2]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
BASE_COMMIT = "578a62c5db3e48fdbfb08795d98b253c7585aa91"  # the commit issue 17's work started from
BATCH = {"qwen-vla-tiny": 32, "qwen-vla-small": 8, "pi0-tiny": 32, "pi0-small": 8}
SHIPPED_BASE_MODE = {"qwen-vla-tiny": "fp32", "pi0-tiny": "fp32", "qwen-vla-small": "bf16", "pi0-small": "bf16"}
MODES = ("fp32", "bf16", "fp32+compile", "bf16+compile")

MATMUL = ("aten::mm", "aten::addmm", "aten::bmm", "aten::baddbmm", "aten::addbmm", "aten::matmul",
          "aten::mkldnn_convolution", "aten::convolution_backward", "aten::_convolution", "aten::linear",
          "mkldnn::", "aten::_mkldnn")
ATTENTION = ("scaled_dot_product", "flash_attention", "_efficient_attention")
COPIES = ("aten::copy_", "aten::_to_copy", "aten::cat", "aten::clone", "aten::repeat", "aten::stack",
          "aten::index", "aten::contiguous", "aten::_unsafe_view", "aten::masked_scatter", "aten::gather",
          "aten::scatter", "aten::embedding", "aten::roll", "aten::flip", "aten::constant_pad_nd")
ELEMENTWISE = ("aten::mul", "aten::add", "aten::sub", "aten::div", "aten::silu", "aten::gelu", "aten::exp",
               "aten::pow", "aten::sqrt", "aten::rsqrt", "aten::where", "aten::fill_", "aten::zero_",
               "aten::layer_norm", "aten::native_layer_norm", "aten::softmax", "aten::_softmax", "aten::sum",
               "aten::mean", "aten::neg", "aten::tanh", "aten::sigmoid", "aten::cos", "aten::sin", "aten::lerp",
               "aten::clamp", "aten::abs", "aten::sign", "aten::maximum", "aten::minimum", "aten::masked_fill",
               "aten::log", "aten::ne", "aten::eq", "aten::gt", "aten::lt", "aten::ge", "aten::le",
               "aten::logical", "aten::bitwise", "aten::threshold", "aten::_foreach", "aten::addcmul",
               "aten::addcdiv", "aten::square", "aten::reciprocal", "aten::cumsum", "aten::any", "aten::all",
               "aten::max", "aten::min", "aten::norm", "aten::linalg_vector_norm", "aten::nll_loss",
               "aten::_log_softmax", "aten::mse_loss", "aten::var", "aten::std", "aten::arange", "aten::ones",
               "aten::zeros", "aten::full", "aten::rand", "aten::normal_", "aten::uniform_", "aten::triu",
               "aten::tril", "aten::_standard_gamma", "aten::erf", "aten::floor", "aten::round")


def categorise(name: str) -> str:
    if any(key in name for key in ATTENTION):
        return "attention"
    if name.startswith("Optimizer") or "adamw" in name.lower():
        return "optimizer"
    if any(name.startswith(key) for key in MATMUL):
        return "matmul"
    if any(name.startswith(key) for key in COPIES):
        return "copies"
    if any(name.startswith(key) for key in ELEMENTWISE) or name.endswith("_backward"):
        return "elementwise"
    if name.startswith("Torch-Compiled Region") or name.startswith("CompiledFunction") or "graph_" in name:
        return "compiled_region"
    return "other"


# ---------------------------------------------------------------------------------------------------
# worker: one per source tree; imports unified_vla from that tree, answers JSON requests line by line
# ---------------------------------------------------------------------------------------------------
class Worker:
    def __init__(self, tree: str) -> None:
        import torch

        torch.set_num_threads(1)
        sys.path.insert(0, tree)
        import unified_vla

        if not Path(unified_vla.__file__).resolve().is_relative_to(Path(tree).resolve()):
            raise RuntimeError(f"imported {unified_vla.__file__}, not the tree {tree}")
        self.tree = tree
        self.cache: dict[tuple[str, str], dict] = {}
        self.peaks: dict[str, float] = {}

    def setup(self, preset_name: str, mode: str) -> dict:
        import torch

        from unified_vla.models.fake import fake_samples
        from unified_vla.models.modeling import build_model
        from unified_vla.presets import get_preset

        key = (preset_name, mode)
        if key in self.cache:
            return self.cache[key]
        torch.manual_seed(0)
        model = build_model(get_preset(preset_name)).train()
        b = BATCH[preset_name]
        batch = model.processor()(fake_samples(model.preset, b, seed=0))
        g = torch.Generator().manual_seed(1)
        draws = model.preset.flow.noise_samples
        batch["noise"] = torch.randn((draws * b, *batch["actions"].shape[1:]), generator=g)
        batch["tau"] = torch.rand(draws * b, generator=g)
        if mode.endswith("+compile"):
            if not hasattr(model, "enable_compile"):
                return {"error": "this tree has no FlowVLA.enable_compile"}
            model.enable_compile(training=True, sampling=False)
        optimizer = torch.optim.AdamW([p for p in model.parameters() if p.requires_grad], lr=1e-4)
        entry = {"model": model, "batch": batch, "optimizer": optimizer, "bf16": mode.startswith("bf16"),
                 "batch_size": b, "warm": False}
        self.cache[key] = entry
        return entry

    @staticmethod
    def step(entry: dict) -> float:
        import torch

        model, optimizer = entry["model"], entry["optimizer"]
        start = time.perf_counter()
        optimizer.zero_grad(set_to_none=True)
        ctx = torch.autocast("cpu", dtype=torch.bfloat16) if entry["bf16"] else torch.autocast("cpu", enabled=False)
        with ctx:
            loss, _ = model.compute_loss(entry["batch"])
        loss.backward()
        optimizer.step()
        return time.perf_counter() - start

    def peak(self, dtype_name: str) -> float:
        import torch

        if dtype_name not in self.peaks:
            dtype = torch.bfloat16 if dtype_name == "bf16" else torch.float32
            a, b = torch.randn(512, 512, dtype=dtype), torch.randn(512, 512, dtype=dtype)
            a @ b
            best = min(_timed(lambda: a @ b) for _ in range(10 if dtype == torch.float32 else 3))
            self.peaks[dtype_name] = 2 * 512**3 / best / 1e9
        return self.peaks[dtype_name]

    def measure(self, request: dict) -> dict:
        entry = self.setup(request["preset"], request["mode"])
        if "error" in entry:
            return entry
        out: dict = {}
        if not entry["warm"]:  # compile / oneDNN primitive creation: untimed warm-up steps
            # compiled: transformers' Qwen3.5 recompiles once or twice after the first step (an int
            # specialised then made dynamic), so 4 warm-up steps before timing
            warmup = [round(self.step(entry), 2) for _ in range(4 if request["mode"].endswith("+compile") else 1)]
            out["first_step_s"], out["warmup_s"] = warmup[0], warmup
            entry["warm"] = True
        out["step_s"] = [round(self.step(entry), 4) for _ in range(request["steps"])]
        if request.get("profile"):
            out.update(self.profile(entry, request["mode"]))
        return out

    def profile(self, entry: dict, mode: str) -> dict:
        import torch
        from torch.profiler import ProfilerActivity, profile
        from torch.utils.flop_counter import FlopCounterMode

        flops = None  # the same maths compiled: summarise takes the eager count (counting would recompile)
        if not mode.endswith("+compile"):
            counter = FlopCounterMode(display=False)
            with counter:
                self.step(entry)
            flops = counter.get_total_flops()
        with profile(activities=[ProfilerActivity.CPU]) as prof:
            start = time.perf_counter()
            self.step(entry)
            wall = time.perf_counter() - start
        shares: dict[str, float] = {}
        for event in prof.key_averages():
            kind = categorise(event.key)
            shares[kind] = shares.get(kind, 0.0) + event.self_cpu_time_total / 1e6
        inside = sum(shares.values())
        shares["python_overhead"] = max(wall - inside, 0.0)
        total = sum(shares.values())
        dtype = "bf16" if mode.startswith("bf16") else "fp32"
        return {"flop_per_step": flops, "profile_share": {k: round(v / total, 3) for k, v in sorted(shares.items())},
                "matmul_peak_gflops": round(self.peak(dtype), 1), "fp32_peak_gflops": round(self.peak("fp32"), 1),
                "profiled_step_s": round(wall, 3),
                "torch_threads": torch.get_num_threads()}

    def serve(self) -> None:
        print(json.dumps({"ready": True, "tree": self.tree}), flush=True)
        for line in sys.stdin:
            request = json.loads(line)
            try:
                answer = self.measure(request)
            except Exception as err:  # report, keep serving: one mode failing must not lose the run
                answer = {"error": f"{type(err).__name__}: {str(err).splitlines()[0][:300] if str(err) else ''}"}
            print(json.dumps(answer), flush=True)


def _timed(fn) -> float:
    start = time.perf_counter()
    fn()
    return time.perf_counter() - start


# ---------------------------------------------------------------------------------------------------
# parent
# ---------------------------------------------------------------------------------------------------
class Client:
    def __init__(self, tree: Path) -> None:
        env = {**os.environ, "PYTHONPATH": str(tree), "OMP_NUM_THREADS": "1", "TORCHINDUCTOR_COMPILE_THREADS": "1"}
        self.proc = subprocess.Popen([sys.executable, __file__, "--worker", str(tree)], cwd=str(tree), env=env,
                                     stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
        self.ready = self._read()

    def _read(self) -> dict:
        for line in self.proc.stdout:  # skip anything else a library prints on stdout
            if line.startswith("{"):
                return json.loads(line)
        raise RuntimeError(f"worker exited ({self.proc.wait()})")

    def ask(self, request: dict) -> dict:
        self.proc.stdin.write(json.dumps(request) + "\n")
        self.proc.stdin.flush()
        return self._read()

    def close(self) -> None:
        self.proc.stdin.close()
        self.proc.wait(timeout=60)


def base_worktree(base: str, folder: Path) -> Path:
    tree = folder / "base"
    subprocess.run(["git", "-C", str(REPO), "worktree", "add", "--detach", "--force", str(tree), base],
                   check=True, capture_output=True)
    return tree


def ddp_samples_per_s(preset: str, nproc: int, steps: int) -> dict:
    """samples/s of ``nproc`` gloo DDP processes (1 thread each, the preset's batch per process)."""
    with tempfile.TemporaryDirectory() as tmp:
        result = Path(tmp) / "ddp.json"
        cmd = [sys.executable, "-m", "torch.distributed.run", f"--nproc_per_node={nproc}", "--standalone",
               __file__, "--ddp-worker", preset, str(steps), str(result)]
        env = {**os.environ, "OMP_NUM_THREADS": "1"}
        run = subprocess.run(cmd, cwd=str(REPO), env=env, capture_output=True, text=True, timeout=1800)
        if run.returncode != 0 or not result.exists():
            return {"error": (run.stderr.strip().splitlines() or ["?"])[-1][:300]}
        return json.loads(result.read_text())


def ddp_worker(preset_name: str, steps: int, result: str) -> None:
    import torch
    import torch.distributed as dist
    from torch.nn.parallel import DistributedDataParallel

    from unified_vla.models.fake import fake_samples
    from unified_vla.models.modeling import build_model
    from unified_vla.presets import get_preset

    torch.set_num_threads(1)
    dist.init_process_group("gloo")
    rank = dist.get_rank()
    torch.manual_seed(0)
    model = build_model(get_preset(preset_name)).train()
    b = BATCH[preset_name]
    batch = model.processor()(fake_samples(model.preset, b, seed=rank))
    loss, _ = model.compute_loss(batch)  # parameters this batch leaves without a gradient (e.g. the LM
    loss.backward()                      # head without labels) are frozen, as DDP needs every one used
    for param in model.parameters():
        if param.grad is None:
            param.requires_grad_(False)
        param.grad = None
    wrapped = DistributedDataParallel(model, find_unused_parameters=False)
    optimizer = torch.optim.AdamW([p for p in model.parameters() if p.requires_grad], lr=1e-4)
    times = []
    for i in range(steps + 1):
        dist.barrier()
        start = time.perf_counter()
        optimizer.zero_grad(set_to_none=True)
        loss, _ = wrapped(batch)
        loss.backward()
        optimizer.step()
        if i:
            times.append(time.perf_counter() - start)
    worst = torch.tensor(statistics.median(times))
    dist.all_reduce(worst, op=dist.ReduceOp.MAX)
    if rank == 0:
        world = dist.get_world_size()
        Path(result).write_text(json.dumps({"nproc": world, "step_s": round(float(worst), 4),
                                            "samples_per_s": round(world * b / float(worst), 2)}))
    dist.barrier()
    dist.destroy_process_group()


def summarise(timings: dict, profiles: dict, firsts: dict, presets: list[str], modes: list[str]) -> dict:
    rows: dict = {}
    for preset in presets:
        b = BATCH[preset]
        rows[preset] = {"batch_size": b}
        for mode in modes:
            for tree in ("head", "base"):
                steps = timings.get((preset, mode, tree))
                if not steps:
                    continue
                median = statistics.median(steps)
                row = {"samples_per_s": round(b / median, 2), "samples_per_s_best": round(b / min(steps), 2),
                       "step_s_median": round(median, 4), "steps_timed": len(steps)}
                if (preset, mode, tree) in firsts:
                    row["warmup_step_s"] = firsts[(preset, mode, tree)]
                prof = profiles.get((preset, mode, tree))
                if prof:
                    eager = profiles.get((preset, mode.removesuffix("+compile"), tree)) or {}
                    flops = prof["flop_per_step"] or eager.get("flop_per_step") or 0
                    achieved = flops / median / 1e9
                    row.update({"flop_per_step": flops, "achieved_gflops": round(achieved, 2),
                                "matmul_peak_gflops": prof["matmul_peak_gflops"],
                                "mfu": round(achieved / prof["matmul_peak_gflops"], 4),
                                "mfu_vs_fp32_peak": round(achieved / prof["fp32_peak_gflops"], 4),
                                "profile_share": prof["profile_share"]})
                rows[preset].setdefault(mode, {})[tree] = row
        speed: dict = {}
        for mode in modes:
            head = rows[preset].get(mode, {}).get("head")
            base_same = rows[preset].get(mode, {}).get("base")
            if head and base_same:
                speed[f"{mode}_vs_base_{mode}"] = round(head["samples_per_s"] / base_same["samples_per_s"], 3)
            shipped = SHIPPED_BASE_MODE[preset]
            base_shipped = rows[preset].get(shipped, {}).get("base")
            if head and base_shipped:
                speed[f"{mode}_vs_base_shipped_{shipped}"] = round(head["samples_per_s"] / base_shipped["samples_per_s"], 3)
        rows[preset]["speedup"] = speed
    return rows


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--presets", nargs="+", default=list(BATCH), choices=list(BATCH))
    parser.add_argument("--modes", nargs="+", default=["fp32", "bf16", "fp32+compile"], choices=MODES)
    parser.add_argument("--base", default=BASE_COMMIT, help="the commit to compare with (a git worktree of it)")
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--steps", type=int, default=2, help="timed steps per (preset, mode, tree) per round")
    parser.add_argument("--bf16-steps", type=int, default=1, help="timed bf16 steps per round (slow without AMX)")
    parser.add_argument("--nproc", type=int, default=0, help="also measure this many DDP processes vs 1 (0: skip)")
    parser.add_argument("--ddp-presets", nargs="+", default=["qwen-vla-tiny", "pi0-tiny"], choices=list(BATCH))
    args = parser.parse_args(argv)

    base_hash = subprocess.run(["git", "-C", str(REPO), "rev-parse", args.base], check=True, capture_output=True,
                               text=True).stdout.strip()
    head_hash = subprocess.run(["git", "-C", str(REPO), "rev-parse", "HEAD"], check=True, capture_output=True,
                               text=True).stdout.strip()
    started = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="uvla-bench-train-") as tmp:
        base_tree = base_worktree(base_hash, Path(tmp))
        try:
            clients = {"head": Client(REPO), "base": Client(base_tree)}
            timings: dict = {}
            profiles: dict = {}
            firsts: dict = {}
            for round_index in range(args.rounds):
                for preset in args.presets:
                    for mode in args.modes:
                        for tree in ("base", "head") if round_index % 2 == 0 else ("head", "base"):
                            if tree == "base" and mode.endswith("+compile"):
                                continue
                            steps = args.bf16_steps if mode.startswith("bf16") else args.steps
                            answer = clients[tree].ask({"preset": preset, "mode": mode, "steps": steps,
                                                        "profile": round_index == args.rounds - 1})
                            key = (preset, mode, tree)
                            if "error" in answer:
                                timings.setdefault(key, [])
                                profiles[key] = None
                                firsts[key] = answer["error"]
                                continue
                            timings.setdefault(key, []).extend(answer["step_s"])
                            if "first_step_s" in answer:
                                firsts[key] = answer["warmup_s"]
                            if "profile_share" in answer:
                                profiles[key] = answer
                            print(f"round {round_index} {preset} {mode} {tree}: {answer.get('step_s')}",
                                  file=sys.stderr, flush=True)
            for client in clients.values():
                client.close()
        finally:
            subprocess.run(["git", "-C", str(REPO), "worktree", "remove", "--force", str(base_tree)],
                           capture_output=True)
    result = {
        "bench": "train", "head": head_hash, "head_tree": "working tree (uncommitted changes included)",
        "base": base_hash, "rounds": args.rounds, "threads": 1, "modes": args.modes,
        "presets": summarise(timings, profiles, firsts, args.presets, args.modes),
        "wall_s": round(time.perf_counter() - started, 1),
    }
    if args.nproc > 1:
        result["ddp"] = {}
        for preset in args.ddp_presets:
            one = ddp_samples_per_s(preset, 1, args.steps + 1)
            many = ddp_samples_per_s(preset, args.nproc, args.steps + 1)
            entry = {"1": one, str(args.nproc): many}
            if "samples_per_s" in one and "samples_per_s" in many:
                entry["ratio"] = round(many["samples_per_s"] / one["samples_per_s"], 3)
            result["ddp"][preset] = entry
    print(json.dumps(result, indent=2))
    return result


if __name__ == "__main__":
    if len(sys.argv) > 2 and sys.argv[1] == "--worker":
        Worker(sys.argv[2]).serve()
    elif len(sys.argv) > 4 and sys.argv[1] == "--ddp-worker":
        ddp_worker(sys.argv[2], int(sys.argv[3]), sys.argv[4])
    else:
        main()
