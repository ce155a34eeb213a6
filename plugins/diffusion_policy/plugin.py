"""Registers the Diffusion Policy backbone and its feature extractor (entry point ``more_framework``)."""

from more_framework import hookimpl

from .backbone import DiffusionPolicyBackbone
from .features import DPActionReconstruction


@hookimpl
def more_register_backbones():
    return [DiffusionPolicyBackbone]


@hookimpl
def more_register_feature_extractors():
    return [DPActionReconstruction]
