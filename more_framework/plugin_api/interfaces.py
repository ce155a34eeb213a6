"""The interfaces of the plugin kinds. The hook specifications (``hookspecs.py``) return classes that implement
these; the engine only ever talks to a plugin through them.

Every plugin class has a ``name`` (what specs refer to) and is constructed with the ``options`` mapping from the
spec (``Task(**options)``, ``Labeler(**options)``, ...), so a plugin's options are its constructor's keyword
arguments and are validated by it. An edit method may also declare a pydantic model of its options
(:attr:`EditMethod.options_model`), which validates them first with the spec's one-screen errors.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
import torch
from pydantic import BaseModel
from torch import nn

from ..data.episodes import Episode


class Task(ABC):
    """A benchmark task: its modes, a gymnasium environment factory, scripted experts and the mode geometry."""

    name: ClassVar[str]
    #: the mode names, in the order used for classifier logits
    modes: ClassVar[tuple[str, ...]]
    max_episode_steps: ClassVar[int]
    #: worker processes that step the environments of a rollout (1: all in the policy's process); a task whose
    #: simulator is slow per environment sets more (an instance attribute is fine). ``MORE_EVAL_WORKERS``
    #: overrides it. See :mod:`more_framework.eval.env_workers`.
    eval_workers: int = 1

    @abstractmethod
    def make_env(self, split: str = "eval", render: bool = False):
        """A ``gymnasium.Env`` whose ``reset(seed=s)`` draws the initial state of seed ``s`` from ``split``
        (``"eval"``: held-out evaluation resets; ``"demo"``: the demonstration distribution).

        Observations are dicts of numpy arrays (the policy's inputs): vectors, camera images as uint8
        ``(H, W, 3)``, and a language instruction, if any, under ``"instruction"`` as zero-padded UTF-8 bytes
        (:mod:`more_framework.data.text`). ``info`` carries ``"is_success"`` and ``"state"`` (the privileged
        state vector the geometry rule reads)."""

    @abstractmethod
    def make_expert(self, mode: str, rng: np.random.Generator) -> Callable[[dict, dict], np.ndarray]:
        """A scripted expert for ``mode``: called as ``expert(obs, info)`` and returns one action."""

    @abstractmethod
    def geometry_mode(self, episode: Episode) -> str | None:
        """The mode of a trajectory from the task's geometry, or ``None`` when it is ambiguous."""

    def draw_episode(self, ax, episode: Episode, color, alpha: float = 0.6, linestyle: str = "-") -> None:
        """Draw a trajectory on a matplotlib axis (for the report's pictures). Optional."""

    def draw_scene(self, ax) -> None:
        """Draw the static scene (goal, obstacles) on a matplotlib axis. Optional."""

    def log_episode_rerun(self, rec, path: str, episode: Episode, color) -> None:
        """Log a trajectory to a rerun recording stream. Optional."""


class Policy(nn.Module):
    """What a backbone's policy object offers the engine (a ``torch.nn.Module``).

    Subclasses keep their full description in ``self.config`` (a dataclass with ``to_dict``)."""

    config: Any
    n_obs_steps: int
    horizon: int
    n_action_steps: int

    def bc_loss(self, batch: dict, generator: torch.Generator | None = None) -> torch.Tensor:
        """The backbone's own imitation loss per sample, shape ``(B,)`` (MoRE's retain loss)."""
        raise NotImplementedError

    def predict_action_chunk(self, obs: dict[str, torch.Tensor], generator=None) -> torch.Tensor:
        """The unchanged inference call: observation history ``(B, n_obs, ...)`` -> actions ``(B, n, A)``."""
        raise NotImplementedError

    def editable_parameters(self) -> list[nn.Parameter]:
        """Parameters MoRE may change (frozen encoders excluded)."""
        raise NotImplementedError

    def trainable_parameters(self) -> list[nn.Parameter]:
        """Parameters ``more train`` optimises when it trains the policy from scratch (default: all of them;
        a policy with a pretrained encoder it keeps fixed returns the rest). Parts frozen for *editing* are
        trained here."""
        return list(self.parameters())

    def fit_normalizers(self, obs: dict[str, torch.Tensor], action: torch.Tensor) -> None:
        """Fit input/output normalisation on training windows (before training from scratch)."""


class Backbone(ABC):
    """A policy architecture: build, save and load policies of it, and its training recipe."""

    name: ClassVar[str]

    @abstractmethod
    def build(self, config: dict, *, obs_shapes: dict[str, tuple], action_dim: int) -> Policy:
        """A freshly initialised policy for a task with these observation shapes and action size."""

    @abstractmethod
    def save(self, policy: Policy, directory: Path) -> list[str]:
        """Write ``config.json`` and ``model.safetensors`` (and anything else) into ``directory``; returns the
        file names written."""

    @abstractmethod
    def load(self, directory: Path) -> Policy:
        """Load a policy saved by :meth:`save` (or a foreign checkpoint layout the backbone understands)."""

    def default_training(self) -> dict:
        """The backbone's training recipe (optimizer, schedule, EMA); ``more train`` starts from it."""
        return {}


class FeatureExtractor(ABC):
    """The policy-dependent classifier input ``r_theta(x)`` of MoRE."""

    name: ClassVar[str]
    #: backbone names this extractor works with
    supported_backbones: ClassVar[tuple[str, ...]]

    @abstractmethod
    def features(self, policy: Policy, batch: dict, generator: torch.Generator | None = None) -> torch.Tensor:
        """Features ``(B, F)`` of a batch under ``policy``, differentiable into its editable parameters."""


class Labeler(ABC):
    """Assigns a mode (or ``None``: unlabeled) to each episode. Never uses the MoRE classifier."""

    name: ClassVar[str]

    @abstractmethod
    def label(self, episodes: Sequence[Episode], task: Task) -> list[str | None]:
        """One mode name (one of ``task.modes``) or ``None`` per episode."""


class EditMethod(ABC):
    """A way of changing a policy's behaviour mode from labeled editing data.

    The engine calls :meth:`prepare` once per training seed (target-independent work: MoRE's classifier,
    DynaGuide's dynamics model) and then :meth:`apply` once per desired set S.

    A method declares what it can be told: :attr:`options_model` (its ``method.options``, and ``more compare -o
    NAME.KEY=VALUE``) and :attr:`spec_sections` (top-level sections of the spec it owns, e.g. MoRE's ``edit`` and
    ``classifier``). Both are validated like the rest of the spec, with the same one-screen errors. It contributes
    its part of the report through :meth:`settings` and :meth:`report_section`. All four are optional: a method
    written before they existed (options checked by its constructor alone, no sections, the default report
    section) works unchanged. Which backbones it works with is :attr:`supported_backbones`, or, when that depends on
    what else is installed (DynaGuide needs the backbone's sampler guidance), :meth:`backbone_problem`."""

    name: ClassVar[str]
    #: ``"edited"``: weights change, inference path unchanged; ``"steered"``: inference itself changes
    kind: ClassVar[str] = "edited"
    #: the ``kind`` of the zoo entries its policies are published as (``"edited"``, or ``"filtered_retrain"`` for
    #: a policy trained anew rather than edited)
    publish_kind: ClassVar[str] = "edited"
    #: backbones it works with; empty means any backbone (read by the default :meth:`backbone_problem`)
    supported_backbones: ClassVar[tuple[str, ...]] = ()
    #: the pydantic model of its options (``method.options`` in a spec, ``-o NAME.KEY=VALUE`` for ``more
    #: compare``): one field per keyword argument of the constructor, with the method's defaults. The options are
    #: validated with it before the method is constructed (a bad one is a spec error naming the field, the value and
    #: what is allowed); only the options given are passed on. ``None``: the constructor's signature is the check.
    options_model: ClassVar[type[BaseModel] | None] = None
    #: top-level spec sections the method owns, ``{section: pydantic model}`` (the model's defaults are the
    #: method's). Every spec is validated with the sections of every installed method, so a spec that configures
    #: one method still loads when another is run (``more compare``); a section name no installed method owns is an
    #: unknown key. The method reads its sections through :meth:`MethodContext.section`.
    spec_sections: ClassVar[Mapping[str, type[BaseModel]]] = {}

    def __init__(self, **options):
        """With an :attr:`options_model`, the validated options are ``self.options`` (a method may instead take
        its options as keyword arguments of its own ``__init__``)."""
        if self.options_model is not None:
            self.options = self.options_model(**options)
        elif options:
            raise TypeError(f"{type(self).__name__} takes no options (got {', '.join(sorted(options))})")

    def backbone_problem(self, backbone: str, registry) -> str | None:
        """Why the method cannot run on ``backbone`` with the installed plugins (``registry``, a
        :class:`~more_framework.plugin_api.manager.Registry`), as a phrase for the spec error (``method 'NAME'
        does not support backbone 'B' (PHRASE)``); ``None`` if it can. Checked when a spec is resolved (and for
        every method ``more compare`` runs), before any work. The default reads :attr:`supported_backbones`."""
        if self.supported_backbones and backbone not in self.supported_backbones:
            return f"it supports: {', '.join(self.supported_backbones)}"
        return None

    def prepare(self, ctx: MethodContext, seed: int) -> dict:
        """Target-independent work for one training seed; returns information for the report."""
        return {}

    @abstractmethod
    def apply(self, ctx: MethodContext, target: tuple[str, ...], seed: int) -> MethodOutput:
        """The policy for desired set ``target``."""

    def settings(self, spec) -> dict:
        """What the method runs with, for the report (``method_settings``): by default its options (the
        validated ``self.options``, if it has an options model) and every spec section it owns."""
        out = {}
        opts = getattr(self, "options", None)
        if isinstance(opts, BaseModel):
            out.update(opts.model_dump())
        for section in self.spec_sections:
            value = getattr(spec, section, None)
            if isinstance(value, BaseModel):
                out[section] = value.model_dump()
        return out

    def report_section(self, report) -> list[str]:
        """Markdown lines of the method's own part of ``report.md`` (a heading, its settings, its per-seed
        diagnostics), given the run's report (:class:`more_framework.report.model.RunReport`); the engine prints
        them after the latency section. The default names the method."""
        return [f"Method `{report.method}` ({report.method_kind}).", ""]


class MethodContext:
    """What a method may use: the resolved spec and plugins, the registry they were resolved from, the base policy
    and the labeled editing data."""

    def __init__(self, resolved, base: Policy, data, spec_dict: dict):
        self.resolved = resolved
        self.spec = resolved.spec
        self.task: Task = resolved.task
        self.backbone: Backbone = resolved.backbone
        self.extractor: FeatureExtractor = resolved.extractor
        self.base = base
        self.data = data
        self.spec_dict = spec_dict

    @property
    def registry(self):
        """The :class:`~more_framework.plugin_api.manager.Registry` the spec was resolved with (the installed
        plugins; :meth:`Registry.guidance` gives a backbone's sampler guidance)."""
        registry = getattr(self.resolved, "registry", None)
        if registry is None:
            from .manager import default_registry

            registry = default_registry()
        return registry

    def section(self, name: str, model: type[BaseModel] | None = None):
        """The spec's section ``name`` as validated by the model of the method that owns it. A spec built without
        it (a plain :class:`~more_framework.spec.schema.EditSpec`) gives ``model()``, the owner's defaults, when a
        model is passed; otherwise a LookupError."""
        value = getattr(self.spec, name, None)
        if value is not None:
            return value
        if model is not None:
            return model()
        raise LookupError(f"the spec has no section {name!r}; no installed method owns one of that name")


class MethodOutput:
    def __init__(self, policy: Policy, info: dict | None = None, wall_s: float = 0.0):
        self.policy = policy
        self.info = info or {}
        self.wall_s = wall_s
