"""Per-dimension affine normalisation of states and actions, stored as checkpoint buffers.

``normalize(x) = (x - offset) / scale`` with the statistics of the chosen mode:
``min_max`` maps ``[min, max]`` to ``[-1, 1]``; ``mean_std`` gives zero mean, unit variance; ``quantiles`` maps
``[q01, q99]`` to ``[-1, 1]`` (π0.5's recipe in openpi / LeRobot); ``identity`` leaves values as they are.
"""

from __future__ import annotations

import torch
from torch import nn


class AffineNormalizer(nn.Module):
    def __init__(self, dim: int, mode: str = "min_max", eps: float = 1e-6):
        super().__init__()
        self.mode, self.eps = mode, eps
        self.register_buffer("offset", torch.zeros(dim))
        self.register_buffer("scale", torch.ones(dim))

    @torch.no_grad()
    def fit(self, data: torch.Tensor) -> AffineNormalizer:
        """Statistics of ``data`` (``(..., dim)``) for this normaliser's mode."""
        flat = data.reshape(-1, data.shape[-1]).float()
        if self.mode == "min_max":
            stats = {"min": flat.min(0).values, "max": flat.max(0).values}
        elif self.mode == "mean_std":
            stats = {"mean": flat.mean(0), "std": flat.std(0, unbiased=False)}
        elif self.mode == "quantiles":
            q = torch.quantile(flat, torch.tensor([0.01, 0.99]), dim=0)
            stats = {"q01": q[0], "q99": q[1]}
        else:
            stats = {}
        return self.set_stats(stats)

    @torch.no_grad()
    def set_stats(self, stats: dict[str, torch.Tensor]) -> AffineNormalizer:
        """Set ``offset`` / ``scale`` from named statistics (``min``/``max``, ``mean``/``std``, ``q01``/``q99``)."""
        n = self.offset.shape[0]

        def get(k):
            if k not in stats:
                raise KeyError(f"{self.mode} normalisation needs the statistic {k!r} (have {sorted(stats)})")
            v = torch.as_tensor(stats[k], dtype=torch.float32).reshape(-1)
            if v.shape[0] < n:
                raise ValueError(f"statistic {k!r} has {v.shape[0]} entries, need {n}")
            return v[:n].to(self.offset.device)

        if self.mode == "identity":
            offset, scale = torch.zeros(n), torch.ones(n)
        elif self.mode == "mean_std":
            offset, scale = get("mean"), get("std") + self.eps
        elif self.mode == "quantiles":  # openpi: (x - q01) / (q99 - q01 + eps) * 2 - 1
            lo, hi = get("q01"), get("q99")
            offset, scale = (hi + lo) / 2, (hi - lo + self.eps) / 2
        else:  # a constant dimension maps to 0 instead of dividing by zero
            lo, hi = get("min"), get("max")
            offset, scale = (hi + lo) / 2, ((hi - lo) / 2).clamp_min(self.eps)
        self.offset.copy_(offset)
        self.scale.copy_(scale)
        return self

    def normalize(self, x: torch.Tensor) -> torch.Tensor:
        return (x - self.offset) / self.scale

    def unnormalize(self, x: torch.Tensor) -> torch.Tensor:
        return x * self.scale + self.offset
