"""Registers the built-in edit methods and DynaGuide's sampler guidance for the built-in backbones (entry point
``more_framework``)."""

from more_framework import hookimpl

from .cpl import CPLMethod
from .dynaguide import DynaGuideMethod
from .dynaguide.ddim import DDIMGuidance
from .dynaguide.flow import FlowGuidance
from .filtered_retrain import FilteredRetrainMethod
from .more_method import MoREMethod


@hookimpl
def more_register_methods():
    return [MoREMethod, CPLMethod, DynaGuideMethod, FilteredRetrainMethod]


@hookimpl
def more_register_sampler_guidance():
    # Diffusion Policy's DDIM and π0.5's flow sampler; another backbone's package registers its own the same way
    return [DDIMGuidance, FlowGuidance]
