"""What DynaGuide needs from a backbone, one implementation per sampler family (:mod:`.ddim`, :mod:`.flow`)."""

from __future__ import annotations

from abc import ABC, abstractmethod

import torch

from more_framework.plugin_api.interfaces import Policy

from .dynamics import DynamicsModel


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
