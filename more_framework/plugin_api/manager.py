"""Discovery and resolution of plugins: pluggy over the ``more_framework`` entry-point group."""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import pluggy

from . import hookspecs
from .interfaces import Backbone, EditMethod, FeatureExtractor, Labeler, Task

#: plugin kind -> (hook name, interface the registered classes must implement)
KINDS: dict[str, tuple[str, type]] = {
    "task": ("more_register_tasks", Task),
    "backbone": ("more_register_backbones", Backbone),
    "feature_extractor": ("more_register_feature_extractors", FeatureExtractor),
    "labeler": ("more_register_labelers", Labeler),
    "method": ("more_register_methods", EditMethod),
}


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


class Registry:
    """All plugins of all kinds, from every installed entry point (and any plugin object added by hand)."""

    def __init__(self, load_entry_points: bool = True, extra_plugins: list | None = None):
        self.pm = pluggy.PluginManager(hookspecs.PROJECT)
        self.pm.add_hookspecs(hookspecs)
        if load_entry_points:
            self.pm.load_setuptools_entrypoints(hookspecs.PROJECT)
        for p in extra_plugins or []:
            self.pm.register(p)
        self._by_kind: dict[str, dict[str, PluginInfo]] = {}
        self._collect()

    def _provider(self, plugin) -> tuple[str, str]:
        for plug, dist in self.pm.list_plugin_distinfo():
            if plug is plugin:
                return dist.project_name, dist.version
        return getattr(plugin, "__name__", type(plugin).__name__), ""

    def _collect(self) -> None:
        for kind, (hook_name, iface) in KINDS.items():
            found: dict[str, PluginInfo] = {}
            hook = getattr(self.pm.hook, hook_name)
            for impl in hook.get_hookimpls():
                provider, version = self._provider(impl.plugin)
                for cls in impl.function() or []:
                    if not (isinstance(cls, type) and issubclass(cls, iface)):
                        raise PluginError(f"{provider}: {hook_name} returned {cls!r}, which is not a subclass "
                                          f"of {iface.__module__}.{iface.__name__}")
                    name = getattr(cls, "name", None)
                    if not name:
                        raise PluginError(f"{provider}: {cls.__name__} has no 'name'")
                    if name in found and found[name].cls is not cls:
                        raise PluginError(f"two {kind} plugins are called {name!r}: {found[name].provider} "
                                          f"and {provider}")
                    found[name] = PluginInfo(kind, name, cls, provider, version)
            self._by_kind[kind] = found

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
            raise PluginError(f"no {kind} plugin named {name!r}; installed {kind} plugins: {installed}") from None

    def create(self, kind: str, name: str, options: dict | None = None):
        info = self.get(kind, name)
        try:
            return info.cls(**(options or {}))
        except TypeError as e:
            raise PluginError(f"bad options for {kind} plugin {name!r} ({info.provider}): {e}") from None


@lru_cache(maxsize=1)
def default_registry() -> Registry:
    return Registry()
