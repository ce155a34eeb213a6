"""Inference latency of policies, measured interleaved in one process so that the comparison is fair."""

from __future__ import annotations

import time

import numpy as np
import torch


@torch.no_grad()
def compare_latency(policies: dict, obs: dict[str, torch.Tensor], repeats: int = 30, warmup: int = 3) -> dict:
    """Seconds per ``predict_action_chunk`` call for each policy: the calls interleaved round-robin, the order
    reversed every other round. -> per policy the median, the 90th percentile and every round's time."""
    times = {k: [] for k in policies}
    for p in policies.values():
        p.eval()
        for _ in range(warmup):
            p.predict_action_chunk(obs, generator=torch.Generator().manual_seed(0))
    names = list(policies)
    for r in range(repeats):
        for k in (names if r % 2 == 0 else names[::-1]):
            g = torch.Generator().manual_seed(r)
            t0 = time.perf_counter()
            policies[k].predict_action_chunk(obs, generator=g)
            times[k].append(time.perf_counter() - t0)
    return {k: {"median_s": float(np.median(v)), "p90_s": float(np.percentile(v, 90)), "repeats": repeats,
                "times_s": [float(x) for x in v]} for k, v in times.items()}


def latency_ratio(lat: dict, policy: str = "edited", reference: str = "base") -> float:
    """The median over rounds of ``policy``'s time over ``reference``'s in the same round (from
    :func:`compare_latency`): robust to load that changes during the measurement, which the ratio of the two
    medians is not."""
    a, b = np.asarray(lat[policy]["times_s"]), np.asarray(lat[reference]["times_s"])
    return float(np.median(a / b))
