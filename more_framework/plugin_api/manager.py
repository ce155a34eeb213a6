"""Discovery and resolution of plugins: pluggy over the ``more_framework`` entry-point group."""

from __future__ import annotations

import importlib.metadata
from collections.abc import Mapping
from dataclasses import dataclass
from functools import lru_cache

import pluggy

from . import hookspecs
from .guidance import SamplerGuidance
from .interfaces import Backbone, EditMethod, FeatureExtractor, Labeler, Task

#: plugin kind -> (hook name, interface the registered classes must implement)
KINDS: dict[str, tuple[str, type]] = {
    "task": ("more_register_tasks", Task),
    "backbone": ("more_register_backbones", Backbone),
    "feature_extractor": ("more_register_feature_extractors", FeatureExtractor),
    "labeler": ("more_register_labelers", Labeler),
    "method": ("more_register_methods", EditMethod),
    "sampler_guidance": ("more_register_sampler_guidance", SamplerGuidance),
}
#: the attribute a kind's classes are keyed by (``name`` unless listed): a sampler guidance by its backbone
KEY_ATTRIBUTE: dict[str, str] = {"sampler_guidance": "backbone"}


class PluginError(LookupError):
    """A plugin could not be found or does not fit; the message says what is installed."""


@dataclass(frozen=True)
class PluginInfo:
    kind: str
    name: str
    cls: type
    provider: str  # the distribution (package) that registered it, or the plugin module's name
    version: str

    @property
    def doc(self) -> str:
        return (self.cls.__doc__ or "").strip().splitlines()[0] if self.cls.__doc__ else ""


@dataclass(frozen=True)
class BrokenPlugin:
    """An installed plugin that could not be loaded or registered: the rest of the registry works without it."""

    source: str  # the entry point (``name = module``) or the plugin object
    provider: str
    version: str
    reason: str  # one line


def _one_line(err: BaseException) -> str:
    text = " ".join(str(err).split())
    text = text if len(text) <= 240 else text[:237] + "..."
    return f"{type(err).__name__}: {text}" if text else type(err).__name__


