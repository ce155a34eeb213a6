"""Per-dimension affine normalisation of states and actions, stored as checkpoint buffers.

``normalize(x) = (x - offset) / scale`` with the statistics of the chosen mode:
``min_max`` maps ``[min, max]`` to ``[-1, 1]``; ``mean_std`` gives zero mean, unit variance; ``quantiles`` maps
``[q01, q99]`` to ``[-1, 1]`` (π0.5's recipe in openpi / LeRobot); ``quantile10`` maps ``[q10, q90]`` (LeRobot's
``QUANTILE10``); ``identity`` leaves values as they are.

Statistics of foreign checkpoints are turned into ``offset`` / ``scale`` by :func:`foreign_affine`, which
reproduces each source's own formula exactly (its epsilon included), since every one of them is affine per
dimension.
"""

from __future__ import annotations

import torch
from torch import nn


class AffineNormalizer(nn.Module):
    def __init__(self, dim: int, mode: str = "min_max", eps: float = 1e-6):
        super().__init__()
        self.mode, self.eps = mode, eps
        self.register_buffer("offset", torch.zeros(dim))
        self.register_buffer("scale", torch.ones(dim))

    @torch.no_grad()
    def fit(self, data: torch.Tensor) -> AffineNormalizer:
        """Statistics of ``data`` (``(..., dim)``) for this normaliser's mode."""
        flat = data.reshape(-1, data.shape[-1]).float()
        if self.mode == "min_max":
            stats = {"min": flat.min(0).values, "max": flat.max(0).values}
        elif self.mode == "mean_std":
            stats = {"mean": flat.mean(0), "std": flat.std(0, unbiased=False)}
        elif self.mode == "quantiles":
            q = torch.quantile(flat, torch.tensor([0.01, 0.99]), dim=0)
            stats = {"q01": q[0], "q99": q[1]}
        elif self.mode == "quantile10":
            q = torch.quantile(flat, torch.tensor([0.10, 0.90]), dim=0)
            stats = {"q10": q[0], "q90": q[1]}
        else:
            stats = {}
        return self.set_stats(stats)

    @torch.no_grad()
    def set_stats(self, stats: dict[str, torch.Tensor]) -> AffineNormalizer:
        """Set ``offset`` / ``scale`` from named statistics (``min``/``max``, ``mean``/``std``, ``q01``/``q99``,
        ``q10``/``q90``)."""
        n = self.offset.shape[0]

        def get(k):
            if k not in stats:
                raise KeyError(f"{self.mode} normalisation needs the statistic {k!r} (have {sorted(stats)})")
            v = torch.as_tensor(stats[k], dtype=torch.float32).reshape(-1)
            if v.shape[0] < n:
                raise ValueError(f"statistic {k!r} has {v.shape[0]} entries, need {n}")
            return v[:n].to(self.offset.device)

        if self.mode == "identity":
            offset, scale = torch.zeros(n), torch.ones(n)
        elif self.mode == "mean_std":
            offset, scale = get("mean"), get("std") + self.eps
        elif self.mode in ("quantiles", "quantile10"):  # openpi: (x - q01) / (q99 - q01 + eps) * 2 - 1
            lo, hi = (get("q01"), get("q99")) if self.mode == "quantiles" else (get("q10"), get("q90"))
            offset, scale = (hi + lo) / 2, (hi - lo + self.eps) / 2
        else:  # a constant dimension maps to 0 instead of dividing by zero
            lo, hi = get("min"), get("max")
            offset, scale = (hi + lo) / 2, ((hi - lo) / 2).clamp_min(self.eps)
        self.offset.copy_(offset)
        self.scale.copy_(scale)
        return self

    def normalize(self, x: torch.Tensor) -> torch.Tensor:
        return (x - self.offset) / self.scale

    def unnormalize(self, x: torch.Tensor) -> torch.Tensor:
        return x * self.scale + self.offset


