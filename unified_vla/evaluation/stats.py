"""Success-rate statistics that stay honest at small episode counts."""

from __future__ import annotations

import math
from collections import defaultdict
from collections.abc import Iterable

Z_95 = 1.959963984540054  # two-sided 95% normal quantile


def wilson_interval(successes: int, trials: int, z: float = Z_95) -> tuple[float, float]:
    """Wilson score interval for a binomial proportion.

    Unlike the normal (Wald) interval it never leaves [0, 1] and does not collapse to a point at
    0/n or n/n, which matters for 20-100 evaluation episodes.
    """
    if trials <= 0:
        return (0.0, 1.0)
    if not 0 <= successes <= trials:
        raise ValueError(f"successes={successes} must lie within [0, trials={trials}]")
    p = successes / trials
    denom = 1.0 + z * z / trials
    centre = (p + z * z / (2 * trials)) / denom
    half = z * math.sqrt(p * (1 - p) / trials + z * z / (4 * trials * trials)) / denom
    low = 0.0 if successes == 0 else max(0.0, centre - half)  # exact bounds, no rounding residue
    high = 1.0 if successes == trials else min(1.0, centre + half)
    return (low, high)


def summarize(episodes: Iterable[dict]) -> dict:
    """``[{"instruction": str, "success": bool}, ...]`` -> overall and per-instruction rates."""
    episodes = list(episodes)
    by_instruction: dict[str, list[bool]] = defaultdict(list)
    for ep in episodes:
        by_instruction[ep["instruction"]].append(bool(ep["success"]))
    n, k = len(episodes), sum(bool(ep["success"]) for ep in episodes)
    low, high = wilson_interval(k, n)
    per = {}
    for instruction, results in sorted(by_instruction.items()):
        lo, hi = wilson_interval(sum(results), len(results))
        per[instruction] = {"episodes": len(results), "successes": sum(results),
                            "success_rate": sum(results) / len(results), "ci95": [lo, hi]}
    return {"episodes": n, "successes": k, "success_rate": (k / n) if n else 0.0,
            "ci95": [low, high], "per_instruction": per}
