"""The Diffusion Policy wrapper: normalisation, the DDPM training loss and DDIM sampling around the UNet.

The model (``ConditionalUnet1D``), the noise schedulers (diffusers' ``DDPMScheduler`` for training and
``DDIMScheduler`` for inference) and this wrapper are kept apart, as in the original code.
"""

from __future__ import annotations

import hashlib

import torch
from diffusers import DDIMScheduler, DDPMScheduler
from torch import nn

from more_framework.plugin_api import Policy

from .config import DiffusionPolicyConfig
from .normalizer import RangeNormalizer
from .unet import ConditionalUnet1D
from .vision import RgbEncoder


def _draw(fn, shape_args: tuple, generator: torch.Generator | None, device: torch.device, **kw) -> torch.Tensor:
    """A random draw from ``generator`` on its own device, then moved to ``device`` (a CPU generator may drive a
    policy on a GPU: the contract check and the edit pass CPU generators). Gaussian noise is drawn with
    :meth:`Policy.draw_noise` (the same stream), this for the other draws (diffusion steps)."""
    gdev = generator.device if generator is not None else device
    return fn(*shape_args, generator=generator, device=gdev, **kw).to(device)


#: the observation entries :meth:`DiffusionPolicy.frozen_inputs` adds begin with it
FROZEN = "frozen."


