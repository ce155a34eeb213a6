"""The configuration that fully describes a Diffusion Policy (saved as ``config.json`` beside the weights)."""

from __future__ import annotations

from dataclasses import dataclass, field

from more_framework.plugin_api import PolicyConfig


@dataclass
class DiffusionPolicyConfig(PolicyConfig):
    """Architecture, noise schedule and I/O shapes of a Diffusion Policy (Chi et al.).

    The defaults are the original low-dimensional Push-T recipe: 1-D conditional UNet with FiLM conditioning on
    the observation history, DDPM training with epsilon prediction on the ``squaredcos_cap_v2`` schedule
    (100 steps), 10-step DDIM sampling, horizon 16 / 2 observation steps / 8 executed actions.

    Image observations (``image_keys``) go through the original code's vision encoder, trained from scratch with the
    policy: a ResNet (``vision_backbone``) with GroupNorm in place of BatchNorm, spatial-softmax keypoints
    (``spatial_softmax_num_keypoints``), a linear layer and a ReLU; one encoder shared by every image key. Each
    observation step's condition is then the normalised state vector followed by the image features.
    """

    obs_dim: int
    action_dim: int
    horizon: int = 16
    n_obs_steps: int = 2
    n_action_steps: int = 8
    # UNet
    down_dims: tuple[int, ...] = (64, 128, 256)
    kernel_size: int = 5
    n_groups: int = 8
    diffusion_step_embed_dim: int = 128
    # noise schedule
    num_train_timesteps: int = 100
    num_inference_steps: int = 10
    beta_schedule: str = "squaredcos_cap_v2"
    prediction_type: str = "epsilon"
    clip_sample: bool = True
    # which observation keys (concatenated in order) form the state vector
    obs_keys: tuple[str, ...] = ("state",)
    # image observation keys (uint8 (H, W, 3) frames) and the (3, H, W) they share; () for a state-only policy
    image_keys: tuple[str, ...] = ()
    image_shape: tuple[int, ...] = ()
    vision_backbone: str = "resnet18"
    use_group_norm: bool = True
    spatial_softmax_num_keypoints: int = 32
    # (h, w) the images are cropped to before the encoder (none: the whole image); random crops while the encoder
    # trains (the original code's augmentation), the centre crop otherwise
    crop_shape: tuple[int, ...] | None = None
    crop_is_random: bool = True
    type: str = field(default="diffusion_policy")

    def __post_init__(self):
        self.down_dims = tuple(int(d) for d in self.down_dims)
        self.obs_keys = tuple(self.obs_keys)
        self.image_keys = tuple(self.image_keys)
        self.image_shape = tuple(int(v) for v in self.image_shape)
        if self.crop_shape is not None:
            self.crop_shape = tuple(int(v) for v in self.crop_shape)
            if len(self.crop_shape) != 2 or (self.image_shape and (self.crop_shape[0] > self.image_shape[1]
                                                                  or self.crop_shape[1] > self.image_shape[2])):
                raise ValueError(f"crop_shape must be (h, w) within the image {list(self.image_shape[1:])}, got "
                                 f"{list(self.crop_shape)}")
        if self.image_keys and (len(self.image_shape) != 3 or self.image_shape[0] != 3):
            raise ValueError(f"image_shape must be (3, H, W) for image_keys {list(self.image_keys)}, got "
                             f"{list(self.image_shape)}")
        if self.horizon % (2 ** (len(self.down_dims) - 1)) != 0:
            raise ValueError(f"horizon {self.horizon} must be divisible by 2^(len(down_dims)-1)")
        if self.n_obs_steps - 1 + self.n_action_steps > self.horizon:
            raise ValueError("n_obs_steps - 1 + n_action_steps must not exceed horizon")
        if self.prediction_type != "epsilon":
            raise ValueError("only epsilon prediction is implemented (the original Diffusion Policy recipe)")

    @property
    def image_feature_dim(self) -> int:
        """Features per image key and observation step (2 per spatial-softmax keypoint)."""
        return 2 * self.spatial_softmax_num_keypoints if self.image_keys else 0

    @property
    def global_cond_dim(self) -> int:
        return (self.obs_dim + len(self.image_keys) * self.image_feature_dim) * self.n_obs_steps
