"""Flow-matching pieces of π0.5: the time distribution, the sinusoidal time embedding and the Euler sampler.

Conventions (openpi): ``t = 1`` is pure noise and ``t = 0`` the data; ``x_t = t * noise + (1 - t) * actions``;
the network predicts the velocity ``u = noise - actions``; sampling integrates ``dx/dt = v`` from 1 to 0 with
``num_steps`` Euler steps of size ``-1 / num_steps``. All randomness comes from an explicit
``torch.Generator`` (the framework re-seeds it to get comparable losses).
"""

from __future__ import annotations

import math
from collections.abc import Callable

import torch


def _uniform(shape, generator, device) -> torch.Tensor:
    # strictly inside (0, 1) so that powers and logs stay finite
    u = torch.rand(shape, generator=generator, device=device, dtype=torch.float32)
    return u.clamp(torch.finfo(torch.float32).tiny, 1.0)


def sample_gamma(alpha: float, n: int, generator: torch.Generator | None = None, device=None) -> torch.Tensor:
    """``Gamma(alpha, 1)`` samples drawn from ``generator`` (Marsaglia & Tsang; boosted for ``alpha < 1``)."""
    if alpha <= 0:
        raise ValueError("alpha must be positive")
    boost = alpha < 1
    a = alpha + 1.0 if boost else alpha
    d = a - 1.0 / 3.0
    c = 1.0 / math.sqrt(9.0 * d)
    out = torch.empty(n, device=device, dtype=torch.float32)
    todo = torch.ones(n, dtype=torch.bool, device=device)
    while bool(todo.any()):
        x = torch.randn(n, generator=generator, device=device)
        u = _uniform(n, generator, device)
        v = (1.0 + c * x) ** 3
        ok = (v > 0) & (torch.log(u) < 0.5 * x * x + d - d * v + d * torch.log(v.clamp_min(1e-30)))
        take = ok & todo
        out = torch.where(take, d * v, out)
        todo = todo & ~ok
    if boost:
        out = out * _uniform(n, generator, device) ** (1.0 / alpha)
    return out


def sample_beta(alpha: float, beta: float, n: int, generator: torch.Generator | None = None,
                device=None) -> torch.Tensor:
    """``Beta(alpha, beta)`` samples from ``generator``; exact inverse CDF when one parameter is 1."""
    if beta == 1.0:
        return _uniform(n, generator, device) ** (1.0 / alpha)
    if alpha == 1.0:
        return 1.0 - _uniform(n, generator, device) ** (1.0 / beta)
    x = sample_gamma(alpha, n, generator, device)
    y = sample_gamma(beta, n, generator, device)
    return x / (x + y)


def sample_time(n: int, alpha: float, beta: float, scale: float, offset: float,
                generator: torch.Generator | None = None, device=None) -> torch.Tensor:
    """π0.5's training times: ``t = scale * Beta(alpha, beta) + offset`` (openpi: 0.999 * Beta(1.5, 1) + 0.001)."""
    return sample_beta(alpha, beta, n, generator, device) * scale + offset


def time_embedding(t: torch.Tensor, dim: int, min_period: float, max_period: float) -> torch.Tensor:
    """Sine-cosine embedding ``(B, dim)`` of scalar times ``(B,)`` with periods geometric in
    ``[min_period, max_period]`` (computed in float64 where the device allows, returned as float32)."""
    if dim % 2:
        raise ValueError("the time embedding dimension must be even")
    if t.ndim != 1:
        raise ValueError("times must be a (B,) tensor")
    dtype = torch.float32 if t.device.type == "mps" else torch.float64
    fraction = torch.linspace(0.0, 1.0, dim // 2, dtype=dtype, device=t.device)
    period = min_period * (max_period / min_period) ** fraction
    angle = (2 * math.pi / period)[None, :] * t.to(dtype)[:, None]
    return torch.cat([angle.sin(), angle.cos()], dim=1).float()


def euler_integrate(velocity: Callable[[torch.Tensor, torch.Tensor], torch.Tensor], noise: torch.Tensor,
                    num_steps: int) -> torch.Tensor:
    """Integrate ``dx/dt = velocity(x, t)`` from ``t = 1`` (``x = noise``) to ``t = 0`` in ``num_steps`` steps."""
    dt = -1.0 / num_steps
    x = noise
    b = noise.shape[0]
    for step in range(num_steps):
        t = torch.full((b,), 1.0 + step * dt, dtype=torch.float32, device=noise.device)
        x = x + dt * velocity(x, t)
    return x
