"""The interfaces of the plugin kinds. The hook specifications (``hookspecs.py``) return classes that implement
these; the engine only ever talks to a plugin through them.

Every plugin class has a ``name`` (what specs refer to) and is constructed with the ``options`` mapping from the
spec (``Task(**options)``, ``Labeler(**options)``, ...), so a plugin's options are its constructor's keyword
arguments and are validated by it. An edit method may also declare a pydantic model of its options
(:attr:`EditMethod.options_model`), which validates them first with the spec's one-screen errors.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
from abc import ABC, abstractmethod
from collections.abc import Callable, Iterator, Mapping, Sequence
from contextvars import ContextVar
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
    #: the reset splits ``make_env`` accepts (None: not declared, so a spec's splits are checked only when the
    #: environment is made); a spec naming another split is refused when it is resolved
    splits: tuple[str, ...] | None = None
    #: whether ``make_env`` gives an environment; a data-only task (recordings of a real robot: ``recorded``) says
    #: False, and its runs are edited from recorded data and evaluated offline (``eval.mode: offline``)
    simulated: bool = True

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


def _window_length(name: str) -> property:
    """``n_obs_steps`` / ``horizon`` / ``n_action_steps``: read from ``self.config`` unless the policy sets its own."""
    key = f"_{name}"

    def get(self) -> int:
        value = self.__dict__.get(key)
        if value is not None:
            return value
        config = self.__dict__.get("config")
        if config is None or not hasattr(config, name):  # nn.Module then reports the attribute as missing
            raise AttributeError(name)
        return getattr(config, name)

    def set(self, value: int) -> None:
        self.__dict__[key] = int(value)

    return property(get, set, doc=f"The policy's ``{name}`` (from its config unless set on the policy).")


@dataclasses.dataclass
class NoiseRows:
    """The rows of a policy call's batch that this process computes, as rows ``start .. start + b`` of a batch of
    ``total`` (:meth:`Policy.noise_rows`). ``foreign`` is set when the call drew from ``generator`` other than
    through :meth:`Policy.draw_noise`; ``drawn`` holds this process's rows of every draw when ``record`` is set."""

    total: int
    start: int
    generator: torch.Generator | None
    record: bool = False
    drawn: list[torch.Tensor] = dataclasses.field(default_factory=list)
    foreign: bool = False
    state: torch.Tensor | None = None


#: the rows in effect (:meth:`Policy.noise_rows`); ``None``: the call computes the whole batch
_NOISE_ROWS: ContextVar[NoiseRows | None] = ContextVar("more_noise_rows", default=None)


def _generator_state(generator: torch.Generator | None) -> torch.Tensor | None:
    return None if generator is None else generator.get_state()


