"""Inference latency of policies, measured interleaved in one process so that the comparison is fair."""

from __future__ import annotations

import time

import numpy as np
import torch


@torch.no_grad()
def compare_latency(policies: dict, obs: dict[str, torch.Tensor], repeats: int = 30, warmup: int = 3) -> dict:
    """Seconds per ``predict_action_chunk`` call for each policy: the calls interleaved round-robin, the order
    reversed every other round. -> per policy the median, the 90th percentile and every round's wall time, and
    every round's CPU time of this process (``cpu_s``: what the call itself computed, whatever else the machine
    is running)."""
    times = {k: [] for k in policies}
    cpu = {k: [] for k in policies}
    for p in policies.values():
        p.eval()
        for _ in range(warmup):
            p.predict_action_chunk(obs, generator=torch.Generator().manual_seed(0))
    names = list(policies)
    for r in range(repeats):
        for k in (names if r % 2 == 0 else names[::-1]):
            g = torch.Generator().manual_seed(r)
            c0, t0 = time.process_time(), time.perf_counter()
            policies[k].predict_action_chunk(obs, generator=g)
            times[k].append(time.perf_counter() - t0)
            cpu[k].append(time.process_time() - c0)
    return {k: {"median_s": float(np.median(v)), "p90_s": float(np.percentile(v, 90)), "repeats": repeats,
                "times_s": [float(x) for x in v], "cpu_s": cpu[k]} for k, v in times.items()}


def ratio_spread(lat: dict, policy: str = "edited", reference: str = "base", clock: str = "wall") -> dict:
    """The 5th and 95th percentiles of the per-round ratios: the timing noise a ratio must be read against."""
    key = {"wall": "times_s", "cpu": "cpu_s"}[clock]
    r = np.asarray(lat[policy][key]) / np.maximum(np.asarray(lat[reference][key]), 1e-9)
    return {"p05": float(np.percentile(r, 5)), "p95": float(np.percentile(r, 95)), "rounds": int(len(r))}


def latency_ratio(lat: dict, policy: str = "edited", reference: str = "base", clock: str = "wall") -> float:
    """The median over rounds of ``policy``'s time over ``reference``'s in the same round (from
    :func:`compare_latency`; ``clock``: ``"wall"`` or ``"cpu"``): robust to load that changes during the
    measurement, which the ratio of the two medians is not. On a machine shared with other work the CPU-time
    ratio is the steadier one (a busy neighbour stretches wall time, not the CPU time of the call)."""
    key = {"wall": "times_s", "cpu": "cpu_s"}[clock]
    a, b = np.asarray(lat[policy][key]), np.asarray(lat[reference][key])
    return float(np.median(a / np.maximum(b, 1e-9)))


@torch.no_grad()
def count_flops(policy, obs: dict[str, torch.Tensor], seed: int = 0) -> int:
    """Floating-point operations of one ``predict_action_chunk`` call (``torch.utils.flop_counter``: matrix
    products and convolutions). Unlike a timing it is exact and repeatable, so it shows "zero added inference
    cost" on a busy machine: an edited policy has its base policy's count exactly."""
    from torch.utils.flop_counter import FlopCounterMode

    policy.eval()
    with FlopCounterMode(display=False) as counter:
        policy.predict_action_chunk(obs, generator=torch.Generator().manual_seed(seed))
    return int(counter.get_total_flops())
