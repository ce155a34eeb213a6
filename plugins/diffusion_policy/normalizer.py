"""Diffusion Policy's min-max normaliser is the plugin API's :class:`RangeNormalizer` (buffers ``low``/``high``)."""

from more_framework.plugin_api import RangeNormalizer

__all__ = ["RangeNormalizer"]
