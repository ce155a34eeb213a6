"""Rich progress bars shared by training, editing and evaluation (quiet when not attached to a terminal)."""

from __future__ import annotations

import os
import sys
from contextlib import contextmanager

from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

console = Console(stderr=True, width=None if sys.stderr.isatty() else 120)


class _Bar:
    def __init__(self, progress: Progress | None, task_id):
        self._p, self._id = progress, task_id

    def advance(self, n: float = 1) -> None:
        if self._p is not None:
            self._p.advance(self._id, n)

    def update(self, **fields) -> None:
        if self._p is not None:
            desc = fields.pop("description", None)
            if desc is not None:
                self._p.update(self._id, description=desc)
            if fields:
                self._p.update(self._id, **fields)


def progress_enabled() -> bool:
    if os.environ.get("MORE_PROGRESS") == "0":
        return False
    return os.environ.get("MORE_PROGRESS") == "1" or sys.stderr.isatty()


@contextmanager
def progress_bar(total: int, description: str):
    if not progress_enabled():
        yield _Bar(None, None)
        return
    progress = Progress(TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(),
                        TimeElapsedColumn(), TimeRemainingColumn(), console=console, transient=False)
    with progress:
        tid = progress.add_task(description, total=total)
        yield _Bar(progress, tid)
