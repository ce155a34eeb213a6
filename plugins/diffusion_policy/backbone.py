"""The ``diffusion_policy`` backbone plugin: build, save and load Diffusion Policies, and their training recipe."""

from __future__ import annotations

from more_framework.plugin_api import Backbone

from .config import DiffusionPolicyConfig
from .policy import DiffusionPolicy


class DiffusionPolicyBackbone(Backbone):
    """Diffusion Policy (Chi et al.): 1-D conditional UNet, DDPM training, DDIM sampling.

    Build, save and load are the plugin API's defaults: the config is :class:`DiffusionPolicyConfig` with the
    task's vector observation keys and sizes, the checkpoint ``config.json`` + ``model.safetensors``."""

    name = "diffusion_policy"
    policy_class = DiffusionPolicy
    config_class = DiffusionPolicyConfig

    def default_training(self) -> dict:
        return {
            "steps": 20000,
            "batch_size": 128,
            "lr": 5e-4,
            "weight_decay": 1e-6,
            "betas": [0.95, 0.999],
            "warmup_steps": 500,
            "ema_power": 0.75,
            "ema_max_decay": 0.9999,
        }
