"""The plugin module named by the entry point: hook implementations that register this package's classes."""

from __future__ import annotations

import json
from pathlib import Path

import torch
from safetensors.torch import load_file, save_file

from more_framework import hookimpl
from more_framework.plugin_api import Backbone, FeatureExtractor, Labeler

from .policy import MLPPolicy, MLPPolicyConfig


class MLPPolicyBackbone(Backbone):
    """MLP action-chunk regression (a minimal third-party backbone)."""

    name = "mlp_policy"

    def build(self, config, *, obs_shapes, action_dim):
        keys = tuple(config.get("obs_keys") or sorted(obs_shapes))
        cfg = {k: v for k, v in config.items() if k != "obs_keys"}
        return MLPPolicy(MLPPolicyConfig(obs_dim=sum(obs_shapes[k][0] for k in keys), action_dim=action_dim,
                                         obs_keys=keys, **cfg))

    def save(self, policy, directory):
        # `directory` is an empty staging folder the zoo renames into place; return the names written
        directory = Path(directory)
        (directory / "config.json").write_text(json.dumps(policy.config.to_dict()))
        save_file({k: v.contiguous() for k, v in policy.state_dict().items()}, str(directory / "model.safetensors"))
        return ["config.json", "model.safetensors"]

    def load(self, directory):
        directory = Path(directory)
        cfg = json.loads((directory / "config.json").read_text())
        cfg.pop("type", None)
        cfg["obs_keys"] = tuple(cfg["obs_keys"])
        policy = MLPPolicy(MLPPolicyConfig(**cfg))
        policy.load_state_dict(load_file(str(directory / "model.safetensors")))
        return policy.eval()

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
