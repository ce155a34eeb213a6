"""Camera image preprocessing for SigLIP: uint8 ``(B, H, W, 3)`` -> float ``(B, 3, S, S)`` in ``[-1, 1]``.

Images are resized to the tower's size ``S``, by default keeping the aspect ratio and padding with black
(openpi's ``resize_with_pad``: bilinear, centred padding), then mapped from ``[0, 1]`` to ``[-1, 1]``.
Float images are taken to be in ``[0, 1]`` already; channel-first input is accepted too.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F


def to_unit_chw(img: torch.Tensor) -> torch.Tensor:
    """``(B, H, W, 3)`` / ``(B, 3, H, W)``, uint8 or float in [0, 1] -> float32 ``(B, 3, H, W)`` in [0, 1]."""
    if img.ndim != 4:
        raise ValueError(f"expected a batch of images (B, H, W, 3), got shape {tuple(img.shape)}")
    if img.shape[-1] == 3:
        img = img.permute(0, 3, 1, 2)
    elif img.shape[1] != 3:
        raise ValueError(f"images must have 3 channels, got shape {tuple(img.shape)}")
    if img.dtype == torch.uint8:
        return img.float() / 255.0
    return img.float()


def resize_with_pad(img: torch.Tensor, size: int) -> torch.Tensor:
    """Aspect-preserving bilinear resize of ``(B, 3, H, W)`` into ``size x size``, centred, padded with 0."""
    _, _, h, w = img.shape
    if (h, w) == (size, size):
        return img
    ratio = max(w / size, h / size)
    rh, rw = int(h / ratio), int(w / ratio)
    out = F.interpolate(img, size=(rh, rw), mode="bilinear", align_corners=False).clamp(0.0, 1.0)
    top, left = (size - rh) // 2, (size - rw) // 2
    return F.pad(out, (left, size - rw - left, top, size - rh - top), value=0.0)


def preprocess_images(img: torch.Tensor, size: int, pad: bool = True) -> torch.Tensor:
    """Camera images -> SigLIP input ``(B, 3, size, size)`` in ``[-1, 1]``."""
    x = to_unit_chw(img)
    if pad:
        x = resize_with_pad(x, size)
    elif x.shape[-2:] != (size, size):
        x = F.interpolate(x, size=(size, size), mode="bilinear", align_corners=False).clamp(0.0, 1.0)
    return x * 2.0 - 1.0
