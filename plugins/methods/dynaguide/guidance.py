"""What DynaGuide needs from a backbone (one `SamplerGuidance` per sampler family: :mod:`.ddim`, :mod:`.flow`) and the
steered-policy wrapper their guided samplers share."""

from __future__ import annotations

from abc import ABC, abstractmethod

import torch

from more_framework.plugin_api import Policy

from .dynamics import DynamicsModel, metric_gradient


class GuidedPolicy(Policy):
    """A base policy sampled with DynaGuide guidance: same inputs, outputs and chunking as the base; subclasses
    write ``sample_actions`` for their sampler. Nothing of it is editable (steering changes inference only)."""

    def __init__(self, base, dynamics: DynamicsModel, pos: torch.Tensor, neg: torch.Tensor | None,
                 scale: float, alpha: float, iterations: int):
        super().__init__()
        self.base = base
        self.dynamics = dynamics
        self.register_buffer("pos", pos)
        self.register_buffer("neg", neg if neg is not None else torch.zeros(0, pos.shape[1]))
        self.scale, self.alpha, self.iterations = scale, alpha, iterations
        self.config = base.config

    n_obs_steps = property(lambda self: self.base.n_obs_steps)
    horizon = property(lambda self: self.base.horizon)
    n_action_steps = property(lambda self: self.base.n_action_steps)

    def bc_loss(self, batch, generator=None):
        return self.base.bc_loss(batch, generator=generator)

    def editable_parameters(self):
        return []

    def guidance_grad(self, cond: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
        """``grad_x G`` of the guidance metric for action chunks ``x`` under observation embedding ``cond``."""
        return metric_gradient(self.dynamics, cond, x, self.pos, self.neg, self.alpha)


class SamplerGuidance(ABC):
    """How the dynamics model sees a backbone (observation embedding, action space, noising, final state) and
    how that backbone's sampler is guided."""

    @abstractmethod
    def condition(self, base: Policy, obs: dict) -> torch.Tensor:
        """Observation embedding ``c_t`` ``(B, D)`` the dynamics model is conditioned on."""

    @abstractmethod
    def clean_actions(self, base: Policy, action: torch.Tensor) -> torch.Tensor:
        """Action chunks in the space the sampler works in, ``(B, H, A)``."""

    @abstractmethod
    def noised(self, base: Policy, x0: torch.Tensor, generator: torch.Generator) -> torch.Tensor:
        """``x0`` noised at a random level of the sampler's forward process (noisy-action augmentation)."""

    @abstractmethod
    def final_state(self, base: Policy, obs: dict) -> torch.Tensor:
        """The normalised state ``(B, S)`` of the last step of each observation window (the outcome predicted)."""

    @abstractmethod
    def steer(self, base: Policy, dynamics: DynamicsModel, pos: torch.Tensor, neg: torch.Tensor | None,
              scale: float, alpha: float, iterations: int) -> Policy:
        """The steered policy: ``base`` sampled with guidance toward ``pos`` and away from ``neg``."""
