"""Normalisers a policy keeps as buffers (so its statistics are saved in ``model.safetensors`` with the weights).

Fit them once on the training windows in :meth:`Policy.fit_normalizers` (``more train`` calls it before training
from scratch); an edit never refits them.
"""

from __future__ import annotations

import torch
from torch import nn


class RangeNormalizer(nn.Module):
    """Min-max normalisation to [-1, 1] (Diffusion Policy's ``limits`` mode); buffers ``low`` and ``high``."""

    def __init__(self, dim: int, eps: float = 1e-4):
        super().__init__()
        self.register_buffer("low", -torch.ones(dim))
        self.register_buffer("high", torch.ones(dim))
        self.eps = eps

    @torch.no_grad()
    def fit(self, data: torch.Tensor) -> RangeNormalizer:
        """Statistics over every leading dimension of ``data`` (``(..., dim)``)."""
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


class MeanStdNormalizer(nn.Module):
    """Standardisation ``(x - mean) / std`` with ``std`` clamped below at ``min_std``; buffers ``mean`` and ``std``."""

    def __init__(self, dim: int, min_std: float = 1e-3):
        super().__init__()
        self.register_buffer("mean", torch.zeros(dim))
        self.register_buffer("std", torch.ones(dim))
        self.min_std = min_std

    @torch.no_grad()
    def fit(self, data: torch.Tensor) -> MeanStdNormalizer:
        """Statistics over every leading dimension of ``data`` (``(..., dim)``)."""
        flat = data.reshape(-1, data.shape[-1]).float()
        self.mean.copy_(flat.mean(0))
        self.std.copy_(flat.std(0).clamp_min(self.min_std))
        return self

    def normalize(self, x: torch.Tensor) -> torch.Tensor:
        return (x - self.mean) / self.std

    def unnormalize(self, x: torch.Tensor) -> torch.Tensor:
        return x * self.std + self.mean
