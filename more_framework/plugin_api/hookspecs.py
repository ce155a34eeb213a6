"""Hook specifications: the documented contract between ``more`` and its plugins.

A plugin is a module (or object) with functions marked ``@more_framework.hookimpl`` named after the hooks below.
Built-in plugins and third-party packages register the same way, through the ``more_framework`` entry-point
group in their package metadata::

    [project.entry-points.more_framework]
    my_backbone = "my_package.more_plugin"

Each ``more_register_*`` hook returns a list of classes implementing the matching interface of
:mod:`more_framework.plugin_api.interfaces`. A class's ``name`` attribute is the name specs use; it is
constructed with the spec's ``options`` mapping as keyword arguments. The exception is
``more_register_sampler_guidance``: its classes (:mod:`more_framework.plugin_api.guidance`) are keyed by the
backbone they guide and constructed once, without arguments.
"""

from __future__ import annotations

import pluggy

PROJECT = "more_framework"

hookspec = pluggy.HookspecMarker(PROJECT)
hookimpl = pluggy.HookimplMarker(PROJECT)


@hookspec
def more_register_tasks() -> list[type]:
    """Task classes (subclasses of :class:`~more_framework.plugin_api.interfaces.Task`).

    A task gives its mode names, a gymnasium environment factory whose ``reset(seed=...)`` draws evaluation or
    demonstration initial states, a scripted expert per mode and the geometry rule that assigns a mode to a
    trajectory."""


@hookspec
def more_register_backbones() -> list[type]:
    """Backbone classes (subclasses of :class:`~more_framework.plugin_api.interfaces.Backbone`).

    A backbone builds, saves (``config.json`` + ``model.safetensors``) and loads policies. Its policies compute
    their own imitation loss (MoRE's retain loss), run their unchanged inference call and name their editable
    parameters."""


@hookspec
def more_register_feature_extractors() -> list[type]:
    """Feature-extractor classes (subclasses of
    :class:`~more_framework.plugin_api.interfaces.FeatureExtractor`).

    An extractor lists the backbones it supports (checked when a spec is resolved, before any work starts)
    and computes the classifier input ``r_theta(x)`` differentiably under the current policy."""


@hookspec
def more_register_labelers() -> list[type]:
    """Labeler classes (subclasses of :class:`~more_framework.plugin_api.interfaces.Labeler`).

    A labeler assigns each episode (demonstration or rollout) a mode or leaves it unlabeled."""


@hookspec
def more_register_methods() -> list[type]:
    """Edit-method classes (subclasses of :class:`~more_framework.plugin_api.interfaces.EditMethod`).

    A method takes the resolved task, the base policy and the labeled editing data and returns, per desired set
    S, either an *edited* policy (new weights, the base policy's inference path) or a *steered* policy (a
    wrapper that changes inference). ``more`` (MoRE) is the default; the baselines register the same way. A method
    may declare the model of its options (``options_model``) and the spec sections it owns (``spec_sections``), and
    contribute its part of the report (``settings``, ``report_section``); docs/plugins.md."""


@hookspec
def more_register_sampler_guidance() -> list[type]:
    """Sampler-guidance classes (subclasses of :class:`~more_framework.plugin_api.guidance.SamplerGuidance`), one
    per backbone, named by their ``backbone`` attribute rather than a ``name``.

    A guidance tells a method that steers the sampler (``dynaguide``) how to read a backbone's policies
    (observation embedding, action space and its noising, final state) and builds the guided policy. It is
    constructed once, without arguments. A backbone's own package usually registers it; the ``dynaguide`` method
    works on exactly the backbones that have one. Two registrations for one backbone are refused (both, with the
    two providers named) until one is uninstalled."""