class Policy(nn.Module):
    """What a backbone's policy object offers the engine (a ``torch.nn.Module``); docs/plugins.md is the contract.

    Subclasses keep their full description in ``self.config`` (a :class:`~more_framework.plugin_api.PolicyConfig`
    dataclass, or any object with ``to_dict``). The three window lengths the engine reads are taken from it unless the
    policy sets them itself: ``n_obs_steps`` observation frames per window, ``horizon`` action steps the policy
    predicts, of which ``n_action_steps`` (starting at the current frame) are executed per call."""

    config: Any
    n_obs_steps = _window_length("n_obs_steps")
    horizon = _window_length("horizon")
    n_action_steps = _window_length("n_action_steps")

    @property
    def device(self) -> torch.device:
        """Where the policy computes: the device of its first parameter (or buffer; the CPU if it has none)."""
        dev = self.__dict__.get("_device")
        if dev is not None:
            return dev
        for t in self.parameters():
            return t.device
        for t in self.buffers():
            return t.device
        return torch.device("cpu")

    @device.setter
    def device(self, value) -> None:
        self.__dict__["_device"] = torch.device(value)

    def draw_noise(self, shape: Sequence[int], generator: torch.Generator | None = None,
                   device: torch.device | None = None) -> torch.Tensor:
        """Standard normal sampling noise of ``shape`` (batch first), drawn from ``generator`` on the generator's
        own device and moved to ``device`` (default: the policy's), so that a CPU generator may drive a policy on a
        GPU. Policies draw their sampling noise through this: under :meth:`noise_rows` the draw is made for the
        whole batch and this process's rows are returned, which keeps a distributed evaluation's noise equal to
        the local batched evaluation's (:mod:`more_framework.eval.distributed`)."""
        shape = tuple(int(x) for x in shape)
        device = self.device if device is None else device
        gdev = generator.device if generator is not None else device
        rows = _NOISE_ROWS.get()
        if rows is None or generator is None or generator is not rows.generator:
            if rows is not None:  # a draw the rows do not cover: this process's stream is its own
                rows.foreign = True
            return torch.randn(shape, generator=generator, device=gdev).to(device)
        if not shape or rows.start + shape[0] > rows.total:
            raise ValueError(f"draw_noise: a batch of {shape[0] if shape else 0} at row {rows.start} does not fit "
                             f"the {rows.total} rows of noise_rows")
        if not torch.equal(generator.get_state(), rows.state):
            rows.foreign = True  # the call drew from the generator other than through draw_noise
        full = torch.randn((rows.total, *shape[1:]), generator=generator, device=gdev)
        rows.state = generator.get_state()
        out = full[rows.start: rows.start + shape[0]]
        if rows.record:
            rows.drawn.append(out.cpu().clone())
        return out.to(device)

    @contextlib.contextmanager
    def noise_rows(self, total: int, start: int, generator: torch.Generator | None,
                   record: bool = False) -> Iterator[NoiseRows]:
        """Within it, every :meth:`draw_noise` from ``generator`` (by this policy or any other, e.g. a wrapped base
        policy) draws the noise of a batch of ``total`` and returns rows ``start`` on: this process computes a
        contiguous share of a batch whose other rows other processes compute. Yields the :class:`NoiseRows`, whose
        ``foreign`` flag (set on exit too) says that the generator was also used directly."""
        rows = NoiseRows(int(total), int(start), generator, record, state=_generator_state(generator))
        token = _NOISE_ROWS.set(rows)
        try:
            yield rows
        finally:
            _NOISE_ROWS.reset(token)
            if generator is not None and not torch.equal(generator.get_state(), rows.state):
                rows.foreign = True

    def bc_loss(self, batch: dict, generator: torch.Generator | None = None) -> torch.Tensor:
        """The backbone's own imitation loss per sample, shape ``(B,)`` (MoRE's retain loss)."""
        raise NotImplementedError

    def anchor_loss(self, batch: dict, reference: Policy, generator: torch.Generator | None = None) -> torch.Tensor:
        """Per-sample distance, shape ``(B,)``, between this policy's and the frozen ``reference`` policy's
        predictions on the same noised inputs of ``batch`` (the edit's optional anchor to the base policy,
        ``edit.anchor``; for a diffusion policy the squared difference of the predicted noise, which bounds the KL
        between the two reverse processes). Optional: a backbone without it cannot run an edit with an anchor."""
        raise NotImplementedError(f"{type(self).__name__} has no anchor_loss: edit.anchor needs one")

    def frozen_inputs(self, obs: dict) -> dict[str, torch.Tensor]:
        """What this policy computes from an observation window with weights that stay fixed while it is edited (a
        frozen image encoder's features), as extra observation entries ``(B, ...)`` that its losses read instead of
        recomputing them. An edit computes them once for every editing window, with the policy in eval mode and
        no gradient, and adds them to the windows' observations; a policy must use an entry only while it still
        matches its own weights (name it after a digest of them) and those weights take no gradient, and must
        give the same losses with and without it. Optional: the default has none (nothing is cached)."""
        return {}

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

    def trainable_group(self, name: str) -> list[nn.Parameter]:
        """The parameters of one of the groups the backbone declares (:attr:`Backbone.trainable_groups`), which a
        spec's ``runtime.trainable`` may name (π0.5: ``action_expert``). Optional; the default has none."""
        raise KeyError(name)

    def set_gradient_checkpointing(self, enabled: bool) -> None:
        """Recompute activations in the backward pass instead of keeping them (``runtime.gradient_checkpointing``),
        for backbones that set :attr:`Backbone.supports_gradient_checkpointing`. Must not change any value: the
        same losses and gradients. Optional; the default has none."""
        raise NotImplementedError(f"{type(self).__name__} does not support gradient checkpointing")

    def executed_chunk(self, actions: torch.Tensor) -> torch.Tensor:
        """The ``n_action_steps`` actions to execute out of a predicted sequence ``(B, horizon, A)`` whose first
        step is aligned with the oldest observation frame: steps ``n_obs_steps - 1`` to
        ``n_obs_steps - 1 + n_action_steps`` (the current frame on)."""
        start = self.n_obs_steps - 1
        return actions[:, start: start + self.n_action_steps]


