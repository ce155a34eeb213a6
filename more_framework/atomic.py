"""Write a directory atomically: into a hidden temporary sibling, renamed into place only when complete."""

from __future__ import annotations

import os
import shutil
import tempfile
from contextlib import contextmanager
from pathlib import Path


@contextmanager
def atomic_directory(path: str | Path, replace: bool = True):
    """``with atomic_directory(p) as tmp: write files into tmp``. On success ``tmp`` becomes ``p`` (an existing
    ``p`` is replaced if ``replace``); on any exception, including KeyboardInterrupt, nothing is left behind."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{path.name}.", dir=path.parent))
    try:
        yield tmp
        if path.exists():
            if not replace:
                raise FileExistsError(f"{path} exists")
            if path.is_dir() and not any(path.iterdir()):
                path.rmdir()
            else:
                shutil.rmtree(path)
        os.replace(tmp, path)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
