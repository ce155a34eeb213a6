"""The ``diffusion_policy`` backbone plugin: build, save and load Diffusion Policies, and their training recipe."""

from __future__ import annotations

from more_framework.plugin_api import Backbone, vector_observation

from .config import DiffusionPolicyConfig
from .policy import DiffusionPolicy


class DiffusionPolicyBackbone(Backbone):
    """Diffusion Policy (Chi et al.): 1-D conditional UNet, DDPM training, DDIM sampling; state and image inputs.

    Save and load are the plugin API's defaults (``config.json`` + ``model.safetensors``). :meth:`build` adds the
    task's observation keys to :class:`DiffusionPolicyConfig`: the vector ones as ``obs_keys`` (the spec's, else
    every vector key, sorted) and the image ones (``(H, W, 3)``) as ``image_keys`` (the spec's, else every image
    key, sorted), with their sizes."""

    name = "diffusion_policy"
    #: parts of the UNet a spec's ``runtime.trainable`` may name (:meth:`DiffusionPolicy.trainable_group`)
    trainable_groups = ("film", "step_encoder", "down", "mid", "up", "final")
    policy_class = DiffusionPolicy
    config_class = DiffusionPolicyConfig

    export_formats = ("lerobot",)

    def build(self, config: dict, *, obs_shapes: dict[str, tuple], action_dim: int) -> DiffusionPolicy:
        cfg = dict(config)
        images = cfg.get("image_keys")
        if images is None:
            images = sorted(k for k, s in obs_shapes.items() if len(s) == 3 and s[-1] == 3)
        images = tuple(images)
        for k in images:
            if k not in obs_shapes:
                raise ValueError(f"image key {k!r} not produced by the task (it has {sorted(obs_shapes)})")
            if len(obs_shapes[k]) != 3 or obs_shapes[k][-1] != 3:
                raise ValueError(f"image key {k!r} has shape {obs_shapes[k]}; images are (H, W, 3)")
        shapes = {tuple(obs_shapes[k]) for k in images}
        if len(shapes) > 1:
            raise ValueError(f"image keys {list(images)} have different shapes {sorted(shapes)}; one encoder "
                             "takes one image size")
        vectors = cfg.get("obs_keys") or sorted(k for k, s in obs_shapes.items() if len(s) == 1)
        keys, dim = vector_observation(self.name, vectors, obs_shapes)
        cfg.update(obs_keys=keys, obs_dim=dim, action_dim=int(action_dim), image_keys=images,
                   image_shape=(3, *next(iter(shapes))[:2]) if images else ())
        cfg.setdefault("type", self.name)
        return DiffusionPolicy(DiffusionPolicyConfig.from_dict(cfg))

    def export(self, policy: DiffusionPolicy, source, directory, fmt: str, **options) -> list[str]:
        """``lerobot``: LeRobot's ``diffusion`` checkpoint (option ``state_dims``: how many observation entries are
        ``observation.state``; the rest become ``observation.environment_state``)."""
        from more_plugins.lerobot_diffusion.export import ExportError, export_diffusion_policy

        unknown = sorted(set(options) - {"state_dims"})
        if unknown:
            raise ExportError(f"unknown export options {unknown}; diffusion_policy takes state_dims")
        return export_diffusion_policy(policy, directory, options.get("state_dims"))

    def check_export(self, source, fmt: str, options: dict[str, str]) -> list[str]:
        """The export's problems from the entry's ``config.json`` alone (before its weights are loaded)."""
        import json
        from pathlib import Path

        from more_plugins.lerobot_diffusion.export import export_problems

        cfg = DiffusionPolicyConfig.from_dict(json.loads((Path(source) / "config.json").read_text()))
        return export_problems(cfg, options)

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
