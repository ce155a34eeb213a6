"""Deployment metrics: SR (completed and in the desired set S) and TCR (completed, any mode)."""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Sequence

import numpy as np

#: two-sided 95 % normal quantile of the Wilson score intervals
Z95 = 1.959963984540054


def wilson_interval(k: int, n: int, z: float = Z95) -> tuple[float, float]:
    """95 % Wilson score interval of a binomial rate ``k / n``, in percent (``(nan, nan)`` for ``n == 0``)."""
    if n <= 0:
        return float("nan"), float("nan")
    p = k / n
    denom = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    # no success / no failure: the bound is exactly 0 / 100 (in floats centre - half is ~1e-17, not 0)
    low = 0.0 if k == 0 else max(0.0, centre - half)
    high = 1.0 if k == n else min(1.0, centre + half)
    return 100.0 * low, 100.0 * high


def pooled_rates(completed_in_target: int, completed: int, n: int) -> dict:
    """SR and TCR of ``n`` rollouts with their counts and 95 % Wilson intervals."""
    return {"n": n, "completed": completed, "completed_in_target": completed_in_target,
            "sr": 100.0 * completed_in_target / n if n else float("nan"),
            "tcr": 100.0 * completed / n if n else float("nan"),
            "sr_ci95": list(wilson_interval(completed_in_target, n)),
            "tcr_ci95": list(wilson_interval(completed, n))}


def rollout_summary(successes: Sequence[bool], modes: Sequence[str | None], target: Sequence[str]) -> dict:
    """SR and TCR of a set of rollouts for one desired set ``target``, with the counts behind them."""
    n = len(successes)
    if n != len(modes):
        raise ValueError("successes and modes differ in length")
    s = set(target)
    completed = sum(bool(x) for x in successes)
    aligned = sum(bool(x) and m in s for x, m in zip(successes, modes))
    return {
        **pooled_rates(aligned, completed, n),
        "modes": dict(Counter("unlabeled" if m is None else m for m in modes)),
        "modes_completed": dict(Counter("unlabeled" if m is None else m
                                        for x, m in zip(successes, modes) if x)),
    }


def avg_max(values: Sequence[float]) -> dict:
    v = np.asarray(list(values), dtype=float)
    return {"avg": float(v.mean()), "max": float(v.max())} if len(v) else {"avg": float("nan"), "max": float("nan")}


def seed_std(per_seed: Sequence[dict], key: str) -> float:
    """Standard deviation over training seeds of ``key`` (0 with one seed)."""
    v = np.asarray([d[key] for d in per_seed], dtype=float)
    return float(v.std(ddof=1)) if len(v) > 1 else 0.0
