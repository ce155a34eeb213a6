"""The plugin API: hook specifications (the contract), the interfaces, and the registry that resolves them."""

from ..report.model import RunReport  # what EditMethod.report_section is given
from .guidance import GuidedPolicy, SamplerGuidance
from .hookspecs import hookimpl, hookspec
from .interfaces import Backbone, EditMethod, FeatureExtractor, Labeler, MethodContext, MethodOutput, Policy, Task
from .manager import PluginError, PluginInfo, Registry, default_registry

__all__ = ["hookimpl", "hookspec", "Backbone", "EditMethod", "MethodContext", "MethodOutput", "FeatureExtractor", "Labeler", "Policy", "Task", "PluginError",
           "PluginInfo", "Registry", "RunReport", "default_registry", "SamplerGuidance", "GuidedPolicy"]
