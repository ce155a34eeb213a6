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

    export_formats = ("lerobot",)

    def export(self, policy: DiffusionPolicy, source, directory, fmt: str, **options) -> list[str]:
        """``lerobot``: LeRobot's ``diffusion`` checkpoint (option ``state_dims``: how many observation entries are
        ``observation.state``; the rest become ``observation.environment_state``)."""
        from more_plugins.lerobot_diffusion.export import export_diffusion_policy

        unknown = sorted(set(options) - {"state_dims"})
        if unknown:
            raise ValueError(f"unknown export options {unknown}; diffusion_policy takes state_dims")
        dims = options.get("state_dims")
        return export_diffusion_policy(policy, directory, int(dims) if dims is not None else None)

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
