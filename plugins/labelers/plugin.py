"""Registers the built-in labelers (entry point ``more_framework``)."""

from more_framework import hookimpl

from .annotation import AnnotationLabeler
from .geometry import GeometryLabeler
from .learned import LearnedLabeler


@hookimpl
def more_register_labelers():
    return [GeometryLabeler, AnnotationLabeler, LearnedLabeler]
