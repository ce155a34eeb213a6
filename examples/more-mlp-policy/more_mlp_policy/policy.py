"""An MLP behaviour-cloning policy that regresses a whole action chunk from the observation history.

It is a complete more backbone: its own imitation loss (MSE, MoRE's retain loss), an unchanged inference call,
its editable parameters, and normalisation statistics stored in the checkpoint.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import torch
from torch import nn

from more_framework.plugin_api import Policy


@dataclass
class MLPPolicyConfig:
    obs_dim: int
    action_dim: int
    n_obs_steps: int = 2
    horizon: int = 16
    n_action_steps: int = 8
    hidden: int = 256
    layers: int = 3
    obs_keys: tuple = ("state",)
    type: str = field(default="mlp_policy")

    def to_dict(self) -> dict:
        d = asdict(self)
        d["obs_keys"] = list(self.obs_keys)
        return d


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
        self.register_buffer("obs_mean", torch.zeros(c.obs_dim))
        self.register_buffer("obs_std", torch.ones(c.obs_dim))
        self.register_buffer("act_mean", torch.zeros(c.action_dim))
        self.register_buffer("act_std", torch.ones(c.action_dim))

    # the engine cuts training windows and runs the closed loop with these three
    n_obs_steps = property(lambda self: self.config.n_obs_steps)
    horizon = property(lambda self: self.config.horizon)
    n_action_steps = property(lambda self: self.config.n_action_steps)

    def _obs(self, obs: dict) -> torch.Tensor:
        x = torch.cat([obs[k].float() for k in self.config.obs_keys], dim=-1)
        return ((x - self.obs_mean) / self.obs_std).flatten(1)

    def predict_normalized(self, obs: dict) -> torch.Tensor:
        return self.net(self._obs(obs)).view(-1, self.config.horizon, self.config.action_dim)

    @torch.no_grad()
    def fit_normalizers(self, obs: dict, action: torch.Tensor) -> None:
        # called once by `more train` with every training window; the statistics live in buffers, so they are saved
        x = torch.cat([obs[k].float() for k in self.config.obs_keys], dim=-1).reshape(-1, self.config.obs_dim)
        self.obs_mean.copy_(x.mean(0))
        self.obs_std.copy_(x.std(0).clamp_min(1e-3))
        a = action.reshape(-1, self.config.action_dim)
        self.act_mean.copy_(a.mean(0))
        self.act_std.copy_(a.std(0).clamp_min(1e-3))

    def bc_loss(self, batch: dict, generator=None) -> torch.Tensor:
        # per sample, shape (B,): MoRE's retain term averages it, CPL weights it (no randomness to draw here)
        target = (batch["action"].float() - self.act_mean) / self.act_std
        return ((self.predict_normalized(batch["obs"]) - target) ** 2).mean(dim=(1, 2))

    @torch.no_grad()
    def predict_action_chunk(self, obs: dict, generator=None) -> torch.Tensor:
        # (B, n_action_steps, action_dim) in environment units, from the current step on; an edit never changes it
        a = self.predict_normalized(obs) * self.act_std + self.act_mean
        s = self.config.n_obs_steps - 1
        return a[:, s: s + self.config.n_action_steps]

    def editable_parameters(self):
        # what an edit may change (here every weight); trainable_parameters() is the Policy default: all of them
        return list(self.net.parameters())
