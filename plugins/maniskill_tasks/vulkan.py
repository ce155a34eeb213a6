"""Finding a Vulkan driver for SAPIEN (ManiSkill3's simulator) on machines without a GPU.

SAPIEN creates a Vulkan instance whenever a scene may be rendered, and building any visual shape (a colour
material) needs it too, even for state observations. ``scripts/setup_lavapipe.sh`` unpacks Mesa's software
driver (lavapipe) into ``<repo>/.lavapipe``; :func:`activate_lavapipe` points the current process at it, which works
as long as it runs before SAPIEN creates its first Vulkan instance (importing :mod:`sapien` is fine):

* ``VK_ICD_FILENAMES`` / ``VK_DRIVER_FILES``: the unpacked ICD manifest (read by the Vulkan loader when it
  creates an instance);
* ``SAPIEN_VULKAN_LIBRARY_PATH``: the unpacked Vulkan loader (SAPIEN dlopens it; the dynamic linker's own
  ``LD_LIBRARY_PATH`` is fixed at process start, so setting that variable here would not be enough);
* ``LD_LIBRARY_PATH`` in ``os.environ``: for SAPIEN's own check at import and for child processes.

Sourcing ``.lavapipe/env.sh`` before starting Python does the same from the shell. Without any driver the tasks
of this plugin still simulate (``render_backend="none"``: collision shapes only, identical physics), but cannot
render images.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

#: where ``scripts/setup_lavapipe.sh`` installs by default: ``<repo>/.lavapipe`` (this file is
#: ``<repo>/plugins/maniskill_tasks/vulkan.py``)
DEFAULT_LAVAPIPE_DIR = Path(__file__).resolve().parents[2] / ".lavapipe"


def lavapipe_dir() -> Path:
    """The lavapipe install directory: ``$MORE_LAVAPIPE_DIR`` or ``<repo>/.lavapipe``."""
    return Path(os.environ.get("MORE_LAVAPIPE_DIR", DEFAULT_LAVAPIPE_DIR))


def lavapipe_env_file() -> Path:
    return lavapipe_dir() / "env.json"


def lavapipe_installed() -> bool:
    f = lavapipe_env_file()
    if not f.is_file():
        return False
    try:
        env = json.loads(f.read_text())
    except (OSError, ValueError):
        return False
    return Path(env.get("icd", "")).is_file() and (Path(env.get("libdir", "")) / "libvulkan_lvp.so").is_file()


def vulkan_configured() -> bool:
    """Whether this process has been pointed at a Vulkan driver (an ICD manifest that exists)."""
    for var in ("VK_DRIVER_FILES", "VK_ICD_FILENAMES"):
        files = [p for p in os.environ.get(var, "").split(os.pathsep) if p]
        if files and all(Path(p).is_file() for p in files):
            return True
    return False


def activate_lavapipe() -> bool:
    """Point this process at the lavapipe unpacked by ``scripts/setup_lavapipe.sh``.

    Returns ``True`` when a Vulkan driver is configured afterwards (already before, or lavapipe now), ``False``
    when none is installed. Environment variables that are already set are left alone."""
    if vulkan_configured():
        return True
    if not lavapipe_installed():
        return False
    env = json.loads(lavapipe_env_file().read_text())
    libdir = str(env["libdir"])
    os.environ["VK_ICD_FILENAMES"] = env["icd"]
    os.environ["VK_DRIVER_FILES"] = env["icd"]
    loader = Path(libdir) / "libvulkan.so.1"
    if loader.exists():
        os.environ.setdefault("SAPIEN_VULKAN_LIBRARY_PATH", str(loader))
    paths = [p for p in os.environ.get("LD_LIBRARY_PATH", "").split(os.pathsep) if p]
    if libdir not in paths:
        os.environ["LD_LIBRARY_PATH"] = os.pathsep.join([libdir, *paths])
    return True


def lavapipe_active() -> bool:
    """Whether the configured Vulkan driver of this process is lavapipe (after :func:`activate_lavapipe`)."""
    if not activate_lavapipe():
        return False
    files = os.environ.get("VK_DRIVER_FILES") or os.environ.get("VK_ICD_FILENAMES", "")
    for f in files.split(os.pathsep):
        try:
            if "lvp" in Path(f).name or "libvulkan_lvp" in Path(f).read_text():
                return True
        except OSError:
            pass
    return False