class Registry:
    """All plugins of all kinds, from every installed entry point (and any plugin object added by hand).

    A plugin that fails to import, has a hook with a wrong signature, or returns something that is not a plugin
    class is *contained*: it is listed in :attr:`broken` with a one-line reason, and every other plugin works. A
    spec that names a plugin which is not available is told which packages are broken, and why. Sampler guidance
    (:meth:`guidance`) is keyed by backbone: two packages registering it for one backbone are both refused and
    listed as broken, naming each other, so that which one is used never depends on the order packages load in."""

    def __init__(self, load_entry_points: bool = True, extra_plugins: list | None = None):
        self.pm = pluggy.PluginManager(hookspecs.PROJECT)
        self.pm.add_hookspecs(hookspecs)
        self.broken: list[BrokenPlugin] = []
        self._dists: dict[int, tuple[str, str]] = {}
        if load_entry_points:
            self._load_entry_points()
        for p in extra_plugins or []:
            self._register(p, None, getattr(p, "__name__", type(p).__name__), ("", ""))
        self._by_kind: dict[str, dict[str, PluginInfo]] = {}
        #: backbone -> the sampler guidance registered for it, constructed once
        self._guidance: dict[str, SamplerGuidance] = {}
        #: backbone -> why it has no usable sampler guidance although some was registered (clashing packages)
        self._guidance_refused: dict[str, str] = {}
        self._collect()

    def _load_entry_points(self) -> None:
        seen = set()
        for dist in importlib.metadata.distributions():
            for ep in dist.entry_points:
                if ep.group != hookspecs.PROJECT or ep.name in seen:
                    continue
                seen.add(ep.name)  # the same package on sys.path twice registers once
                meta = (dist.metadata["name"] or "?", dist.version or "")
                try:
                    plugin = ep.load()
                except Exception as e:  # an entry point that does not import is one broken plugin, not a crash
                    self.broken.append(BrokenPlugin(f"{ep.name} = {ep.value}", *meta, _one_line(e)))
                    continue
                self._register(plugin, ep.name, f"{ep.name} = {ep.value}", meta)

    def _register(self, plugin, name: str | None, source: str, meta: tuple[str, str]) -> None:
        try:
            self.pm.register(plugin, name=name)
        except Exception as e:  # pluggy's validation of hook names and signatures
            self.broken.append(BrokenPlugin(source, *meta, _one_line(e)))
            return
        self._dists[id(plugin)] = meta

    def _provider(self, plugin) -> tuple[str, str]:
        meta = self._dists.get(id(plugin))
        if meta and meta[0]:
            return meta
        return getattr(plugin, "__name__", type(plugin).__name__), ""

    def _collect(self) -> None:
        for kind, (hook_name, iface) in KINDS.items():
            found: dict[str, PluginInfo] = {}
            clashes: dict[str, list[PluginInfo]] = {}
            key = KEY_ATTRIBUTE.get(kind, "name")
            hook = getattr(self.pm.hook, hook_name)
            for impl in hook.get_hookimpls():
                provider, version = self._provider(impl.plugin)
                try:
                    classes = list(impl.function() or [])
                except Exception as e:
                    self.broken.append(BrokenPlugin(f"{provider}: {hook_name}()", provider, version, _one_line(e)))
                    continue
                for cls in classes:
                    problem = self._check_class(cls, iface, hook_name, kind, found, provider)
                    if problem:
                        self.broken.append(BrokenPlugin(f"{provider}: {hook_name}()", provider, version, problem))
                        continue
                    name = getattr(cls, key)
                    info = PluginInfo(kind, name, cls, provider, version)
                    if name in found and found[name].cls is not cls:  # two guidances for one backbone
                        clashes.setdefault(name, [found[name]]).append(info)
                        continue
                    found[name] = info
            for name, infos in clashes.items():  # refused, both: which one wins must not depend on load order
                del found[name]
                two = len(infos) == 2
                reason = (f"{'two' if two else len(infos)} plugins register sampler guidance for backbone {name!r}: "
                          + " and ".join(f"{i.provider} ({i.cls.__qualname__})" for i in infos)
                          + f"; uninstall {'one' if two else 'all but one'} of them")
                self._guidance_refused[name] = reason
                self.broken.append(BrokenPlugin(f"{hook_name}() for backbone {name!r}",
                                                ", ".join(i.provider for i in infos), "", reason))
            self._by_kind[kind] = found
        self._construct_guidance()

    def _construct_guidance(self) -> None:
        hook_name = KINDS["sampler_guidance"][0]
        for backbone, info in list(self._by_kind["sampler_guidance"].items()):
            try:
                self._guidance[backbone] = info.cls()
            except Exception as e:  # an abstract method left out, a constructor that needs arguments
                del self._by_kind["sampler_guidance"][backbone]
                self.broken.append(BrokenPlugin(f"{info.provider}: {hook_name}()", info.provider, info.version,
                                                f"{info.cls.__qualname__}() failed: {_one_line(e)}"))

    @staticmethod
    def _check_class(cls, iface: type, hook_name: str, kind: str, found: dict, provider: str) -> str | None:
        """Why ``cls`` cannot be registered (None if it can)."""
        if not (isinstance(cls, type) and issubclass(cls, iface)):
            return f"{hook_name} returned {cls!r}, which is not a subclass of {iface.__module__}.{iface.__name__}"
        key = KEY_ATTRIBUTE.get(kind, "name")
        name = getattr(cls, key, None)
        if not name:
            return f"{cls.__name__} has no {key!r}"
        if kind == "sampler_guidance":
            return None  # two for one backbone: both refused (Registry._collect)
        if name in found and found[name].cls is not cls:
            return f"two {kind} plugins are called {name!r}: {found[name].provider} and {provider}"
        if kind == "method":
            return method_declaration_problem(cls, found)
        return None

    def spec_sections(self) -> dict[str, tuple[str, type]]:
        """Every spec section an installed method owns: ``{section: (method name, pydantic model)}``, in the order
        of the methods' names, each method's sections in the order it declares them."""
        out: dict[str, tuple[str, type]] = {}
        for name, info in sorted(self._by_kind["method"].items()):
            for section, model in dict(info.cls.spec_sections).items():
                out.setdefault(section, (name, model))
        return out

    def names(self, kind: str) -> list[str]:
        return sorted(self._by_kind[kind])

    def all(self) -> list[PluginInfo]:
        return [info for kind in KINDS for _, info in sorted(self._by_kind[kind].items())]

    def get(self, kind: str, name: str) -> PluginInfo:
        if kind not in self._by_kind:
            raise PluginError(f"unknown plugin kind {kind!r}; kinds are {sorted(self._by_kind)}")
        try:
            return self._by_kind[kind][name]
        except KeyError:
            installed = ", ".join(self.names(kind)) or "none"
            msg = f"no {kind} plugin named {name!r}; installed {kind} plugins: {installed}"
            if self.broken:
                msg += "; broken plugins (not loaded): " + "; ".join(
                    f"{b.provider} ({b.source}): {b.reason}" for b in self.broken)
            raise PluginError(msg) from None

    def guidance(self, backbone: str) -> SamplerGuidance:
        """The sampler guidance registered for ``backbone`` (``more_register_sampler_guidance``); a PluginError
        saying why there is none (:meth:`guidance_problem`)."""
        problem = self.guidance_problem(backbone)
        if problem:
            raise PluginError(f"backbone {backbone!r}: {problem}")
        return self._guidance[backbone]

    def guidance_problem(self, backbone: str) -> str | None:
        """Why ``backbone`` has no usable sampler guidance, one line (``None`` if it has one): the packages whose
        registrations for it clash, or that none is registered, with the backbones that have one and any sampler
        guidance that could not be registered."""
        if backbone in self._guidance:
            return None
        if backbone in self._guidance_refused:
            return self._guidance_refused[backbone]
        hook_name = KINDS["sampler_guidance"][0]
        msg = ("no sampler guidance is registered for it; backbones with sampler guidance: "
               f"{', '.join(self.names('sampler_guidance')) or 'none'}; a backbone's package registers its own "
               f"through the {hook_name} hook, docs/plugins.md")
        broken = [b for b in self.broken if hook_name in b.source]
        if broken:
            msg += "; broken sampler guidance (not loaded): " + "; ".join(f"{b.provider}: {b.reason}" for b in broken)
        return msg

    def create(self, kind: str, name: str, options: dict | None = None):
        info = self.get(kind, name)
        try:
            return info.cls(**(options or {}))
        except TypeError as e:
            raise PluginError(f"bad options for {kind} plugin {name!r} ({info.provider}): {e}") from None


