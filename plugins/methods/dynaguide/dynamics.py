"""DynaGuide's dynamics model and guidance metric (backbone-independent; the metric is defined in
:mod:`more_framework.plugin_api.guidance` and re-exported here).

The model maps an observation embedding ``c_t`` and a (possibly noisy) normalised action chunk to the episode's
predicted final state; the metric scores a prediction by its log-sum-exp similarity to desired-mode final states
minus that to undesired-mode ones."""

from __future__ import annotations

import torch
from torch import nn

# the metric and its gradient are part of the plugin API (a third-party SamplerGuidance's sampler uses them)
from more_framework.plugin_api import guidance_metric, metric_gradient

__all__ = ["DynamicsModel", "guidance_metric", "metric_gradient"]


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
