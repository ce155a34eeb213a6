"""Inference latency of policies, measured interleaved in one process so that the comparison is fair."""

from __future__ import annotations

import time

import numpy as np
import torch


@torch.no_grad()
def compare_latency(policies: dict, obs: dict[str, torch.Tensor], repeats: int = 30, warmup: int = 3) -> dict:
    """Median seconds per ``predict_action_chunk`` call for each policy, the calls interleaved round-robin."""
    times = {k: [] for k in policies}
    for p in policies.values():
        p.eval()
        for _ in range(warmup):
            p.predict_action_chunk(obs, generator=torch.Generator().manual_seed(0))
    for r in range(repeats):
        for k, p in policies.items():
            g = torch.Generator().manual_seed(r)
            t0 = time.perf_counter()
            p.predict_action_chunk(obs, generator=g)
            times[k].append(time.perf_counter() - t0)
    return {k: {"median_s": float(np.median(v)), "p90_s": float(np.percentile(v, 90)), "repeats": repeats}
            for k, v in times.items()}
