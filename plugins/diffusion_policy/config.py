"""The configuration that fully describes a Diffusion Policy (saved as ``config.json`` beside the weights)."""

from __future__ import annotations

from dataclasses import dataclass, field

from more_framework.plugin_api import PolicyConfig


@dataclass
class DiffusionPolicyConfig(PolicyConfig):
    """Architecture, noise schedule and I/O shapes of a state-conditioned Diffusion Policy (Chi et al.).

    The defaults are the original low-dimensional Push-T recipe: 1-D conditional UNet with FiLM conditioning on
    the observation history, DDPM training with epsilon prediction on the ``squaredcos_cap_v2`` schedule
    (100 steps), 10-step DDIM sampling, horizon 16 / 2 observation steps / 8 executed actions.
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
    type: str = field(default="diffusion_policy")

    def __post_init__(self):
        self.down_dims = tuple(int(d) for d in self.down_dims)
        self.obs_keys = tuple(self.obs_keys)
        if self.horizon % (2 ** (len(self.down_dims) - 1)) != 0:
            raise ValueError(f"horizon {self.horizon} must be divisible by 2^(len(down_dims)-1)")
        if self.n_obs_steps - 1 + self.n_action_steps > self.horizon:
            raise ValueError("n_obs_steps - 1 + n_action_steps must not exceed horizon")
        if self.prediction_type != "epsilon":
            raise ValueError("only epsilon prediction is implemented (the original Diffusion Policy recipe)")

    @property
    def global_cond_dim(self) -> int:
        return self.obs_dim * self.n_obs_steps
