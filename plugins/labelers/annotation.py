"""The ``annotation`` labeler: modes recorded by people (or the data collector), not computed.

Labels come from the annotation stored with each episode in the dataset, or from a file mapping episodes to
modes: CSV with columns ``episode,mode`` or JSON ``{"0": "left", ...}`` / ``[{"episode": 0, "mode": "left"}]``.
Episodes are matched by their index in the dataset. A mode not in the task's modes is an error; an empty
mode, ``none`` or a missing episode leaves it unlabeled.
"""

from __future__ import annotations

import csv
import json
from collections.abc import Sequence
from pathlib import Path

from more_framework.plugin_api import Episode, Labeler, Task

_UNLABELED = {"", "none", "null", "unlabeled"}


def read_label_file(path: str | Path) -> dict[int, str | None]:
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"annotation file {path} does not exist")
    if path.suffix.lower() == ".json":
        data = json.loads(path.read_text())
        items = data.items() if isinstance(data, dict) else ((d["episode"], d["mode"]) for d in data)
    elif path.suffix.lower() == ".csv":
        with path.open(newline="") as f:
            reader = csv.DictReader(f)
            if not reader.fieldnames or not {"episode", "mode"} <= set(reader.fieldnames):
                raise ValueError(f"{path}: a CSV annotation file needs the columns 'episode' and 'mode', "
                                 f"found {reader.fieldnames}")
            items = [(r["episode"], r["mode"]) for r in reader]
    else:
        raise ValueError(f"{path}: annotation files are .csv or .json, not {path.suffix!r}")
    out = {}
    for ep, mode in items:
        m = None if mode is None or str(mode).strip().lower() in _UNLABELED else str(mode).strip()
        out[int(ep)] = m
    return out


class AnnotationLabeler(Labeler):
    """Labels stored with the dataset, or a CSV/JSON file mapping episode index to mode."""

    name = "annotation"

    def __init__(self, file: str | None = None):
        self.file = file

    def label(self, episodes: Sequence[Episode], task: Task) -> list[str | None]:
        if self.file:
            table = read_label_file(self.file)
            labels = [table.get(i) for i in range(len(episodes))]
        else:
            labels = [e.annotation for e in episodes]
        for i, m in enumerate(labels):
            if m is not None and m not in task.modes:
                raise ValueError(f"episode {i} is annotated {m!r}, which is not a mode of {task.name!r} "
                                 f"({list(task.modes)})")
        return labels
