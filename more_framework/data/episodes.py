"""Episodes (trajectories) and their on-disk dataset format.

A dataset is a directory with ``episodes.safetensors`` (every array of every episode, concatenated along time,
plus ``episode_ends``) and ``meta.json`` (task, modes, per-episode annotation, success flag, generator and
free-form metadata). No pickle anywhere.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from safetensors.numpy import load_file, save_file

from ..atomic import atomic_directory


@dataclass
class Episode:
    """One trajectory: observations and actions of equal length ``T``, the privileged simulator states used by
    geometry labelers, whether the task was completed, and an optional mode annotation."""

    observations: dict[str, np.ndarray]
    actions: np.ndarray
    states: np.ndarray
    success: bool
    annotation: str | None = None
    meta: dict = field(default_factory=dict)

    def __post_init__(self):
        T = len(self.actions)
        for k, v in self.observations.items():
            if len(v) != T:
                raise ValueError(f"observation {k!r} has {len(v)} steps, actions have {T}")
        if len(self.states) != T:
            raise ValueError(f"states have {len(self.states)} steps, actions have {T}")

    def __len__(self) -> int:
        return len(self.actions)


def save_episodes(episodes: list[Episode], path: str | Path, *, task: str, modes: list[str],
                  info: dict | None = None) -> Path:
    """Write a dataset directory atomically (a temporary directory renamed into place)."""
    path = Path(path)
    if not episodes:
        raise ValueError("cannot save an empty dataset")
    keys = sorted(episodes[0].observations)
    arrays = {
        "actions": np.concatenate([e.actions for e in episodes]).astype(np.float32),
        "states": np.concatenate([e.states for e in episodes]).astype(np.float64),
        "episode_ends": np.cumsum([len(e) for e in episodes]).astype(np.int64),
    }
    for k in keys:
        arrays[f"obs.{k}"] = np.ascontiguousarray(np.concatenate([e.observations[k] for e in episodes]))
    meta = {
        "format": "more-episodes/1",
        "task": task,
        "modes": list(modes),
        "observation_keys": keys,
        "episodes": [
            {"success": bool(e.success), "annotation": e.annotation, "length": len(e), "meta": e.meta}
            for e in episodes
        ],
        "info": info or {},
    }
    with atomic_directory(path) as tmp:
        save_file(arrays, str(tmp / "episodes.safetensors"))
        (tmp / "meta.json").write_text(json.dumps(meta, indent=1))
    return path


def load_episodes(path: str | Path) -> tuple[list[Episode], dict]:
    """Read a dataset directory written by :func:`save_episodes`; returns ``(episodes, meta)``."""
    path = Path(path)
    if not (path / "meta.json").exists():
        raise FileNotFoundError(f"{path} is not a dataset directory (no meta.json)")
    meta = json.loads((path / "meta.json").read_text())
    arrays = load_file(str(path / "episodes.safetensors"))
    ends = arrays["episode_ends"]
    starts = np.concatenate([[0], ends[:-1]])
    eps = []
    for i, (s, e) in enumerate(zip(starts, ends)):
        m = meta["episodes"][i]
        eps.append(Episode(
            observations={k: arrays[f"obs.{k}"][s:e] for k in meta["observation_keys"]},
            actions=arrays["actions"][s:e],
            states=arrays["states"][s:e],
            success=m["success"],
            annotation=m.get("annotation"),
            meta=m.get("meta", {}),
        ))
    return eps, meta
