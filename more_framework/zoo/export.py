"""``more zoo export REF DIR --format F``: a verified zoo entry written as another stack's checkpoint.

The entry's backbone does the writing (``Backbone.export``, with the formats it lists in ``export_formats``); this
module verifies the entry, asks the backbone what would stop the export (``Backbone.check_export``, from the
entry's small files), loads its policy, and has the backbone write into a staging directory that becomes ``DIR``
only when complete (an existing non-empty ``DIR`` is refused, as ``more zoo fetch`` does).
"""

from __future__ import annotations

from pathlib import Path

from ..atomic import atomic_directory
from .store import ZooError, ZooStore, _fetch_target


class ExportRefusedError(ValueError):
    """The entry's backbone found, before loading it, why it cannot be written in the asked format."""


def parse_options(pairs: list[str]) -> dict[str, str]:
    """``["state_dims=2"]`` -> ``{"state_dims": "2"}``; a pair without ``=`` is a ZooError."""
    out = {}
    for p in pairs:
        if "=" not in p:
            raise ZooError(f"export option {p!r} is not KEY=VALUE")
        k, v = p.split("=", 1)
        out[k.strip()] = v.strip()
    return out


def export_entry(zoo: ZooStore, ref: str, dest: str | Path, fmt: str, options: dict | None = None,
                 registry=None) -> tuple[Path, list[str]]:
    """Write the entry ``ref`` into ``dest`` in format ``fmt``; returns ``dest`` and the files written."""
    if registry is None:
        from ..plugin_api.manager import default_registry

        registry = default_registry()
    entry = zoo.resolve(ref, verify=True)
    prov = entry.provenance
    name = prov.get("backbone")
    if not name:
        raise ZooError(f"{entry.ref}: its provenance names no backbone")
    spec_policy = ((prov.get("spec") or {}).get("policy") or {})
    backbone_options = spec_policy.get("options") or {} if spec_policy.get("backbone") == name else {}
    backbone = registry.create("backbone", name, backbone_options)
    formats = tuple(getattr(backbone, "export_formats", ()))
    if fmt not in formats:
        raise ZooError(f"{entry.ref} is a {name!r} checkpoint, which exports "
                       + (f"the formats {', '.join(formats)}" if formats else "no format")
                       + f", not {fmt!r}")
    dest = _fetch_target(Path(dest))
    # before the weights are loaded (a real π0.5 takes a minute): what the backbone can tell from the small files
    check = getattr(backbone, "check_export", None)
    problems = list(check(entry.path, fmt, dict(options or {}))) if check is not None else []
    if problems:
        raise ExportRefusedError(f"{entry.ref} is not exported as {fmt} (nothing was loaded or written):\n  - "
                                 + "\n  - ".join(problems))
    policy = backbone.load(entry.path)
    with atomic_directory(dest) as tmp:
        written = backbone.export(policy, entry.path, tmp, fmt, **dict(options or {}))
    return dest, written