def method_declaration_problem(cls: type, found: dict) -> str | None:
    """Why an edit method's declarations cannot be used (None if they can): an ``options_model`` that is not a
    pydantic model, ``spec_sections`` that are not ``{name: pydantic model}``, a section named like a field of the
    spec itself, or one another method already owns with another model."""
    from pydantic import BaseModel

    from ..spec.schema import EditSpec

    def is_model(m) -> bool:
        return isinstance(m, type) and issubclass(m, BaseModel)

    opts = getattr(cls, "options_model", None)
    if opts is not None and not is_model(opts):
        return f"{cls.__name__}.options_model is {opts!r}, not a pydantic model class"
    sections = getattr(cls, "spec_sections", {}) or {}
    if not isinstance(sections, Mapping):
        return f"{cls.__name__}.spec_sections must map section names to pydantic models, got {type(sections).__name__}"
    for section, model in sections.items():
        if not (isinstance(section, str) and section.isidentifier()):
            return f"{cls.__name__}.spec_sections: {section!r} is not a section name (an identifier)"
        if not is_model(model):
            return f"{cls.__name__}.spec_sections[{section!r}] is {model!r}, not a pydantic model class"
        if section in EditSpec.model_fields:
            return f"{cls.__name__}.spec_sections: {section!r} is a field of the spec itself"
        for other in found.values():
            if other.cls is cls:
                continue
            theirs = dict(getattr(other.cls, "spec_sections", {}) or {}).get(section)
            if theirs is not None and theirs is not model:
                return (f"{cls.__name__}.spec_sections: section {section!r} is already owned by method "
                        f"{other.name!r} ({other.provider}) with another model")
    return None


@lru_cache(maxsize=1)
def default_registry() -> Registry:
    return Registry()
