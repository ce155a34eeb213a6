"""Fingerprints recorded with every zoo entry: code, data and the run that produced it."""

from __future__ import annotations

import hashlib
import subprocess
import sys
from pathlib import Path

import more_framework


def _package_dirs() -> list[Path]:
    dirs = [Path(more_framework.__file__).parent]
    try:
        import more_plugins

        dirs.append(Path(more_plugins.__file__).parent)
    except ImportError:
        pass
    return dirs


def code_fingerprint() -> dict:
    """sha256 over the sources of ``more_framework`` and the built-in plugins, plus the git commit if any."""
    h = hashlib.sha256()
    for d in _package_dirs():
        for f in sorted(d.rglob("*.py")):
            h.update(str(f.relative_to(d.parent)).encode())
            h.update(f.read_bytes())
    out = {"sha256": h.hexdigest(), "version": more_framework.__version__}
    root = Path(more_framework.__file__).parent.parent
    try:
        commit = subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True, text=True,
                                timeout=5).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no"],
                               capture_output=True, text=True, timeout=5).stdout.strip()
        if commit:
            out["git_commit"] = commit
            out["git_dirty"] = bool(dirty)
    except (OSError, subprocess.SubprocessError):
        pass
    return out


def dataset_fingerprint(path: str | Path) -> str:
    """sha256 of a dataset directory's files (names and contents)."""
    path = Path(path)
    h = hashlib.sha256()
    for f in sorted(p for p in path.rglob("*") if p.is_file()):
        h.update(str(f.relative_to(path)).encode())
        h.update(f.read_bytes())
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
    import torch

    return {"python": sys.version.split()[0], "torch": torch.__version__, "argv": sys.argv}
