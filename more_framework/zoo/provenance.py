"""Fingerprints recorded with every run report and zoo entry: code, data and the run that produced it.

``code_fingerprint`` is taken when a run *starts* (``engine.prepare``, ``more train``), so a record names the code
that computed its numbers, not the code that happened to be checked out when it finished. It holds the git commit
and a clean/dirty flag of the checkout, one sha256 per source file of ``more_framework`` and the built-in plugins
(``files``: the results tables compare these with the checkout to say when a row's code has changed since), and,
with ``plugins``, the name, version and source sha256 of every plugin package that took part (third-party ones
included).
"""

from __future__ import annotations

import hashlib
import importlib.metadata
import subprocess
import sys
from pathlib import Path

import more_framework

#: hex digits kept per file digest (collisions are irrelevant at this size; records stay small)
FILE_DIGEST_CHARS = 16


def _package_dirs() -> list[Path]:
    dirs = [Path(more_framework.__file__).parent]
    try:
        import more_plugins

        dirs.append(Path(more_plugins.__file__).parent)
    except ImportError:
        pass
    return dirs


def repo_root() -> Path:
    """The checkout the framework is imported from (where its ``.git`` is, in a development install)."""
    return Path(more_framework.__file__).resolve().parent.parent


def source_files() -> dict[str, str]:
    """``{path relative to the checkout: sha256 prefix}`` of every Python source of the framework and the built-in
    plugins, in a stable order. The built-in plugins are keyed by their folder in the checkout (``plugins/...``)."""
    root = repo_root()
    out = {}
    for d in _package_dirs():
        for f in sorted(d.rglob("*.py")):
            if "__pycache__" in f.parts:
                continue
            try:
                key = str(f.resolve().relative_to(root))
            except ValueError:  # an installed (non-editable) copy: key by the import path
                key = str(f.relative_to(d.parent))
            out[key] = hashlib.sha256(f.read_bytes()).hexdigest()[:FILE_DIGEST_CHARS]
    return out


#: tracked paths that hold results, not code: changes there do not make a run's code "dirty"
OUTPUT_PATHS = ("docs", "README.md", "results", "benchmarks/results", "zoo")


def _git(*args: str, strip: bool = True) -> str | None:
    try:
        r = subprocess.run(["git", "-C", str(repo_root()), *args], capture_output=True, text=True, timeout=10)
    except (OSError, subprocess.SubprocessError):
        return None
    if r.returncode != 0:
        return None
    return r.stdout.strip() if strip else r.stdout


def code_fingerprint(plugins: list | None = None) -> dict:
    """sha256 over the sources of ``more_framework`` and the built-in plugins, one digest per file, the git
    commit and dirty flag of the checkout, and the packages of the plugin objects in ``plugins``."""
    files = source_files()
    h = hashlib.sha256()
    for k, v in files.items():
        h.update(k.encode())
        h.update(v.encode())
    out = {"sha256": h.hexdigest(), "version": more_framework.__version__}
    commit = _git("rev-parse", "HEAD")
    if commit:
        out["git_commit"] = commit
        # changed tracked files, less the outputs that runs and the tables write (they are not code)
        status = _git("status", "--porcelain", "--untracked-files=no", "--", ".", *(f":!{p}" for p in OUTPUT_PATHS),
                      strip=False)
        changed = sorted(line[3:] for line in (status or "").splitlines() if line.strip())
        out["git_dirty"] = bool(changed)
        if changed:
            out["git_dirty_files"] = changed[:50]
    out["files"] = files
    if plugins:
        out["plugins"] = plugin_fingerprints(plugins)
    return out


def _distribution_of(module: str) -> tuple[str, str]:
    top = module.split(".")[0]
    dists = importlib.metadata.packages_distributions().get(top) or []
    for d in dists:
        try:
            return d, importlib.metadata.version(d)
        except importlib.metadata.PackageNotFoundError:
            continue
    return top, ""


def _module_package_dir(module: str) -> Path | None:
    mod = sys.modules.get(module)
    f = getattr(mod, "__file__", None)
    return Path(f).resolve().parent if f else None


def plugin_fingerprints(plugins: list) -> list[dict]:
    """For each plugin object: its kind and name where it has them, the distribution and version that ship it,
    and the sha256 of the Python sources of the package folder its class lives in."""
    out, seen = [], set()
    for obj in plugins:
        cls = obj if isinstance(obj, type) else type(obj)
        module = cls.__module__
        d = _module_package_dir(module)
        key = (getattr(cls, "name", cls.__name__), module)
        if key in seen:
            continue
        seen.add(key)
        dist, version = _distribution_of(module)
        h = hashlib.sha256()
        if d is not None:
            for f in sorted(d.rglob("*.py")):
                if "__pycache__" not in f.parts:
                    h.update(str(f.relative_to(d)).encode())
                    h.update(f.read_bytes())
        out.append({"name": getattr(cls, "name", cls.__name__), "class": f"{module}.{cls.__qualname__}",
                    "distribution": dist, "version": version, "package_dir": d.name if d else None,
                    "sha256": h.hexdigest()})
    return out


def dataset_fingerprint(path: str | Path) -> str:
    """sha256 of a dataset directory's files (names and contents), read in blocks: our datasets and LeRobotDataset
    roots (whose videos may be larger than memory) alike."""
    from ..data.episodes import META_FILE, SEAL_FILE

    path = Path(path)
    h = hashlib.sha256()
    # a seal of one of our datasets (checksums added later, beside its files) only vouches for the others: the
    # fingerprint stays the same
    seal = path / SEAL_FILE if (path / META_FILE).is_file() else None
    for f in sorted(p for p in path.rglob("*") if p.is_file() and p != seal):
        h.update(str(f.relative_to(path)).encode())
        with open(f, "rb") as fh:
            for block in iter(lambda: fh.read(1 << 20), b""):
                h.update(block)
    return h.hexdigest()


def episodes_fingerprint(episodes) -> str:
    """sha256 of the arrays of a list of episodes (for editing data that is not a dataset on disk)."""
    h = hashlib.sha256()
    for e in episodes:
        for k in sorted(e.observations):
            h.update(e.observations[k].tobytes())
        h.update(e.actions.tobytes())
    return h.hexdigest()


def environment_info() -> dict:
    import platform

    import torch

    return {"python": sys.version.split()[0], "torch": torch.__version__, "platform": platform.platform(),
            "machine": platform.machine(), "cpus": _cpu_count(), "torch_threads": torch.get_num_threads(),
            "argv": sys.argv}


def _cpu_count() -> int:
    import os

    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:
        return os.cpu_count() or 1
