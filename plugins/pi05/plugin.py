"""Registers the π0.5 backbone and its feature extractor (entry point ``more_framework``:
``pi05 = "more_plugins.pi05.plugin"``)."""

from more_framework import hookimpl

from .backbone import Pi05Backbone
from .features import VLAPrefixPool


@hookimpl
def more_register_backbones():
    return [Pi05Backbone]


@hookimpl
def more_register_feature_extractors():
    return [VLAPrefixPool]
