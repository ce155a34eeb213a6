"""The ``vla_prefix_pool`` feature extractor: MoRE's classifier input for π0.5.

``r_theta(x)`` is the mean, over the valid image and prompt tokens, of PaliGemma's last-layer prefix hidden
states after the final RMSNorm, recomputed under the current policy. It is differentiable into the Gemma
decoder and the projector (what an edit changes); the vision tower is frozen and runs without autograd. It is
deterministic, so ``generator`` is not used.
"""

from __future__ import annotations

import torch

from more_framework.plugin_api import FeatureExtractor

from .policy import Pi05Policy


class VLAPrefixPool(FeatureExtractor):
    """Mean-pooled final-norm prefix hidden states ``(B, width)`` of the PaliGemma decoder."""

    name = "vla_prefix_pool"
    supported_backbones = ("pi05",)

    def features(self, policy: Pi05Policy, batch: dict, generator: torch.Generator | None = None) -> torch.Tensor:
        return policy.prefix_features(batch["obs"])
