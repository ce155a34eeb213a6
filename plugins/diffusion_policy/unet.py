"""The 1-D temporal UNet of Diffusion Policy, conditioned by FiLM on the diffusion step and the observation."""

from __future__ import annotations

import math

import torch
from torch import nn


class SinusoidalPosEmb(nn.Module):
    def __init__(self, dim: int):
        super().__init__()
        self.dim = dim

    def forward(self, t: torch.Tensor) -> torch.Tensor:
        half = self.dim // 2
        freqs = torch.exp(-math.log(10000.0) * torch.arange(half, device=t.device, dtype=torch.float32) / (half - 1))
        args = t.float()[:, None] * freqs[None]
        return torch.cat([args.sin(), args.cos()], dim=-1)


class Conv1dBlock(nn.Module):
    """Conv1d -> GroupNorm -> Mish."""

    def __init__(self, c_in: int, c_out: int, kernel_size: int, n_groups: int = 8):
        super().__init__()
        self.block = nn.Sequential(
            nn.Conv1d(c_in, c_out, kernel_size, padding=kernel_size // 2),
            nn.GroupNorm(n_groups, c_out),
            nn.Mish(),
        )

    def forward(self, x):
        return self.block(x)


class ConditionalResidualBlock1D(nn.Module):
    """Two conv blocks; the condition predicts a per-channel FiLM scale and bias applied after the first."""

    def __init__(self, c_in: int, c_out: int, cond_dim: int, kernel_size: int = 5, n_groups: int = 8,
                 film_scale: bool = True):
        super().__init__()
        self.blocks = nn.ModuleList([
            Conv1dBlock(c_in, c_out, kernel_size, n_groups),
            Conv1dBlock(c_out, c_out, kernel_size, n_groups),
        ])
        self.out_channels, self.film_scale = c_out, film_scale
        self.cond_encoder = nn.Sequential(nn.Mish(), nn.Linear(cond_dim, (2 if film_scale else 1) * c_out))
        self.residual_conv = nn.Conv1d(c_in, c_out, 1) if c_in != c_out else nn.Identity()

    def forward(self, x: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        out = self.blocks[0](x)
        film = self.cond_encoder(cond).unsqueeze(-1)
        if self.film_scale:
            out = film[:, : self.out_channels] * out + film[:, self.out_channels:]
        else:  # FiLM as a bias only (LeRobot's use_film_scale_modulation=False)
            out = out + film
        out = self.blocks[1](out)
        return out + self.residual_conv(x)


class ConditionalUnet1D(nn.Module):
    """Noise-prediction network ``eps(x_t, t, obs_cond)`` over action sequences ``(B, T, action_dim)``."""

    def __init__(self, input_dim: int, global_cond_dim: int, diffusion_step_embed_dim: int = 128,
                 down_dims: tuple[int, ...] = (64, 128, 256), kernel_size: int = 5, n_groups: int = 8,
                 film_scale: bool = True, final_groups: int | None = None):
        super().__init__()
        all_dims = [input_dim, *down_dims]
        dsed = diffusion_step_embed_dim
        self.diffusion_step_encoder = nn.Sequential(
            SinusoidalPosEmb(dsed), nn.Linear(dsed, dsed * 4), nn.Mish(), nn.Linear(dsed * 4, dsed),
        )
        cond_dim = dsed + global_cond_dim
        in_out = list(zip(all_dims[:-1], all_dims[1:]))
        mid = all_dims[-1]

        def res(ci, co):
            return ConditionalResidualBlock1D(ci, co, cond_dim, kernel_size, n_groups, film_scale)

        self.mid_modules = nn.ModuleList([res(mid, mid), res(mid, mid)])
        self.down_modules = nn.ModuleList()
        for i, (ci, co) in enumerate(in_out):
            last = i == len(in_out) - 1
            self.down_modules.append(nn.ModuleList([
                res(ci, co), res(co, co),
                nn.Conv1d(co, co, 3, stride=2, padding=1) if not last else nn.Identity(),
            ]))
        self.up_modules = nn.ModuleList()
        # as in the original code, every up level upsamples and the finest skip is not used
        for ci, co in reversed(in_out[1:]):
            self.up_modules.append(nn.ModuleList([
                res(co * 2, ci), res(ci, ci), nn.ConvTranspose1d(ci, ci, 4, stride=2, padding=1),
            ]))
        start = down_dims[0]
        groups = n_groups if final_groups is None else final_groups  # LeRobot's final block always has 8 groups
        self.final_conv = nn.Sequential(Conv1dBlock(start, start, kernel_size, groups), nn.Conv1d(start, input_dim, 1))

    def forward(self, sample: torch.Tensor, timestep: torch.Tensor, global_cond: torch.Tensor) -> torch.Tensor:
        """``eps`` in the weights' dtype (inputs are cast to it; float32 weights leave them as they are)."""
        dtype = self.final_conv[1].weight.dtype
        x = sample.to(dtype).transpose(1, 2)  # (B, A, T)
        if not torch.is_tensor(timestep):
            timestep = torch.tensor([timestep], device=x.device)
        if timestep.ndim == 0:
            timestep = timestep[None]
        timestep = timestep.expand(x.shape[0])
        step = self.diffusion_step_encoder[0](timestep).to(dtype)  # the sinusoidal embedding, computed in float32
        for layer in self.diffusion_step_encoder[1:]:
            step = layer(step)
        cond = torch.cat([step, global_cond.to(dtype)], dim=-1)
        skips = []
        for r1, r2, down in self.down_modules:
            x = r2(r1(x, cond), cond)
            skips.append(x)
            x = down(x)
        for m in self.mid_modules:
            x = m(x, cond)
        for r1, r2, up in self.up_modules:
            x = torch.cat([x, skips.pop()], dim=1)
            x = r2(r1(x, cond), cond)
            x = up(x)
        return self.final_conv(x).transpose(1, 2)
