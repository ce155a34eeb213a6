"""LeRobot's Diffusion Policy, run with our Diffusion Policy wrapper.

The model is LeRobot's: observation condition = per observation step, the normalised state, the image features of
every camera (one shared encoder, or one per camera) and the normalised environment state, flattened over the
steps; the same 1-D conditional UNet as our Diffusion Policy (FiLM scale optional, the last block with 8 groups);
LeRobot's noise scheduler (DDPM or DDIM, one instance for noising and sampling as in LeRobot). Normalisation is
LeRobot's preprocessor written out: ``MEAN_STD`` / ``MIN_MAX`` / quantiles per feature type, with its epsilon.

Training loss, MoRE's features, the anchor and sampling are :class:`~more_plugins.diffusion_policy.policy.
DiffusionPolicy`'s: they read ``condition``, ``model``, the schedulers and the action normaliser only.
"""

from __future__ import annotations

import torch
from diffusers import DDIMScheduler, DDPMScheduler
from torch import nn

from more_framework.plugin_api import Policy
from more_plugins.diffusion_policy.policy import DiffusionPolicy
from more_plugins.diffusion_policy.unet import ConditionalUnet1D
from more_plugins.diffusion_policy.vision import RgbEncoder
from more_plugins.pi05.normalizer import foreign_affine

from .config import LeRobotDiffusionConfig


class Affine(nn.Module):
    """``(x - offset) / scale`` with statistics of any shape (``(D,)`` for vectors, ``(3, 1, 1)`` for images)."""

    def __init__(self, shape: tuple[int, ...]):
        super().__init__()
        self.register_buffer("offset", torch.zeros(shape), persistent=False)
        self.register_buffer("scale", torch.ones(shape), persistent=False)

    def set(self, offset: torch.Tensor, scale: torch.Tensor) -> None:
        self.offset.copy_(offset.reshape(self.offset.shape))
        self.scale.copy_(scale.reshape(self.scale.shape))

    def normalize(self, x: torch.Tensor) -> torch.Tensor:
        return (x - self.offset) / self.scale

    def unnormalize(self, x: torch.Tensor) -> torch.Tensor:
        return x * self.scale + self.offset


def _scheduler(cfg: LeRobotDiffusionConfig):
    cls = DDPMScheduler if cfg.noise_scheduler_type == "DDPM" else DDIMScheduler
    return cls(num_train_timesteps=cfg.num_train_timesteps, beta_start=cfg.beta_start, beta_end=cfg.beta_end,
               beta_schedule=cfg.beta_schedule, clip_sample=cfg.clip_sample, clip_sample_range=cfg.clip_sample_range,
               prediction_type=cfg.prediction_type)


