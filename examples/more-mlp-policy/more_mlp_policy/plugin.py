"""The plugin module named by the entry point: hook implementations that register this package's classes."""

from __future__ import annotations

import torch

from more_framework import hookimpl
from more_framework.plugin_api import Backbone, FeatureExtractor, Labeler

from .policy import MLPPolicy, MLPPolicyConfig


class MLPPolicyBackbone(Backbone):
    """MLP action-chunk regression (a minimal third-party backbone)."""

    name = "mlp_policy"
    # build / save / load come from Backbone: policy_class(config_class(...)), config.json + model.safetensors
    policy_class = MLPPolicy
    config_class = MLPPolicyConfig

    def default_training(self):
        # recipe keys (docs/spec.md); those left out (weight_decay, betas, ema_*) are the framework defaults, and
        # `more train` prints where each value comes from
        return {"steps": 2000, "batch_size": 128, "lr": 1e-3, "warmup_steps": 100}


class MLPChunkFeatures(FeatureExtractor):
    """(normalised observation history, predicted normalised action chunk): differentiable into the MLP."""

    name = "mlp_chunk"
    supported_backbones = ("mlp_policy",)

    def features(self, policy, batch, generator=None):
        # (B, F), differentiable into the editable parameters: the redirect gradient flows through here
        return torch.cat([policy._obs(batch["obs"]), policy.predict_normalized(batch["obs"]).flatten(1)], dim=-1)


class FirstStepsLabeler(Labeler):
    """Labels an episode by which side of a line the first state coordinate ends up (a toy labeler)."""

    name = "threshold"

    def __init__(self, index: int = 0, threshold: float = 0.0, step: int = -1, below: str = "", above: str = ""):
        self.index, self.threshold, self.step, self.below, self.above = index, threshold, step, below, above

    def label(self, episodes, task):
        return [self.below if e.states[self.step, self.index] < self.threshold else self.above for e in episodes]


@hookimpl
def more_register_backbones():
    return [MLPPolicyBackbone]


@hookimpl
def more_register_feature_extractors():
    return [MLPChunkFeatures]


@hookimpl
def more_register_labelers():
    return [FirstStepsLabeler]
