"""DynaGuide's dynamics model and guidance metric (backbone-independent).

The model maps an observation embedding ``c_t`` and a (possibly noisy) normalised action chunk to the episode's
predicted final state; the metric scores a prediction by its log-sum-exp similarity to desired-mode final states
minus that to undesired-mode ones."""

from __future__ import annotations

import torch
from torch import nn


class DynamicsModel(nn.Module):
    """MLP ``(condition, flattened action chunk) -> final state`` (the backbone's normalised state space)."""

    def __init__(self, cond_dim: int, action_numel: int, out_dim: int, hidden: int = 256, layers: int = 3):
        super().__init__()
        dims = [cond_dim + action_numel] + [hidden] * layers
        mods = []
        for a, b in zip(dims[:-1], dims[1:]):
            mods += [nn.Linear(a, b), nn.LayerNorm(b), nn.SiLU()]
        mods.append(nn.Linear(dims[-1], out_dim))
        self.net = nn.Sequential(*mods)

    def forward(self, cond: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        return self.net(torch.cat([cond, action.flatten(1)], dim=-1))


def guidance_metric(pred: torch.Tensor, pos: torch.Tensor, neg: torch.Tensor | None, alpha: float) -> torch.Tensor:
    """Per-sample ``logsumexp(-d(pred, pos)/alpha) - logsumexp(-d(pred, neg)/alpha)`` (Euclidean distances)."""
    g = torch.logsumexp(-torch.cdist(pred, pos) / alpha, dim=1)
    if neg is not None and len(neg):
        g = g - torch.logsumexp(-torch.cdist(pred, neg) / alpha, dim=1)
    return g


def metric_gradient(dynamics: DynamicsModel, cond: torch.Tensor, x: torch.Tensor, pos: torch.Tensor,
                    neg: torch.Tensor | None, alpha: float) -> torch.Tensor:
    """``grad_x G(h(cond, x))`` for a batch of action chunks ``x`` (the dynamics model stays frozen)."""
    with torch.enable_grad():
        x = x.detach().requires_grad_(True)
        g = guidance_metric(dynamics(cond, x), pos, neg, alpha)
        (grad,) = torch.autograd.grad(g.sum(), x)
    return grad