class LeRobotDiffusionPolicy(DiffusionPolicy):
    def __init__(self, config: LeRobotDiffusionConfig):
        Policy.__init__(self)  # DiffusionPolicy's own constructor builds its state-only model
        self.config = c = config
        cams = c.cameras
        cond = c.shape(c.state_feature)[0] + (c.shape(c.env_feature)[0] if c.env_feature else 0)
        if cams:
            shapes = {tuple(c.shape(k)) for k in cams}
            if len(shapes) != 1:
                raise ValueError(f"cameras of different shapes {sorted(shapes)}: LeRobot requires one shape")

            def enc():
                return RgbEncoder(c.shape(cams[0]), c.vision_backbone, c.use_group_norm,
                                  c.spatial_softmax_num_keypoints, c.crop_shape, c.resize_shape)

            self.rgb_encoder = nn.ModuleList([enc() for _ in cams]) if c.use_separate_rgb_encoder_per_camera \
                else enc()
            cond += len(cams) * c.spatial_softmax_num_keypoints * 2
        self.model = ConditionalUnet1D(input_dim=c.action_dim, global_cond_dim=cond * c.n_obs_steps,
                                       diffusion_step_embed_dim=c.diffusion_step_embed_dim, down_dims=c.down_dims,
                                       kernel_size=c.kernel_size, n_groups=c.n_groups,
                                       film_scale=c.use_film_scale_modulation, final_groups=8)
        self.state_normalizer = Affine((c.shape(c.state_feature)[0],))
        self.env_normalizer = Affine((c.shape(c.env_feature)[0],)) if c.env_feature else None
        self.image_normalizers = nn.ModuleDict({k.replace(".", "__"): Affine((c.shape(k)[0], 1, 1)) for k in cams})
        self.action_normalizer = Affine((c.action_dim,))
        # LeRobot noises and samples with one scheduler; two instances, so that sampling never changes training's
        self.noise_scheduler, self.inference_scheduler = _scheduler(c), _scheduler(c)
        self.register_buffer("alphas_cumprod", self.noise_scheduler.alphas_cumprod.clone().float(),
                             persistent=False)

    # ------------------------------------------------------------------------------------ normalisation
    def set_statistics(self, stats: dict[str, dict[str, torch.Tensor]], modes: dict[str, str]) -> None:
        """The normalisers from LeRobot's statistics and ``{feature type: mode}``; a missing statistic is an error
        naming the feature."""
        c = self.config

        def affine(feature: str, kind: str, module: Affine) -> None:
            mode = modes.get(kind, "IDENTITY")
            dim = module.offset.numel()
            offset, scale = foreign_affine("lerobot", mode, stats.get(feature, {}), dim, what=feature)
            module.set(offset, scale)

        affine(c.state_feature, "STATE", self.state_normalizer)
        if c.env_feature:
            affine(c.env_feature, "ENV", self.env_normalizer)
        for k in c.cameras:
            affine(k, "VISUAL", self.image_normalizers[k.replace(".", "__")])
        affine("action", "ACTION", self.action_normalizer)

    def fit_normalizers(self, obs, action) -> None:
        raise NotImplementedError("a LeRobot Diffusion Policy keeps the statistics it was trained with (its "
                                  "preprocessor); train it with LeRobot")

    # -------------------------------------------------------------------------------------- condition
    def _key(self, feature: str) -> str:
        return self.config.observation_keys[feature]

    def frozen_inputs(self, obs: dict) -> dict[str, torch.Tensor]:
        """None: this policy's encoder (LeRobot's ``rgb_encoder``) is not read from a cache."""
        return {}

    def image_features(self, obs: dict[str, torch.Tensor]) -> torch.Tensor:
        """``(B, n_obs_steps, cameras * 2 num_kp)``: the cameras' uint8 HWC (or float [0, 1]) frames, to [0, 1]
        channels first, normalised, through the encoder(s)."""
        c, s = self.config, self.n_obs_steps
        imgs = []
        for k in c.cameras:
            x = obs[self._key(k)][:, :s].to(self.device)
            x = (x.float() / 255.0 if not x.is_floating_point() else x.float()).permute(0, 1, 4, 2, 3)
            imgs.append(self.image_normalizers[k.replace(".", "__")].normalize(x))
        x = torch.stack(imgs, dim=2)  # (B, S, N, C, H, W), LeRobot's observation.images
        b, n = x.shape[0], x.shape[2]
        if c.use_separate_rgb_encoder_per_camera:
            feats = torch.stack([enc(x[:, :, i].flatten(0, 1)) for i, enc in enumerate(self.rgb_encoder)])
            return feats.reshape(n, b, s, -1).permute(1, 2, 0, 3).reshape(b, s, -1)  # (B, S, N * F), camera-major
        feats = self.rgb_encoder(x.flatten(0, 2))
        return feats.reshape(b, s, n * feats.shape[-1])

    def condition(self, obs: dict[str, torch.Tensor]) -> torch.Tensor:
        """LeRobot's global condition ``(B, n_obs_steps * D)``."""
        c, s = self.config, self.n_obs_steps
        parts = [self.state_normalizer.normalize(obs[self._key(c.state_feature)][:, :s].float().to(self.device))]
        if c.cameras:
            parts.append(self.image_features(obs))
        if c.env_feature:
            parts.append(self.env_normalizer.normalize(obs[self._key(c.env_feature)][:, :s].float().to(self.device)))
        return torch.cat(parts, dim=-1).flatten(1)

    def editable_parameters(self) -> list[nn.Parameter]:
        """The UNet; the image encoder stays frozen during an edit, as in the paper."""
        return list(self.model.parameters())
