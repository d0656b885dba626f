"""Per-op bf16 / fp32 table for the training precision policy (issue 17, part 1).

For each op the training step runs, at the shapes of the tiny / small presets, the time of one
forward + backward with fp32 weights and inputs, plain (fp32) and under
``torch.autocast("cpu", torch.bfloat16)`` as the trainer runs it (casts included). Rounds are
interleaved (fp32, bf16, fp32, ...) in one process so the ratio compares like with like on a
shared machine; the median of the rounds is reported.

Each row says whether ``unified_vla.models.precision`` keeps the op in fp32 (``policy``) and the
measured ``bf16_over_fp32`` time ratio (> 1: bf16 is slower here). The policy is fixed in code,
not chosen per machine: on a host with native bf16 (AMX; ``native_bf16`` true) attention and the
patch convolutions were measured slower in bf16 while the linears were faster; on a host without
it (``native_bf16`` false: oneDNN emulates bf16) every op is slower and bf16 does not pay at all,
which the trainer's warning and docs/throughput.md say.

    .venv/bin/python bench/precision_ops.py [--rounds 5] [--threads 1]
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import time
from collections.abc import Callable

import torch
import torch.nn as nn
import torch.nn.functional as F


def _timed(fn: Callable[[], torch.Tensor], bf16: bool) -> float:
    ctx = torch.autocast("cpu", dtype=torch.bfloat16) if bf16 else torch.autocast("cpu", enabled=False)
    start = time.perf_counter()
    with ctx:
        out = fn()
    out.float().sum().backward()  # pixel inputs need no gradient: a patch conv's backward is its weight's
    return time.perf_counter() - start


def _leaf(*shape: int, grad: bool = True) -> torch.Tensor:
    return torch.randn(*shape, requires_grad=grad)


def op_cases() -> list[dict]:
    """(name, preset shape note, policy, fn) per op; each fn builds its output from fp32 leaves."""
    from unified_vla.models.precision import attention, keep_fp32

    def linear(rows: int, d_in: int, d_out: int):
        layer, x = nn.Linear(d_in, d_out), _leaf(rows, d_in)
        return lambda: layer(x)

    def sdpa(b: int, heads: int, nq: int, nk: int, dh: int, island: bool):
        q, k, v = _leaf(b, heads, nq, dh), _leaf(b, heads, nk, dh), _leaf(b, heads, nk, dh)
        mask = torch.ones(b, 1, nq, nk, dtype=torch.bool)
        mask[:, :, :, : nk // 8] = False  # some padded keys, as in a mixed batch
        if island:
            return lambda: attention(q, k, v, attn_mask=mask)
        return lambda: F.scaled_dot_product_attention(q, k, v, attn_mask=mask)

    def conv(module: nn.Module, x: torch.Tensor, island: bool):
        if island:
            keep_fp32(module)
        return lambda: module(x)

    def norm_silu(rows: int, d: int):
        x = _leaf(rows, d)
        return lambda: F.silu(F.layer_norm(x, (d,))) * x

    t_tiny, t_small = 80, 150  # context tokens: prompt + tagged views (tiny 16 / small 64 visual tokens per view)
    cases = [
        ("linear", "qwen-vla-tiny DiT SwiGLU up, 8 draws x B 32 x H 16 rows", "bf16", linear(4096, 64, 256)),
        ("linear", "qwen-vla-tiny VLM MLP, B 32 x T", "bf16", linear(32 * t_tiny, 64, 128)),
        ("linear", "qwen-vla-small DiT SwiGLU up, B 8 x (T + H)", "bf16", linear(8 * (t_small + 16), 256, 1024)),
        ("linear", "qwen-vla-small VLM MLP, B 8 x T", "bf16", linear(8 * t_small, 256, 768)),
    ]
    for island in (False, True):
        policy, tag = ("fp32", "fp32 island") if island else ("bf16", "plain autocast")
        cases += [
            ("sdpa", f"qwen-vla-tiny DiT cached (256 x 4 heads, 16 q, T + 16 k, d 16), {tag}", policy,
             sdpa(256, 4, 16, t_tiny + 16, 16, island)),
            ("sdpa", f"qwen-vla-tiny VLM (32 x 4 heads, T x T, d 16), {tag}", policy, sdpa(32, 4, t_tiny, t_tiny, 16, island)),
            ("sdpa", f"qwen-vla-small DiT joint (8 x 8 heads, T + H, d 32), {tag}", policy,
             sdpa(8, 8, t_small + 16, t_small + 16, 32, island)),
            ("conv3d", f"qwen-vla-tiny patch embed (3 views x 32, 64 px, patch 8, t 2), {tag}", policy,
             conv(nn.Conv3d(3, 64, (2, 8, 8), (2, 8, 8)), _leaf(32 * 3 * 64, 3, 2, 8, 8, grad=False), island)),
            ("conv3d", f"qwen-vla-small patch embed (2 views x 8, 128 px, patch 16, t 2), {tag}", policy,
             conv(nn.Conv3d(3, 256, (2, 16, 16), (2, 16, 16)), _leaf(8 * 2 * 64, 3, 2, 16, 16, grad=False), island)),
            ("conv2d", f"pi0-tiny SigLIP patch embed (3 views x 32, 64 px, patch 16), {tag}", policy,
             conv(nn.Conv2d(3, 64, 16, 16), _leaf(96, 3, 64, 64, grad=False), island)),
            ("conv1d", f"qwen-vla-small Gated-DeltaNet depthwise causal conv (k 4), {tag}", policy,
             conv(nn.Conv1d(512, 512, 4, groups=512, padding=3), _leaf(8, 512, t_small), island)),
        ]
    cases.append(("layer_norm+silu+mul", "elementwise, not cast by autocast (runs in its input's dtype)", "input dtype",
                  norm_silu(4096, 64)))
    return [{"op": op, "shape": shape, "policy": policy, "fn": fn} for op, shape, policy, fn in cases]


def matmul_peak(dtype: torch.dtype, n: int = 512, reps: int = 5) -> float:
    """GFLOP/s of one square matmul at ``dtype`` (best of ``reps``): the peak the MFU figures use."""
    a, b = torch.randn(n, n, dtype=dtype), torch.randn(n, n, dtype=dtype)
    a @ b
    best = float("inf")
    for _ in range(reps):
        start = time.perf_counter()
        a @ b
        best = min(best, time.perf_counter() - start)
    return 2 * n**3 / best / 1e9


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    from unified_vla.models.precision import native_bf16

    rows = []
    for case in op_cases():
        fn = case.pop("fn")
        _timed(fn, False), _timed(fn, True)  # warm-up (oneDNN primitive creation)
        times: dict[bool, list[float]] = {False: [], True: []}
        for _ in range(args.rounds):
            for bf16 in (False, True):
                times[bf16].append(_timed(fn, bf16))
        fp32, bf16 = statistics.median(times[False]), statistics.median(times[True])
        rows.append({**case, "fp32_ms": round(fp32 * 1e3, 3), "bf16_ms": round(bf16 * 1e3, 3),
                     "bf16_over_fp32": round(bf16 / fp32, 2), "slower_in_bf16": bf16 > fp32})
    result = {
        "bench": "precision_ops", "threads": args.threads, "rounds": args.rounds,
        "cpu": platform.processor() or platform.machine(), "native_bf16": native_bf16(),
        "matmul_peak_gflops": {"fp32": round(matmul_peak(torch.float32), 1),
                               "bf16": round(matmul_peak(torch.bfloat16), 1)},
        "kept_in_fp32": sorted({r["op"] for r in rows if r["policy"] == "fp32"}),
        "ops": rows,
    }
    print(json.dumps(result, indent=2))
    return result


if __name__ == "__main__":
    main()
