"""Resolve a validated spec into plugin instances and the base policy, checking that they fit together.

Everything that can be checked without doing work is checked here, so a spec that cannot run fails before any
demonstration is read or any model is trained: unknown plugin names (the error lists what is installed), a
feature extractor that does not support the backbone, modes that are not the task's, a base checkpoint that is
missing, corrupt, or of another backbone.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from .plugin_api.interfaces import Backbone, EditMethod, FeatureExtractor, Labeler, Policy, Task
from .plugin_api.manager import PluginError, Registry, default_registry
from .spec.loader import SpecError
from .spec.schema import EditSpec
from .zoo.store import ZooEntry, ZooError, ZooStore

PROJECT_ROOT = Path(__file__).resolve().parent.parent


def find_path(p: str | Path) -> Path:
    """A relative path is taken from the working directory, else from the project root (where specs/, zoo/
    and datasets/ live in a checkout)."""
    p = Path(p)
    if p.is_absolute() or p.exists():
        return p
    alt = PROJECT_ROOT / p
    return alt if alt.exists() else p


@dataclass
class Resolved:
    spec: EditSpec
    task: Task
    backbone: Backbone
    extractor: FeatureExtractor
    labeler: Labeler
    method: EditMethod
    zoo: ZooStore
    base_entry: ZooEntry | None
    base_path: Path

    def load_base(self) -> Policy:
        return self.backbone.load(self.base_path)


def _plugin(registry: Registry, kind: str, name: str, options: dict, field: str, source: str):
    try:
        return registry.create(kind, name, options)
    except PluginError as e:
        raise SpecError(source, [f"{field}: {e}"]) from None


def resolve_checkpoint(zoo: ZooStore, ref: str, field: str, source: str) -> tuple[ZooEntry | None, Path]:
    if ref.startswith("zoo:"):
        try:
            entry = zoo.resolve(ref)
        except ZooError as e:
            raise SpecError(source, [f"{field}: {e}"]) from None
        return entry, entry.path
    path = find_path(ref)
    if not path.is_dir():
        raise SpecError(source, [f"{field}: {ref!r} is neither a zoo reference ('zoo:ns/name') nor a directory"])
    return None, path


def resolve_spec(spec: EditSpec, registry: Registry | None = None, source: str = "<spec>") -> Resolved:
    registry = registry or default_registry()
    task = _plugin(registry, "task", spec.task.name, spec.task.options, "task.name", source)
    backbone = _plugin(registry, "backbone", spec.policy.backbone, spec.policy.options, "policy.backbone", source)
    extractor = _plugin(registry, "feature_extractor", spec.features.name, spec.features.options,
                        "features.name", source)
    labeler = _plugin(registry, "labeler", spec.labeler.name, spec.labeler.options, "labeler.name", source)
    method = create_method(registry, backbone.name, spec.method.name, spec.method.options, source)
    if backbone.name not in extractor.supported_backbones:
        raise SpecError(source, [
            f"features.name: feature extractor {extractor.name!r} does not support backbone {backbone.name!r} "
            f"(it supports: {', '.join(extractor.supported_backbones)}); extractors for {backbone.name!r}: "
            + (", ".join(n for n in registry.names("feature_extractor")
                         if backbone.name in registry.get("feature_extractor", n).cls.supported_backbones)
               or "none installed")])
    if set(spec.modes) != set(task.modes):
        raise SpecError(source, [f"modes: {spec.modes} must be the task's modes {list(task.modes)} "
                                 "(the classifier is K-way over all of them)"])
    zoo = ZooStore(find_path(spec.zoo))
    entry, path = resolve_checkpoint(zoo, spec.policy.checkpoint, "policy.checkpoint", source)
    if entry is not None:
        kind = entry.provenance.get("backbone")
        if kind and kind != backbone.name:
            raise SpecError(source, [f"policy.checkpoint: {entry.ref} is a {kind!r} checkpoint, but "
                                     f"policy.backbone is {backbone.name!r}"])
    if spec.data.source == "demos" and not find_path(spec.data.dataset).is_dir() and spec.data.generate is None:
        raise SpecError(source, [f"data.dataset: {spec.data.dataset!r} does not exist; make it with "
                                 f"`more demos {task.name} --out {spec.data.dataset}`"])
    return Resolved(spec, task, backbone, extractor, labeler, method, zoo, entry, path)


def create_method(registry: Registry, backbone: str, name: str, options: dict, source: str = "<spec>",
                  field: str = "method.name") -> EditMethod:
    """An edit-method plugin, refused if it does not work with ``backbone``."""
    method = _plugin(registry, "method", name, options, field, source)
    if method.supported_backbones and backbone not in method.supported_backbones:
        raise SpecError(source, [f"{field}: method {name!r} does not support backbone {backbone!r} "
                                 f"(it supports: {', '.join(method.supported_backbones)})"])
    return method
