"""The ``dp_action_reconstruction`` feature extractor: MoRE's classifier input for Diffusion Policy.

``r_theta(x) = (c_t, x0_hat_theta)``: the policy condition (the normalised observation history, independent of
the weights) and the clean action chunk reconstructed from the denoiser's noise prediction at a diffusion step
drawn uniformly from the training schedule. ``x0_hat`` keeps its autograd path into the UNet, so a loss on the
classifier's output reaches the policy weights.
"""

from __future__ import annotations

import torch

from more_framework.plugin_api import FeatureExtractor

from .policy import DiffusionPolicy


class DPActionReconstruction(FeatureExtractor):
    """(condition c_t, predicted clean action chunk x0-hat) at a uniformly drawn diffusion step."""

    name = "dp_action_reconstruction"
    supported_backbones = ("diffusion_policy", "lerobot_diffusion")

    def features(self, policy: DiffusionPolicy, batch: dict, generator: torch.Generator | None = None,
                 timesteps: torch.Tensor | None = None, noise: torch.Tensor | None = None) -> torch.Tensor:
        cond, _, _, t, x_t, eps_hat = policy.noisy_prediction(batch, timesteps=timesteps, noise=noise,
                                                              generator=generator)
        x0_hat = policy.predicted_clean_action(x_t, eps_hat, t)
        return torch.cat([cond, x0_hat.flatten(1)], dim=-1)
