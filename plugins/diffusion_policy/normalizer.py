"""Min-max normalisation to [-1, 1] (Diffusion Policy's ``limits`` mode), stored as buffers in the checkpoint."""

from __future__ import annotations

import torch
from torch import nn


class RangeNormalizer(nn.Module):
    def __init__(self, dim: int, eps: float = 1e-4):
        super().__init__()
        self.register_buffer("low", -torch.ones(dim))
        self.register_buffer("high", torch.ones(dim))
        self.eps = eps

    @torch.no_grad()
    def fit(self, data: torch.Tensor) -> RangeNormalizer:
        flat = data.reshape(-1, data.shape[-1]).float()
        low, high = flat.min(0).values, flat.max(0).values
        # a constant dimension maps to 0 instead of dividing by zero
        span = (high - low).clamp_min(self.eps)
        mid = (high + low) / 2
        self.low.copy_(mid - span / 2)
        self.high.copy_(mid + span / 2)
        return self

    def normalize(self, x: torch.Tensor) -> torch.Tensor:
        return (x - self.low) / (self.high - self.low) * 2 - 1

    def unnormalize(self, x: torch.Tensor) -> torch.Tensor:
        return (x + 1) / 2 * (self.high - self.low) + self.low
