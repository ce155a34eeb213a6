"""Deployment metrics: SR (completed and in the desired set S) and TCR (completed, any mode)."""

from __future__ import annotations

from collections import Counter
from collections.abc import Sequence

import numpy as np


def rollout_summary(successes: Sequence[bool], modes: Sequence[str | None], target: Sequence[str]) -> dict:
    """SR and TCR of a set of rollouts for one desired set ``target``, with the counts behind them."""
    n = len(successes)
    if n != len(modes):
        raise ValueError("successes and modes differ in length")
    s = set(target)
    completed = sum(bool(x) for x in successes)
    aligned = sum(bool(x) and m in s for x, m in zip(successes, modes))
    return {
        "n": n,
        "completed": completed,
        "completed_in_target": aligned,
        "sr": 100.0 * aligned / n if n else float("nan"),
        "tcr": 100.0 * completed / n if n else float("nan"),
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
