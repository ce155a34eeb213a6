"""The configuration of a LeRobot Diffusion Policy checkpoint, as this backbone reads it.

A LeRobot ``diffusion`` checkpoint's ``config.json`` describes the policy fully (LeRobot's ``DiffusionConfig``).
:class:`LeRobotDiffusionConfig` takes the fields the model needs from it, checks them, and keeps the whole file
(``lerobot``) so that an edited checkpoint is written back with the config it was loaded with. ``observation_keys``
maps LeRobot's input features (``observation.state``, ``observation.images.<camera>``) to the task's observation
keys; by default ``observation.`` is cut (``observation.state`` -> ``state``), as for LeRobotDataset features.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from more_framework.plugin_api import PolicyConfig


class LeRobotConfigError(ValueError):
    """A LeRobot config this backbone cannot run exactly as LeRobot would; the message says which field."""


@dataclass
class LeRobotDiffusionConfig(PolicyConfig):
    input_features: dict
    output_features: dict
    n_obs_steps: int = 2
    horizon: int = 16
    n_action_steps: int = 8
    normalization_mapping: dict = field(default_factory=lambda: {"VISUAL": "MEAN_STD", "STATE": "MIN_MAX",
                                                                 "ACTION": "MIN_MAX"})
    vision_backbone: str = "resnet18"
    resize_shape: tuple[int, ...] | None = None
    crop_shape: tuple[int, ...] | None = None
    use_group_norm: bool = True
    pretrained_backbone_weights: str | None = None
    spatial_softmax_num_keypoints: int = 32
    use_separate_rgb_encoder_per_camera: bool = False
    down_dims: tuple[int, ...] = (512, 1024, 2048)
    kernel_size: int = 5
    n_groups: int = 8
    diffusion_step_embed_dim: int = 128
    use_film_scale_modulation: bool = True
    noise_scheduler_type: str = "DDPM"
    num_train_timesteps: int = 100
    beta_schedule: str = "squaredcos_cap_v2"
    beta_start: float = 0.0001
    beta_end: float = 0.02
    prediction_type: str = "epsilon"
    clip_sample: bool = True
    clip_sample_range: float = 1.0
    num_inference_steps: int | None = None
    observation_keys: dict = field(default_factory=dict)
    lerobot: dict = field(default_factory=dict)

    def __post_init__(self):
        for k in ("down_dims", "resize_shape", "crop_shape"):
            v = getattr(self, k)
            setattr(self, k, tuple(int(x) for x in v) if v is not None else None)
        if self.prediction_type != "epsilon":
            raise LeRobotConfigError(f"prediction_type {self.prediction_type!r} is not supported (epsilon is: MoRE's "
                                     "features reconstruct the clean chunk from the predicted noise)")
        if self.noise_scheduler_type not in ("DDPM", "DDIM"):
            raise LeRobotConfigError(f"noise_scheduler_type {self.noise_scheduler_type!r}: LeRobot has DDPM and DDIM")
        if self.num_inference_steps is None:
            self.num_inference_steps = self.num_train_timesteps
        if self.cameras and self.pretrained_backbone_weights and self.use_group_norm:
            raise LeRobotConfigError("pretrained_backbone_weights with use_group_norm: LeRobot refuses it too")
        if not self.observation_keys:
            self.observation_keys = {k: k.removeprefix("observation.") for k in self.input_features}
        missing = [k for k in self.input_features if k not in self.observation_keys]
        if missing:
            raise LeRobotConfigError(f"observation_keys does not map the input features {missing}")
        if self.state_feature is None:
            raise LeRobotConfigError("the checkpoint has no STATE input feature (LeRobot's Diffusion Policy needs "
                                     "observation.state)")

    # ------------------------------------------------------------------------------------------ features
    def _of(self, kind: str) -> list[str]:
        return [k for k, f in self.input_features.items() if str(f.get("type", "")).upper() == kind]

    @property
    def cameras(self) -> list[str]:
        """LeRobot's image features, in its order (``config.image_features``)."""
        return self._of("VISUAL")

    @property
    def state_feature(self) -> str | None:
        s = self._of("STATE")
        return s[0] if s else None

    @property
    def env_feature(self) -> str | None:
        s = self._of("ENV")
        return s[0] if s else None

    def shape(self, feature: str) -> tuple[int, ...]:
        f = self.input_features.get(feature) or self.output_features[feature]
        return tuple(int(n) for n in f["shape"])

    @property
    def action_dim(self) -> int:
        return self.shape("action")[0]

    @classmethod
    def from_lerobot(cls, cfg: dict, observation_keys: dict | None = None) -> LeRobotDiffusionConfig:
        """From a LeRobot ``config.json`` (``type: diffusion``); unknown LeRobot fields are kept, not used."""
        if cfg.get("type") != "diffusion":
            raise LeRobotConfigError(f"config.json has type {cfg.get('type')!r}, not LeRobot's 'diffusion'")
        if "action" not in (cfg.get("output_features") or {}):
            raise LeRobotConfigError("config.json has no output feature 'action'")
        names = set(cls.__dataclass_fields__) - {"observation_keys", "lerobot"}
        return cls(**{k: v for k, v in cfg.items() if k in names}, observation_keys=dict(observation_keys or {}),
                   lerobot=dict(cfg))

    def to_dict(self) -> dict:
        """What this backbone's ``config.json`` holds: LeRobot's own config, unchanged."""
        return dict(self.lerobot)
