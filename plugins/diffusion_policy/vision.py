"""The image encoder of LeRobot's Diffusion Policy (and of the original Diffusion Policy code): a ResNet trunk with
GroupNorm in place of BatchNorm, spatial-softmax keypoints, a linear layer and a ReLU.

The trunk is written here (torchvision cannot be installed beside our pinned CPU torch). Its module names are
torchvision's, inside the ``nn.Sequential`` of its children up to ``layer4`` that LeRobot keeps (``0`` conv1,
``1`` bn1, ``2`` relu, ``3`` maxpool, ``4``-``7`` layer1-4), so LeRobot's state-dict keys load unchanged. Only the
BasicBlock variants (resnet18, resnet34) are built.
"""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

#: blocks per stage of the BasicBlock ResNets
DEPTHS = {"resnet18": (2, 2, 2, 2), "resnet34": (3, 4, 6, 3)}


def _norm(channels: int, group_norm: bool) -> nn.Module:
    # LeRobot replaces every BatchNorm2d by GroupNorm(num_features // 16, num_features)
    return nn.GroupNorm(channels // 16, channels) if group_norm else nn.BatchNorm2d(channels)


class BasicBlock(nn.Module):
    def __init__(self, c_in: int, c_out: int, stride: int, group_norm: bool):
        super().__init__()
        self.conv1 = nn.Conv2d(c_in, c_out, 3, stride, 1, bias=False)
        self.bn1 = _norm(c_out, group_norm)
        self.relu = nn.ReLU(inplace=True)
        self.conv2 = nn.Conv2d(c_out, c_out, 3, 1, 1, bias=False)
        self.bn2 = _norm(c_out, group_norm)
        self.downsample = (nn.Sequential(nn.Conv2d(c_in, c_out, 1, stride, bias=False), _norm(c_out, group_norm))
                           if stride != 1 or c_in != c_out else None)

    def forward(self, x):
        out = self.relu(self.bn1(self.conv1(x)))
        out = self.bn2(self.conv2(out))
        return self.relu(out + (x if self.downsample is None else self.downsample(x)))


def resnet_trunk(name: str, group_norm: bool = True) -> nn.Sequential:
    """conv1 .. layer4 of a BasicBlock ResNet, as ``nn.Sequential`` (torchvision's children minus pool and fc)."""
    if name not in DEPTHS:
        raise ValueError(f"vision_backbone {name!r} is not supported (supported: {sorted(DEPTHS)})")
    layers: list[nn.Module] = [nn.Conv2d(3, 64, 7, 2, 3, bias=False), _norm(64, group_norm), nn.ReLU(inplace=True),
                               nn.MaxPool2d(3, 2, 1)]
    c = 64
    for i, n in enumerate(DEPTHS[name]):
        out = 64 * 2 ** i
        layers.append(nn.Sequential(*[BasicBlock(c if j == 0 else out, out, 2 if (j == 0 and i > 0) else 1,
                                                 group_norm) for j in range(n)]))
        c = out
    return nn.Sequential(*layers)


class SpatialSoftmax(nn.Module):
    """Keypoints: a 1x1 convolution to ``num_kp`` maps, a softmax over each map's positions, and the expected
    (x, y) of each in [-1, 1] image coordinates (x along the width)."""

    def __init__(self, input_shape: tuple[int, int, int], num_kp: int | None):
        super().__init__()
        c, self.h, self.w = input_shape
        self.nets = nn.Conv2d(c, num_kp, 1) if num_kp is not None else None
        self.out_c = num_kp if num_kp is not None else c
        # the grid as numpy builds it (LeRobot's comment: torch.linspace differs slightly)
        gx, gy = np.meshgrid(np.linspace(-1.0, 1.0, self.w), np.linspace(-1.0, 1.0, self.h))
        grid = np.concatenate([gx.reshape(-1, 1), gy.reshape(-1, 1)], axis=1)
        self.register_buffer("pos_grid", torch.from_numpy(grid).float())

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if self.nets is not None:
            x = self.nets(x)
        attention = F.softmax(x.reshape(-1, self.h * self.w), dim=-1)
        return (attention @ self.pos_grid).view(-1, self.out_c, 2)


class RgbEncoder(nn.Module):
    """``(B, 3, H, W)`` in [0, 1] (then normalised) -> ``(B, 2 num_kp)``: optional resize, crop, trunk, keypoints,
    linear, ReLU. The crop is at the centre, except with ``crop_is_random`` while the encoder itself is trained
    (training mode, gradients on, trainable weights): then each image gets its own random crop, the original
    code's augmentation. An edit freezes the encoder, so it always sees the centre crop the deployed policy sees."""

    def __init__(self, image_shape: tuple[int, int, int], backbone: str, group_norm: bool, num_kp: int,
                 crop_shape: tuple[int, int] | None, resize_shape: tuple[int, int] | None,
                 crop_is_random: bool = False):
        super().__init__()
        self.crop_shape = tuple(crop_shape) if crop_shape else None
        self.crop_is_random = bool(crop_is_random)
        in_hw = tuple(resize_shape) if resize_shape else tuple(image_shape[1:])  # what the crop is taken from
        if self.crop_shape is not None and (self.crop_shape[0] > in_hw[0] or self.crop_shape[1] > in_hw[1]):
            raise ValueError(f"crop_shape {list(self.crop_shape)} is larger than the image {list(in_hw)}")
        self.resize_shape = tuple(resize_shape) if resize_shape else None
        self.backbone = resnet_trunk(backbone, group_norm)
        hw = self.crop_shape or self.resize_shape or tuple(image_shape[1:])
        with torch.no_grad():
            fmap = self.backbone(torch.zeros(1, image_shape[0], *hw)).shape[1:]
        self.pool = SpatialSoftmax(tuple(fmap), num_kp)
        self.feature_dim = num_kp * 2
        self.out = nn.Linear(num_kp * 2, self.feature_dim)
        self.relu = nn.ReLU()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if self.resize_shape is not None:  # torchvision's Resize on tensors
            x = F.interpolate(x, size=self.resize_shape, mode="bilinear", align_corners=False, antialias=True)
        if self.crop_shape is not None:
            x = self._random_crop(x) if self._augmenting() else self._centre_crop(x)
        x = torch.flatten(self.pool(self.backbone(x)), start_dim=1)
        return self.relu(self.out(x))

    def _augmenting(self) -> bool:
        """Random crops only while the encoder itself learns (a frozen encoder sees what deployment sees)."""
        return (self.crop_is_random and self.training and torch.is_grad_enabled()
                and any(p.requires_grad for p in self.backbone.parameters()))

    def _centre_crop(self, x: torch.Tensor) -> torch.Tensor:  # torchvision's CenterCrop
        th, tw = self.crop_shape
        top, left = int(round((x.shape[-2] - th) / 2.0)), int(round((x.shape[-1] - tw) / 2.0))
        return x[..., top:top + th, left:left + tw]

    def _random_crop(self, x: torch.Tensor) -> torch.Tensor:
        """A crop of ``crop_shape`` at a uniformly drawn offset per image (torch's global generator)."""
        th, tw = self.crop_shape
        b, _, h, w = x.shape
        top = torch.randint(0, h - th + 1, (b,), device=x.device)
        left = torch.randint(0, w - tw + 1, (b,), device=x.device)
        rows = (top[:, None] + torch.arange(th, device=x.device)[None])[:, None, :, None]  # (B, 1, th, 1)
        cols = (left[:, None] + torch.arange(tw, device=x.device)[None])[:, None, None, :]  # (B, 1, 1, tw)
        bi = torch.arange(b, device=x.device)[:, None, None, None]
        ci = torch.arange(x.shape[1], device=x.device)[None, :, None, None]
        return x[bi, ci, rows, cols]
