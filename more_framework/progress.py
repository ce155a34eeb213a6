"""Progress shared by training, editing and evaluation.

On a terminal, a rich progress bar. Elsewhere (a log file, a pipe, a batch job), plain progress lines instead,
written at most once every ``MORE_PROGRESS_INTERVAL`` seconds (default 30) per bar, with a last line when such a
bar finishes, so that a long run shows it is alive without flooding the log; a bar that finishes before the
first interval writes nothing. ``MORE_PROGRESS=0`` turns progress off, ``MORE_PROGRESS=1`` forces the bar.
"""

from __future__ import annotations

import os
import sys
import time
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


#: seconds between two progress lines of one bar when not on a terminal
DEFAULT_LINE_INTERVAL_S = 30.0


def _fmt_s(s: float) -> str:
    s = int(round(s))
    return f"{s // 3600}:{s // 60 % 60:02d}:{s % 60:02d}" if s >= 3600 else f"{s // 60}:{s % 60:02d}"


class _LineBar:
    """A progress bar as plain lines on the console (stderr), at most one every ``interval`` seconds."""

    def __init__(self, total: float, description: str, interval: float):
        self.total, self.description, self.interval = total, description, interval
        self.completed = self._base = 0.0  # the rate counts from _base (a resumed training starts beyond 0)
        self.t0 = self._last = time.monotonic()
        self.printed = 0

    def _line(self, now: float) -> None:
        elapsed = now - self.t0
        done = f"{self.completed:g}/{self.total:g}"
        if self.total:
            done += f" ({100 * self.completed / self.total:.0f}%)"
        left = ""
        if self._base < self.completed < self.total:
            left = f", ~{_fmt_s(elapsed * (self.total - self.completed) / (self.completed - self._base))} left"
        console.print(f"{self.description}: {done}, {_fmt_s(elapsed)} elapsed{left}", markup=False,
                      highlight=False)
        self._last, self.printed, self._shown = now, self.printed + 1, (self.completed, self.description)

    def advance(self, n: float = 1) -> None:
        self.completed += n
        now = time.monotonic()
        if n and now - self._last >= self.interval:
            self._line(now)

    def update(self, **fields) -> None:
        if fields.get("description") is not None:
            self.description = fields["description"]
        if fields.get("total") is not None:
            self.total = fields["total"]
        if fields.get("completed") is not None:  # a jump (resuming): not progress made in this run
            self.completed = self._base = fields["completed"]

    def finish(self) -> None:
        # a bar that wrote nothing while it ran stays silent, and a last line that would repeat the one before
        if self.printed and self._shown != (self.completed, self.description):
            self._line(time.monotonic())


def progress_mode() -> str:
    """``"bar"`` (a terminal, or ``MORE_PROGRESS=1``), ``"lines"`` (not a terminal) or ``"off"``
    (``MORE_PROGRESS=0``)."""
    env = os.environ.get("MORE_PROGRESS")
    if env == "0":
        return "off"
    return "bar" if env == "1" or sys.stderr.isatty() else "lines"


def progress_enabled() -> bool:
    """Whether a rich progress bar is shown (a terminal, or ``MORE_PROGRESS=1``)."""
    return progress_mode() == "bar"


def line_interval() -> float:
    """``MORE_PROGRESS_INTERVAL`` (seconds between progress lines), default :data:`DEFAULT_LINE_INTERVAL_S`."""
    try:
        return max(0.0, float(os.environ.get("MORE_PROGRESS_INTERVAL", DEFAULT_LINE_INTERVAL_S)))
    except ValueError:
        return DEFAULT_LINE_INTERVAL_S


@contextmanager
def progress_bar(total: int, description: str):
    mode = progress_mode()
    if mode == "off":
        yield _Bar(None, None)
        return
    if mode == "lines":
        bar = _LineBar(total, description, line_interval())
        yield bar
        bar.finish()
        return
    progress = Progress(TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(),
                        TimeElapsedColumn(), TimeRemainingColumn(), console=console, transient=False)
    with progress:
        tid = progress.add_task(description, total=total)
        yield _Bar(progress, tid)
