"""The cells of a sweep as Ray tasks: on a local Ray instance started here (``workers`` CPUs, loopback only) or on
an existing cluster (``address``). Each task runs one cell in a fresh worker process (``max_calls=1``: no state
carried from one cell to the next) with ``cpus_per_cell`` CPUs and as many torch threads. The driver writes each
cell's record as soon as it finishes, so an interrupted sweep keeps every finished cell. A cell that raises is
run again up to ``retries`` times (a worker that dies is restarted by Ray as often), unless the error is one of
`more`'s own checks (spec, plugin, zoo, record: it would fail again); then it is reported as failed and the
others go on."""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from ..records import load_record, write_record
from .cell import CellResult, run_cell
from .plan import Cell

RAY_MISSING = "more sweep runs its cells as Ray tasks; install Ray with: pip install 'more-framework[ray]'"


@dataclass
class Outcome:
    """What became of one cell: ``ok`` (record written now), ``skipped`` (its record was there), ``failed``
    (with the error; no record) or ``cancelled`` (the sweep was interrupted)."""

    cell: Cell
    status: str
    report: dict | None = None
    error: str | None = None
    wall_s: float | None = None
    attempts: int = 0
    record: Path | None = None
    log: str | None = None


def import_ray():
    try:
        import ray
    except ImportError:
        raise RuntimeError(RAY_MISSING) from None
    return ray


def start_ray(address: str | None, workers: int | None):
    """Connect to ``address``, or start a local Ray instance of ``workers`` CPUs on loopback; returns (ray, whether
    this call started it)."""
    ray = import_ray()
    if ray.is_initialized():
        return ray, False
    if address:
        ray.init(address=address, log_to_driver=False)
    else:
        ray.init(num_cpus=workers or os.cpu_count(), include_dashboard=False, log_to_driver=False,
                 _node_ip_address="127.0.0.1")
    return ray, True


def run_sweep(cells: list[Cell], *, address: str | None = None, workers: int | None = None, cpus_per_cell: int = 1,
              retries: int = 1, records: str | Path | None = None, overwrite_record: bool = False,
              log_dir: str | Path | None = None, say: Callable[[str], None] = print) -> list[Outcome]:
    """Run the cells (those not ``done``) and write each one's record as it finishes; one :class:`Outcome` per
    cell, in the cells' order. Ctrl-C cancels the running cells and returns what finished (records kept)."""
    outcomes = {c.name: Outcome(c, "skipped", report=_recorded(c, records)) for c in cells if c.done}
    for o in outcomes.values():
        say(f"{o.cell.name}: skipped, its record exists (--overwrite-record runs it again)")
    todo = [c for c in cells if not c.done]
    if todo:
        ray, started = start_ray(address, workers)
        try:
            outcomes.update(_run(ray, todo, cpus_per_cell, retries, records, overwrite_record, log_dir, say))
        finally:
            if started:
                ray.shutdown()
    return [outcomes[c.name] for c in cells]


def _recorded(c: Cell, records) -> dict | None:
    rec = load_record(c.name, records)
    return rec["report"] if rec else None


def _run(ray, todo: list[Cell], cpus: int, retries: int, records, overwrite_record: bool, log_dir, say) -> dict:
    # Ray does not re-execute a task itself (max_retries=0): its retry would reuse the attempt's arguments and find
    # the dead attempt's files in the output directory; a dead worker comes back here as a retryable failure and
    # runs again as a re-run (overwrite=true: the attempt's files are moved to superseded/)
    task = ray.remote(num_cpus=cpus, max_calls=1, max_retries=0)(run_cell)
    cwd = os.getcwd()
    logs = Path(log_dir).resolve() if log_dir else None
    pending, inflight, out, started = list(todo), {}, {}, {}

    def submit(c: Cell, attempt: int) -> None:
        log = str(logs / f"{c.name}.log") if logs else None
        inflight[task.remote(c, attempt, cwd, cpus, log)] = (c, attempt)
        started.setdefault(c.name, time.time())
        say(f"{c.name}: started" + (f" (attempt {attempt + 1})" if attempt else "") + (f", log {log}" if log else ""))

    try:
        while pending or inflight:
            for c in [c for c in pending if not _waits(c, inflight)]:
                pending.remove(c)
                submit(c, 0)
            ready, _ = ray.wait(list(inflight), num_returns=1)
            for ref in ready:
                c, attempt = inflight.pop(ref)
                res = _result(ray, ref, c, attempt)
                if res.error and res.retryable and attempt < retries:
                    say(f"{c.name}: failed ({res.error}); running it again")
                    c.rerun = c.kind != "train"  # its failed attempt's report is moved to superseded/
                    submit(c, attempt + 1)
                    continue
                out[c.name] = _finish(c, res, records, overwrite_record, time.time() - started[c.name], say)
    except KeyboardInterrupt:
        say("interrupted: cancelling the running cells; finished cells keep their records")
        for ref, (c, attempt) in inflight.items():
            ray.cancel(ref, force=True)
            out[c.name] = Outcome(c, "cancelled", attempts=attempt + 1)
        for c in pending:
            out[c.name] = Outcome(c, "cancelled")
    return out


def _waits(c: Cell, inflight: dict) -> bool:
    """A cell that would generate a missing dataset waits while another cell generating it runs."""
    if c.generates is None or c.generates.is_dir():
        return False
    return any(o.generates == c.generates for o, _ in inflight.values())


def _result(ray, ref, c: Cell, attempt: int) -> CellResult:
    try:
        return ray.get(ref)
    except Exception as e:  # the worker died, or the task could not run: retried by the caller as a re-run
        return CellResult(c.name, None, f"{type(e).__name__}: {str(e).splitlines()[0] if str(e) else ''}", 0.0,
                          attempt)


def _finish(c: Cell, res: CellResult, records, overwrite: bool, wall: float, say) -> Outcome:
    if res.error:
        say(f"{c.name}: FAILED after {res.attempt + 1} attempt(s): {res.error}")
        return Outcome(c, "failed", error=res.error, wall_s=wall, attempts=res.attempt + 1, log=res.log)
    try:
        path = write_record(res.report, c.kind, c.name, records, overwrite=overwrite, command=c.command)
    except (OSError, ValueError) as e:
        say(f"{c.name}: finished, but its record could not be written: {e}")
        return Outcome(c, "failed", res.report, f"record not written: {e}", wall, res.attempt + 1, log=res.log)
    say(f"{c.name}: done in {res.wall_s:.0f} s, record {path}")
    return Outcome(c, "ok", res.report, None, wall, res.attempt + 1, path, res.log)