class Backbone(ABC):
    """A policy architecture: build, save and load policies of it, and its training recipe.

    A backbone whose policy is ``policy_class(config_class(...))`` declares the two classes and gets all three of
    :meth:`build`, :meth:`save` and :meth:`load` written once here (``config.json`` + ``model.safetensors``); it
    overrides any of them for anything else (foreign checkpoint layouts, image inputs, pretrained parts)."""

    name: ClassVar[str]
    #: names of parameter groups its policies give through :meth:`Policy.trainable_group`, which a spec's
    #: ``runtime.trainable`` may name besides ``editable`` and ``all`` (optional)
    trainable_groups: ClassVar[tuple[str, ...]] = ()
    #: whether its policies implement :meth:`Policy.set_gradient_checkpointing` (``runtime.gradient_checkpointing``)
    supports_gradient_checkpointing: ClassVar[bool] = False
    #: the policy class the default :meth:`build` / :meth:`load` construct as ``policy_class(config)``
    policy_class: ClassVar[type[Policy] | None] = None
    #: its config dataclass (a :class:`~more_framework.plugin_api.PolicyConfig`)
    config_class: ClassVar[type | None] = None

    def build(self, config: dict, *, obs_shapes: dict[str, tuple], action_dim: int) -> Policy:
        """A freshly initialised policy for a task with these observation shapes and action size.

        The default reads the spec's ``backbone.config`` into :attr:`config_class`, adding ``obs_keys`` (the
        spec's, else every observation key, sorted), ``obs_dim`` (their summed sizes: vector observations only)
        and ``action_dim``; a config class without those fields gets only the ones it has."""
        cls = self._classes("build")
        cfg = dict(config)
        names = {f.name for f in dataclasses.fields(cls[1])} if dataclasses.is_dataclass(cls[1]) else set()
        if "obs_keys" in names or "obs_dim" in names:
            keys, dim = vector_observation(self.name, cfg.get("obs_keys"), obs_shapes)
            cfg.update({k: v for k, v in (("obs_keys", keys), ("obs_dim", dim)) if k in names})
        if "action_dim" in names:
            cfg["action_dim"] = int(action_dim)
        if "type" in names:
            cfg.setdefault("type", self.name)
        return cls[0](cls[1].from_dict(cfg))

    def save(self, policy: Policy, directory: Path) -> list[str]:
        """Write ``config.json`` and ``model.safetensors`` (and anything else) into ``directory``; returns the
        file names written. ``directory`` is an empty staging folder the zoo moves into place when complete.

        The default writes ``policy.config.to_dict()`` and the state dict (CPU, contiguous)."""
        from safetensors.torch import save_file

        directory = Path(directory)
        directory.mkdir(parents=True, exist_ok=True)
        (directory / "config.json").write_text(json.dumps(policy.config.to_dict(), indent=2))
        state = {k: v.detach().cpu().contiguous() for k, v in policy.state_dict().items()}
        save_file(state, str(directory / "model.safetensors"), metadata={"format": "pt", "type": self.name})
        return ["config.json", "model.safetensors"]

    def load(self, directory: Path) -> Policy:
        """Load a policy saved by :meth:`save` (or a foreign checkpoint layout the backbone understands).

        The default refuses a ``config.json`` of another ``type``, a config key the config class does not know,
        and weights that do not match the config (missing or unexpected tensors); the policy is in eval mode."""
        from safetensors.torch import load_file

        policy_cls, config_cls = self._classes("load")
        directory = Path(directory)
        cfg = json.loads((directory / "config.json").read_text())
        if cfg.get("type", self.name) != self.name:
            raise ValueError(f"{directory} holds a {cfg.get('type')!r} checkpoint, not {self.name!r}")
        names = {f.name for f in dataclasses.fields(config_cls)} if dataclasses.is_dataclass(config_cls) else set()
        if "type" not in names:
            cfg.pop("type", None)
        policy = policy_cls(config_cls.from_dict(cfg))
        try:
            missing, unexpected = policy.load_state_dict(load_file(str(directory / "model.safetensors")),
                                                         strict=False)
        except RuntimeError as e:  # shapes differ from what the config builds
            raise ValueError(f"checkpoint {directory} does not match its config: {e}") from None
        if missing or unexpected:
            raise ValueError(f"checkpoint {directory} does not match its config: missing {missing}, "
                             f"unexpected {unexpected}")
        policy.eval()
        return policy

    def default_training(self) -> dict:
        """The backbone's training recipe (optimizer, schedule, EMA); ``more train`` starts from it."""
        return {}

    #: the foreign checkpoint layouts :meth:`export` writes (``more zoo export --format``); none by default
    export_formats: ClassVar[tuple[str, ...]] = ()

    def export(self, policy: Policy, source: Path, directory: Path, fmt: str, **options) -> list[str]:
        """Write ``policy`` (loaded from the zoo entry at ``source``) into ``directory``, an empty staging folder, as
        a checkpoint of another stack (``fmt``, one of :attr:`export_formats`), loadable there as it is; returns
        the file names written. ``options`` come from ``more zoo export -o KEY=VALUE``. Optional."""
        raise NotImplementedError(f"backbone {self.name!r} exports no format")

    def check_export(self, source: Path, fmt: str, options: dict[str, str]) -> list[str]:
        """Why the zoo entry at ``source`` cannot be written as ``fmt`` with these ``options``, worked out from its
        small files (config, headers) before :meth:`export` loads its weights: bad or missing options, sizes the
        other stack cannot build. One short message per problem; ``more zoo export`` refuses with them before
        anything is loaded or written. Optional: the default finds nothing (``export`` may still refuse)."""
        return []

    def check_against_task(self, directory: Path, obs_shapes: dict[str, tuple], action_dim: int) -> list[str]:
        """Whether the checkpoint in ``directory`` can run on a task whose observations have these per-frame shapes
        and whose actions have ``action_dim`` entries, worked out before its weights are read (cameras, state and
        action sizes, tokenizer, statistics). One short message per mismatch, naming the checkpoint, the field,
        what it has and what the task gives, and what to set; ``more spec validate`` and every run show them as
        spec errors before any work. Optional: the default finds nothing."""
        return []

    def checkpoint_dtypes(self, directory: Path) -> dict[str, str]:
        """The safetensors dtype (``"F32"``, ``"BF16"``, ...) of each tensor of the checkpoint in ``directory``,
        under its state-dict name: an edited checkpoint is saved in these dtypes (a tensor not named here keeps
        the dtype the policy was loaded with). The default reads the names of ``model.safetensors`` as they are."""
        from ..inspect import read_weights_header

        return {k: v.dtype for k, v in read_weights_header(directory)[0].items()}

    def _classes(self, what: str) -> tuple[type, type]:
        if self.policy_class is None or self.config_class is None:
            raise NotImplementedError(f"backbone {self.name!r} implements neither {what}() nor declares "
                                      "policy_class and config_class (docs/plugins.md, 'Backbone')")
        return self.policy_class, self.config_class


