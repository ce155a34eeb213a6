"""The plugin API: hook specifications (the contract), the interfaces, and the registry that resolves them."""

from ..report.model import RunReport  # what EditMethod.report_section is given
from ..training.fine_tune import FineTuneResult, fine_tune  # the loop the built-in methods fine-tune with
from .hookspecs import hookimpl, hookspec
from .interfaces import Backbone, EditMethod, FeatureExtractor, Labeler, MethodContext, MethodOutput, Policy, Task
from .manager import PluginError, PluginInfo, Registry, default_registry

__all__ = ["hookimpl", "hookspec", "Backbone", "EditMethod", "MethodContext", "MethodOutput", "FeatureExtractor", "Labeler", "Policy", "Task", "PluginError",
           "PluginInfo", "Registry", "RunReport", "default_registry",
           "fine_tune", "FineTuneResult"]