class DiffusionPolicy(Policy):
    def __init__(self, config: DiffusionPolicyConfig):
        super().__init__()
        self.config = config
        self.model = ConditionalUnet1D(
            input_dim=config.action_dim,
            global_cond_dim=config.global_cond_dim,
            diffusion_step_embed_dim=config.diffusion_step_embed_dim,
            down_dims=config.down_dims,
            kernel_size=config.kernel_size,
            n_groups=config.n_groups,
        )
        self.obs_normalizer = RangeNormalizer(config.obs_dim)
        if config.image_keys:
            self.image_encoder = RgbEncoder(tuple(config.image_shape), config.vision_backbone, config.use_group_norm,
                                            config.spatial_softmax_num_keypoints, crop_shape=config.crop_shape,
                                            resize_shape=None, crop_is_random=config.crop_is_random)
        self.action_normalizer = RangeNormalizer(config.action_dim)
        sched = dict(
            num_train_timesteps=config.num_train_timesteps,
            beta_schedule=config.beta_schedule,
            clip_sample=config.clip_sample,
            prediction_type=config.prediction_type,
        )
        self.noise_scheduler = DDPMScheduler(**sched, variance_type="fixed_small")
        self.inference_scheduler = DDIMScheduler(**sched, set_alpha_to_one=True, steps_offset=0)
        self.register_buffer(
            "alphas_cumprod", self.noise_scheduler.alphas_cumprod.clone().float(), persistent=False
        )

    @property
    def device(self) -> torch.device:
        return self.alphas_cumprod.device

    # ------------------------------------------------------------------------------------------ training
    def fit_normalizers(self, obs: dict[str, torch.Tensor], action: torch.Tensor) -> None:
        """Min-max statistics of the training windows' observations and actions."""
        self.obs_normalizer.fit(self.obs_vector(obs))
        self.action_normalizer.fit(action)

    def obs_vector(self, obs: dict[str, torch.Tensor]) -> torch.Tensor:
        """Concatenate the configured observation keys: ``(B, n_obs_steps, obs_dim)``."""
        return torch.cat([obs[k].float() for k in self.config.obs_keys], dim=-1).to(self.device)

    def image_features(self, obs: dict[str, torch.Tensor]) -> torch.Tensor:
        """``(B, n_obs_steps, len(image_keys) * image_feature_dim)``: each image key's uint8 HWC frames (or floats
        in [0, 1]) scaled to [-1, 1], channels first, through the shared encoder; read from the entries of
        :meth:`frozen_inputs` instead where ``obs`` has them for this encoder's weights and they need no gradient."""
        s = self.n_obs_steps
        cached = (self._frozen_prefix() if any(k.startswith(FROZEN) for k in obs) and self._cacheable()
                  and self._encoder_fixed() else None)
        feats = []
        for k in self.config.image_keys:
            if cached is not None and cached + k in obs:
                feats.append(obs[cached + k][:, :s].to(self.device).float())
                continue
            feats.append(self._encode(obs[k][:, :s]))
        return torch.cat(feats, dim=-1)

    def _encode(self, frames: torch.Tensor) -> torch.Tensor:
        """``(B, S, H, W, 3)`` frames -> ``(B, S, image_feature_dim)``."""
        x = frames.to(self.device)
        x = x.float() / 255.0 if not x.is_floating_point() else x.float()
        b, s = x.shape[:2]
        x = (2.0 * x - 1.0).permute(0, 1, 4, 2, 3).flatten(0, 1)  # (B * S, 3, H, W)
        return self.image_encoder(x).reshape(b, s, -1)

    def frozen_inputs(self, obs: dict) -> dict[str, torch.Tensor]:
        """The image encoder's features of each image key (an edit leaves the encoder frozen), under a name that
        holds a digest of the encoder's weights: another encoder, or this one once changed, does not read them.
        None for a BatchNorm encoder (``use_group_norm`` off), whose output in an edit's train mode depends on the
        batch."""
        if not self._cacheable():
            return {}
        prefix = self._frozen_prefix()
        with torch.no_grad():
            return {prefix + k: self._encode(obs[k][:, : self.n_obs_steps]) for k in self.config.image_keys}

    def _cacheable(self) -> bool:
        """An image encoder whose output depends on each image alone (no batch statistics)."""
        enc = getattr(self, "image_encoder", None)
        if not getattr(self.config, "image_keys", ()) or enc is None:
            return False
        return not any(isinstance(m, nn.modules.batchnorm._BatchNorm) for m in enc.modules())

    def _encoder_fixed(self) -> bool:
        """Whether the encoder's output can come from a cache: no gradient into it (frozen, or none recorded)."""
        return not (torch.is_grad_enabled() and any(p.requires_grad for p in self.image_encoder.parameters()))

    def _frozen_prefix(self) -> str:
        """``frozen.<digest of the encoder's weights>.``. While no encoder weight takes gradients the digest is
        recomputed only when a weight tensor was replaced or changed in place (its storage or version counter);
        otherwise every time (a write through ``.data``, as an EMA's copy does, leaves the counter as it was)."""
        tensors = self.image_encoder.state_dict()
        key = tuple((t.data_ptr(), t._version) for t in tensors.values())
        if any(p.requires_grad for p in self.image_encoder.parameters()):
            key = None
        if key is None or getattr(self, "_digest_key", None) != key:
            h = hashlib.sha256()
            for name, t in tensors.items():
                h.update(name.encode())
                h.update(t.detach().cpu().contiguous().reshape(-1).view(torch.uint8).numpy().tobytes())
            self._digest_key, self._digest = key, h.hexdigest()[:16]
        return f"{FROZEN}{self._digest}."

    def condition(self, obs: dict[str, torch.Tensor]) -> torch.Tensor:
        """The policy condition ``c_t``: the normalised observation history (and, with image keys, the encoder's
        image features per step), flattened. Without images it is policy-independent; with images it depends on
        the encoder, which an edit leaves frozen."""
        x = self.obs_normalizer.normalize(self.obs_vector(obs)[:, : self.n_obs_steps])
        if self.config.image_keys:
            x = torch.cat([x, self.image_features(obs)], dim=-1)
        return x.flatten(1)

    def noisy_prediction(self, batch: dict, timesteps: torch.Tensor | None = None,
                         noise: torch.Tensor | None = None, generator: torch.Generator | None = None):
        """Noise a normalised action chunk and run the denoiser.

        Returns ``(cond, x0, noise, timesteps, x_t, eps_hat)`` with everything in normalised action space.
        """
        cond = self.condition(batch["obs"])
        x0 = self.action_normalizer.normalize(batch["action"].float().to(self.device))
        b = x0.shape[0]
        if noise is None:
            noise = self.draw_noise(x0.shape, generator, x0.device)
        if timesteps is None:
            timesteps = _draw(torch.randint, (0, self.config.num_train_timesteps, (b,)), generator, x0.device)
        x_t = self.noise_scheduler.add_noise(x0, noise, timesteps)
        eps_hat = self.model(x_t, timesteps, cond)
        return cond, x0, noise, timesteps, x_t, eps_hat

    def bc_loss(self, batch: dict, generator: torch.Generator | None = None, timesteps=None, noise=None):
        """Per-sample DDPM epsilon-prediction loss (the policy's own behaviour-cloning loss), shape ``(B,)``."""
        _, _, noise, _, _, eps_hat = self.noisy_prediction(batch, timesteps=timesteps, noise=noise,
                                                           generator=generator)
        return ((eps_hat - noise) ** 2).mean(dim=(1, 2))

    def anchor_loss(self, batch: dict, reference: DiffusionPolicy, generator: torch.Generator | None = None):
        """Per-sample squared difference of this policy's and ``reference``'s predicted noise at the same noised
        action chunk and diffusion step, shape ``(B,)`` (the reference is not differentiated)."""
        cond, _, _, timesteps, x_t, eps_hat = self.noisy_prediction(batch, generator=generator)
        with torch.no_grad():
            eps_ref = reference.model(x_t, timesteps, reference.condition(batch["obs"]))
        return ((eps_hat - eps_ref) ** 2).mean(dim=(1, 2))

    def predicted_clean_action(self, x_t: torch.Tensor, eps_hat: torch.Tensor, timesteps: torch.Tensor):
        """``x0_hat = (x_t - sqrt(1 - abar_t) eps_hat) / sqrt(abar_t)`` (normalised action space)."""
        abar = self.alphas_cumprod.to(x_t.device)[timesteps].view(-1, 1, 1)
        return (x_t - (1 - abar).sqrt() * eps_hat) / abar.sqrt()

    def trainable_group(self, name: str) -> list[nn.Parameter]:
        """Disjoint parts of the denoising UNet, which together are :meth:`editable_parameters`: ``film`` (every
        residual block's conditioning projection, through which the observation and the diffusion step act),
        ``step_encoder``, ``down``, ``mid``, ``up`` (each level's convolutions, without their FiLM projections) and
        ``final`` (the output convolutions)."""
        m = self.model
        film = [p for mod in m.modules() if hasattr(mod, "cond_encoder") for p in mod.cond_encoder.parameters()]
        if name == "film":
            return film
        parts = {"step_encoder": m.diffusion_step_encoder, "down": m.down_modules, "mid": m.mid_modules,
                 "up": m.up_modules, "final": m.final_conv}
        if name not in parts:
            raise KeyError(name)
        skip = {id(p) for p in film}
        return [p for p in parts[name].parameters() if id(p) not in skip]

    def editable_parameters(self) -> list[nn.Parameter]:
        """MoRE edits the denoising UNet; the normalisers are statistics, not parameters, and the image encoder (if
        any) stays frozen, as in the paper."""
        return list(self.model.parameters())

    # ----------------------------------------------------------------------------------------- inference
    @torch.no_grad()
    def sample_actions(self, obs: dict[str, torch.Tensor], generator: torch.Generator | None = None):
        """DDIM sampling of a full normalised-then-unnormalised action sequence ``(B, horizon, A)``."""
        cond = self.condition(obs)
        b = cond.shape[0]
        x = self.draw_noise((b, self.horizon, self.config.action_dim), generator, cond.device)
        sched = self.inference_scheduler
        sched.set_timesteps(self.config.num_inference_steps)
        for t in sched.timesteps:
            eps = self.model(x, t.to(cond.device), cond)
            x = sched.step(eps, t, x, generator=generator).prev_sample
        return self.action_normalizer.unnormalize(x)

    @torch.no_grad()
    def predict_action_chunk(self, obs: dict[str, torch.Tensor], generator: torch.Generator | None = None):
        """The actions to execute: ``(B, n_action_steps, A)`` starting at the current observation."""
        return self.executed_chunk(self.sample_actions(obs, generator=generator))