def vector_observation(backbone: str, obs_keys, obs_shapes: dict[str, tuple]) -> tuple[tuple[str, ...], int]:
    """The observation keys a state-vector policy concatenates (``obs_keys``, else every key, sorted) and their
    summed size; a key the task does not produce, or a non-vector one, is a ``ValueError`` naming it."""
    keys = tuple(obs_keys or sorted(obs_shapes))
    for k in keys:
        if k not in obs_shapes:
            raise ValueError(f"observation key {k!r} not produced by the task (it has {sorted(obs_shapes)})")
        if len(obs_shapes[k]) != 1:
            raise ValueError(f"{backbone} takes vector observations; {k!r} has shape {obs_shapes[k]}")
    return keys, sum(int(obs_shapes[k][0]) for k in keys)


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

    def spec_problems(self, spec) -> list[str]:
        """What in ``spec`` the method cannot run with that its section models cannot see alone (a combination
        with another section, e.g. an option that needs a ``runtime.dtype``): one ``field: why`` line each,
        reported with the spec's other problems when it is resolved (and for every method ``more compare`` runs),
        before any work. Optional: the default finds none."""
        return []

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

    def batch_size(self, spec) -> int | None:
        """How many windows one gradient step of the method holds activations for (all its loss terms together),
        for the memory estimate ``more spec validate`` prints. Optional: ``None`` (the default) says nothing, and
        the estimate is for a batch of 32."""
        return None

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
