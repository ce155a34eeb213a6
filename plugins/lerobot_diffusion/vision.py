"""The image encoder now lives with the Diffusion Policy it came from (:mod:`more_plugins.diffusion_policy.vision`);
this module re-exports it for code that imported it from here."""

from more_plugins.diffusion_policy.vision import DEPTHS, BasicBlock, RgbEncoder, SpatialSoftmax, resnet_trunk

__all__ = ["DEPTHS", "BasicBlock", "RgbEncoder", "SpatialSoftmax", "resnet_trunk"]
