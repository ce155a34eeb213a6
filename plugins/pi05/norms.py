"""Gemma's RMS norms: the plain one with a ``(1 + weight)`` scale, and π0.5's adaptive one (adaRMS) whose scale,
shift and residual gate are predicted from a conditioning vector (the flow-matching time embedding).

Both return ``(normed, gate)`` so that a decoder layer treats them alike: the residual update is
``x + y`` when ``gate`` is ``None`` and ``x + gate * y`` otherwise. The statistics are computed in float32.
"""

from __future__ import annotations

import torch
from torch import nn


def rms_normalize(x: torch.Tensor, eps: float) -> torch.Tensor:
    """``x / sqrt(mean(x^2) + eps)`` over the last dimension, in float32."""
    x = x.float()
    return x * torch.rsqrt(x.pow(2).mean(-1, keepdim=True) + eps)


class GemmaRMSNorm(nn.Module):
    """``rms_normalize(x) * (1 + weight)``; ``weight`` starts at zero (identity scale)."""

    def __init__(self, dim: int, eps: float = 1e-6):
        super().__init__()
        self.eps = eps
        self.weight = nn.Parameter(torch.zeros(dim))

    def forward(self, x: torch.Tensor, cond: torch.Tensor | None = None) -> tuple[torch.Tensor, None]:
        if cond is not None:
            raise ValueError("a plain Gemma RMSNorm takes no conditioning")
        y = rms_normalize(x, self.eps) * (1.0 + self.weight.float())
        return y.to(x.dtype), None


class AdaptiveRMSNorm(nn.Module):
    """adaRMS: ``rms_normalize(x) * (1 + scale) + shift`` with ``(scale, shift, gate) = dense(cond)``.

    ``dense`` maps the conditioning vector ``(B, cond_dim)`` to ``3 * dim`` values, split in that order; the
    gate multiplies the residual branch that follows the norm. ``dense`` starts at zero, so every residual branch
    of the expert is closed at initialisation (as in openpi).
    """

    def __init__(self, dim: int, cond_dim: int, eps: float = 1e-6):
        super().__init__()
        self.eps = eps
        self.dim = dim
        self.dense = nn.Linear(cond_dim, 3 * dim)
        nn.init.zeros_(self.dense.weight)
        nn.init.zeros_(self.dense.bias)

    def forward(self, x: torch.Tensor, cond: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        if cond is None:
            raise ValueError("an adaptive RMSNorm needs its conditioning vector")
        mod = self.dense(cond)
        if x.ndim == 3:
            mod = mod[:, None, :]
        scale, shift, gate = mod.chunk(3, dim=-1)
        y = rms_normalize(x, self.eps) * (1.0 + scale.float()) + shift.float()
        return y.to(x.dtype), gate.to(x.dtype)


def gated_residual(x: torch.Tensor, y: torch.Tensor, gate: torch.Tensor | None) -> torch.Tensor:
    """``x + y``, or ``x + gate * y`` after an adaptive norm."""
    return x + y if gate is None else x + y * gate