#: LeRobot ``NormalizationMode`` -> (our mode, low statistic, high statistic)
LEROBOT_MODES = {
    "MEAN_STD": ("mean_std", "mean", "std"),
    "MIN_MAX": ("min_max", "min", "max"),
    "QUANTILES": ("quantiles", "q01", "q99"),
    "QUANTILE10": ("quantile10", "q10", "q90"),
    "IDENTITY": ("identity", None, None),
}
#: openpi's two normalisations (``use_quantile_norm``) and their epsilon (``transforms.Normalize``)
OPENPI_MODES = {"quantiles": ("q01", "q99"), "mean_std": ("mean", "std")}
OPENPI_EPS = 1e-6
#: LeRobot's ``NormalizerProcessorStep`` default epsilon
LEROBOT_EPS = 1e-8


class NormalizationError(ValueError):
    """Statistics that cannot give the normalisation a checkpoint was trained with."""


def _stat(stats: dict, name: str, dim: int, what: str, mode: str) -> torch.Tensor:
    if name not in stats:
        raise NormalizationError(f"{what}: {mode} normalisation needs the statistic {name!r}, the checkpoint's "
                                 f"statistics have {sorted(stats)}")
    v = torch.as_tensor(stats[name], dtype=torch.float32).reshape(-1)
    if v.shape[0] < dim:
        raise NormalizationError(f"{what}: statistic {name!r} has {v.shape[0]} entries, the model needs {dim}")
    return v[:dim]  # both sources slice longer statistics to the data's size


def foreign_affine(source: str, mode: str, stats: dict, dim: int, what: str = "statistics",
                   eps: float | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """``(offset, scale)`` with ``(x - offset) / scale`` equal to ``source``'s normalisation of ``x``.

    ``source`` ``"lerobot"`` (``mode`` a ``NormalizationMode`` name; ``NormalizerProcessorStep``, ``eps`` 1e-8):
    ``MEAN_STD`` ``(x - mean) / (std + eps)``; ``MIN_MAX`` / ``QUANTILES`` / ``QUANTILE10``
    ``2 (x - lo) / d - 1`` with ``d = hi - lo`` (``eps`` where ``d == 0``) over min/max, q01/q99, q10/q90;
    ``IDENTITY`` nothing. ``source`` ``"openpi"`` (``mode`` ``quantiles`` / ``mean_std``; ``transforms.Normalize``,
    eps 1e-6): ``(x - q01) / (q99 - q01 + eps) * 2 - 1`` and ``(x - mean) / (std + eps)``. Any other mode raises
    :class:`NormalizationError` naming it."""
    if source == "lerobot":
        key = str(mode).upper()
        if key not in LEROBOT_MODES:
            raise NormalizationError(f"{what}: LeRobot normalisation mode {mode!r} is not supported (supported: "
                                     f"{sorted(LEROBOT_MODES)})")
        _, lo_name, hi_name = LEROBOT_MODES[key]
        eps = LEROBOT_EPS if eps is None else float(eps)
        if key == "IDENTITY":
            return torch.zeros(dim), torch.ones(dim)
        lo, hi = _stat(stats, lo_name, dim, what, key), _stat(stats, hi_name, dim, what, key)
        if key == "MEAN_STD":
            return lo, hi + eps
        d = hi - lo
        d = torch.where(d == 0, torch.full_like(d, eps), d)
        return lo + d / 2, d / 2
    if source == "openpi":
        if mode not in OPENPI_MODES:
            raise NormalizationError(f"{what}: openpi normalisation {mode!r} is not supported (openpi has "
                                     f"{sorted(OPENPI_MODES)})")
        eps = OPENPI_EPS if eps is None else float(eps)
        lo_name, hi_name = OPENPI_MODES[mode]
        lo, hi = _stat(stats, lo_name, dim, what, mode), _stat(stats, hi_name, dim, what, mode)
        if mode == "mean_std":
            return lo, hi + eps
        scale = (hi - lo + eps) / 2
        return lo + scale, scale
    raise NormalizationError(f"unknown statistics source {source!r} (lerobot or openpi)")
