"""Registers the built-in edit methods (entry point ``more_framework``)."""

from more_framework import hookimpl

from .cpl import CPLMethod
from .dynaguide import DynaGuideMethod
from .filtered_retrain import FilteredRetrainMethod
from .more_method import MoREMethod


@hookimpl
def more_register_methods():
    return [MoREMethod, CPLMethod, DynaGuideMethod, FilteredRetrainMethod]
