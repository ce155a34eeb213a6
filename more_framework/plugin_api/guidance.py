"""Sampler guidance: how a method that steers a backbone's *sampler* (DynaGuide, ``plugins/methods/dynaguide``)
reads that backbone and guides its inference, registered per backbone through the
``more_register_sampler_guidance`` hook (:mod:`.hookspecs`), from the backbone's own package or any other.

A :class:`SamplerGuidance` tells the method what a learned dynamics model ``h(c_t, a) -> final state`` sees of the
backbone (the observation embedding ``c_t``, the action space the sampler works in, that space's noising, the
outcome state) and builds the steered policy. :class:`GuidedPolicy` is the wrapper the built-in steered
policies share; its :meth:`~GuidedPolicy.guidance_grad` is ``grad_a G``, the gradient of the guidance metric
:func:`guidance_metric` through the dynamics model.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import ClassVar

import torch
from torch import nn

from .interfaces import Policy


def guidance_metric(pred: torch.Tensor, pos: torch.Tensor, neg: torch.Tensor | None, alpha: float) -> torch.Tensor:
    """Per-sample ``logsumexp(-d(pred, pos)/alpha) - logsumexp(-d(pred, neg)/alpha)`` (Euclidean distances)."""
    g = torch.logsumexp(-torch.cdist(pred, pos) / alpha, dim=1)
    if neg is not None and len(neg):
        g = g - torch.logsumexp(-torch.cdist(pred, neg) / alpha, dim=1)
    return g


def metric_gradient(dynamics: nn.Module, cond: torch.Tensor, x: torch.Tensor, pos: torch.Tensor,
                    neg: torch.Tensor | None, alpha: float) -> torch.Tensor:
    """``grad_x G(h(cond, x))`` for a batch of action chunks ``x`` (the dynamics model stays frozen)."""
    with torch.enable_grad():
        x = x.detach().requires_grad_(True)
        g = guidance_metric(dynamics(cond, x), pos, neg, alpha)
        (grad,) = torch.autograd.grad(g.sum(), x)
    return grad


class GuidedPolicy(Policy):
    """A base policy sampled with DynaGuide guidance: same inputs, outputs and chunking as the base; subclasses
    write ``sample_actions`` for their sampler. Nothing of it is editable (steering changes inference only)."""

    def __init__(self, base, dynamics: nn.Module, pos: torch.Tensor, neg: torch.Tensor | None,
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
    how that backbone's sampler is guided.

    Registered as a class through ``more_register_sampler_guidance``; :attr:`backbone` names the backbone it
    guides (one guidance per backbone), and the registry constructs it once, without arguments. ``base`` is always
    a policy of that backbone; observations are ``batch["obs"]``-style histories ``(B, n_obs_steps, ...)``
    (``final_state`` may be given a one-step history, the last step of an episode)."""

    #: the backbone (its ``Backbone.name``) whose policies this guidance reads and steers
    backbone: ClassVar[str]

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
    def steer(self, base: Policy, dynamics: nn.Module, pos: torch.Tensor, neg: torch.Tensor | None,
              scale: float, alpha: float, iterations: int) -> Policy:
        """The steered policy: ``base`` sampled with guidance toward ``pos`` and away from ``neg``."""
