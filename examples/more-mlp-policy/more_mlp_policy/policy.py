"""An MLP behaviour-cloning policy that regresses a whole action chunk from the observation history.

It is a complete more backbone: its own imitation loss (MSE, MoRE's retain loss), an unchanged inference call,
its editable parameters, and normalisation statistics stored in the checkpoint.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from more_framework.plugin_api import MeanStdNormalizer, Policy, PolicyConfig


@dataclass
class MLPPolicyConfig(PolicyConfig):
    # everything that describes the policy; saved as config.json (PolicyConfig gives to_dict / from_dict)
    obs_dim: int
    action_dim: int
    n_obs_steps: int = 2  # the engine reads these three from the config (Policy does it)
    horizon: int = 16
    n_action_steps: int = 8
    hidden: int = 256
    layers: int = 3
    obs_keys: tuple[str, ...] = ("state",)
    type: str = "mlp_policy"


class MLPPolicy(Policy):
    def __init__(self, config: MLPPolicyConfig):
        super().__init__()
        self.config = config
        c = config
        dims = [c.obs_dim * c.n_obs_steps] + [c.hidden] * c.layers
        layers = []
        for a, b in zip(dims[:-1], dims[1:]):
            layers += [nn.Linear(a, b), nn.ReLU()]
        layers.append(nn.Linear(dims[-1], c.horizon * c.action_dim))
        self.net = nn.Sequential(*layers)
        # statistics live in buffers, so they are saved with the weights
        self.obs_normalizer = MeanStdNormalizer(c.obs_dim)
        self.action_normalizer = MeanStdNormalizer(c.action_dim)

    def _obs(self, obs: dict) -> torch.Tensor:
        x = torch.cat([obs[k].float() for k in self.config.obs_keys], dim=-1)
        return self.obs_normalizer.normalize(x).flatten(1)

    def predict_normalized(self, obs: dict) -> torch.Tensor:
        return self.net(self._obs(obs)).view(-1, self.config.horizon, self.config.action_dim)

    def fit_normalizers(self, obs: dict, action: torch.Tensor) -> None:
        # called once by `more train` with every training window
        self.obs_normalizer.fit(torch.cat([obs[k].float() for k in self.config.obs_keys], dim=-1))
        self.action_normalizer.fit(action)

    def bc_loss(self, batch: dict, generator=None) -> torch.Tensor:
        # per sample, shape (B,): MoRE's retain term averages it, CPL weights it (no randomness to draw here)
        target = self.action_normalizer.normalize(batch["action"].float())
        return ((self.predict_normalized(batch["obs"]) - target) ** 2).mean(dim=(1, 2))

    @torch.no_grad()
    def predict_action_chunk(self, obs: dict, generator=None) -> torch.Tensor:
        # (B, n_action_steps, action_dim) in environment units, from the current step on; an edit never changes it
        return self.executed_chunk(self.action_normalizer.unnormalize(self.predict_normalized(obs)))

    def editable_parameters(self):
        # what an edit may change (here every weight); trainable_parameters() is the Policy default: all of them
        return list(self.net.parameters())
