"""The plugin API: everything a plugin needs, and the only part of ``more_framework`` plugins import.

* the contract: hook specifications (:mod:`.hookspecs`) and the interfaces they return (:mod:`.interfaces`), checked
  by :mod:`.contract` before a run's first expensive step;
* base classes that remove boilerplate: :class:`Policy` (window lengths from the config, the executed chunk),
  :class:`Backbone` (build / save / load written once for ``policy_class(config_class(...))``), :class:`PolicyConfig`
  (the ``config.json`` round trip), normalisers kept as buffers;
* the framework's machinery a plugin may reuse: episodes and windows, progress bars, path resolution, the trainer
  ``more train`` uses, MoRE's classifier and edit, safetensors header reading for checkpoint inspection.

Built-in plugins import only from here (``tests/test_sdk.py`` enforces it), so a third-party plugin can
do everything they do. Heavier parts are imported on first use.
"""

from __future__ import annotations

import importlib

from ..report.model import RunReport  # what EditMethod.report_section is given
from .config import PolicyConfig
from .guidance import GuidedPolicy, SamplerGuidance, guidance_metric, metric_gradient
from .hookspecs import hookimpl, hookspec
from .interfaces import (
    Backbone,
    EditMethod,
    FeatureExtractor,
    Labeler,
    MethodContext,
    MethodOutput,
    Policy,
    Task,
    vector_observation,
)
from .manager import PluginError, PluginInfo, Registry, default_registry
from .normalizers import MeanStdNormalizer, RangeNormalizer

#: name -> module of the exports imported on first use (they import torch-heavy or engine modules)
_LAZY = {
    # data: episodes (the dataset format), windows (what losses and features are computed on), instructions
    "Episode": "more_framework.data.episodes",
    "DatasetError": "more_framework.data.episodes",
    "load_episodes": "more_framework.data.episodes",
    "save_episodes": "more_framework.data.episodes",
    "Windows": "more_framework.data.windows",
    "make_windows": "more_framework.data.windows",
    "INSTRUCTION_BYTES": "more_framework.data.text",
    "encode_instruction": "more_framework.data.text",
    "decode_instruction": "more_framework.data.text",
    # progress and console output
    "progress_bar": "more_framework.progress",
    "console": "more_framework.progress",
    # paths given in specs (relative to the working directory, else the project root)
    "find_path": "more_framework.resolve",
    # training from scratch (what `more train` runs) and MoRE's own steps
    "TrainRecipe": "more_framework.training.trainer",
    "train_policy": "more_framework.training.trainer",
    "fine_tune": "more_framework.training.fine_tune",
    "FineTuneResult": "more_framework.training.fine_tune",
    "fit_mode_classifier": "more_framework.method.more",
    "edit_policy": "more_framework.method.more",
    "anchor_rollouts": "more_framework.method.more",
    # the zoo, for plugins that ship their own components there (the quadruped task's gait) and publish them with
    # provenance written by code
    "write_text_atomic": "more_framework.atomic",
    "ZooStore": "more_framework.zoo.store",
    "ZooError": "more_framework.zoo.store",
    "code_fingerprint": "more_framework.zoo.provenance",
    "environment_info": "more_framework.zoo.provenance",
    # checkpoint inspection without loading weights
    "InspectError": "more_framework.inspect",
    "TensorInfo": "more_framework.inspect",
    "CheckpointSummary": "more_framework.inspect",
    "DTYPE_BYTES": "more_framework.inspect",
    "read_safetensors_header": "more_framework.inspect",
    "read_weights_header": "more_framework.inspect",
    "estimate_edit_memory": "more_framework.inspect",
}


def __getattr__(name: str):
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(__all__)


__all__ = [
    "hookimpl", "hookspec",
    "Backbone", "EditMethod", "FeatureExtractor", "Labeler", "MethodContext", "MethodOutput", "Policy", "Task",
    "PolicyConfig", "RangeNormalizer", "MeanStdNormalizer", "vector_observation",
    "PluginError", "PluginInfo", "Registry", "RunReport", "default_registry",
    "SamplerGuidance", "GuidedPolicy", "guidance_metric", "metric_gradient",
    *_LAZY,
]
