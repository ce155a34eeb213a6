"""One sweep cell, run in this process through exactly the code path of its serial command: the spec loaded with
the cell's overrides, then ``run_spec`` (`more apply`), ``compare_methods`` (`more compare`), ``run_training``
(`more train`), ``run_tune`` (`more tune`) or ``evaluate_entry`` (`more zoo evaluate`). Returns the report the
serial command would record, with the modules this process used."""

from __future__ import annotations

import contextlib
import os
import time
from dataclasses import dataclass
from pathlib import Path

from .plan import Cell, load_cell_spec, run_overrides


@dataclass
class CellResult:
    name: str
    report: dict | None  # the report the serial command records (None: the cell failed)
    error: str | None
    wall_s: float
    attempt: int
    log: str | None = None
    #: a failure worth another attempt (not a spec, plugin, zoo or record error, which would fail again)
    retryable: bool = True


def run_cell_here(cell: Cell) -> dict:
    """The cell's report (what ``--record`` of its serial command writes), run in this process."""
    from ..records import modules_used

    if cell.kind == "apply":
        from ..engine import run_spec

        report = run_spec(load_cell_spec(cell, run_overrides(cell)), source=cell.spec).report.to_dict()
    elif cell.kind == "compare":
        from ..compare import DEFAULT_METHODS, compare_methods, parse_method_options

        methods = cell.methods or DEFAULT_METHODS.split(",")
        report = compare_methods(load_cell_spec(cell, run_overrides(cell)), [m.strip() for m in methods],
                                 source=cell.spec, method_options=parse_method_options(cell.options),
                                 publish=cell.publish).to_dict()
    elif cell.kind == "zoo_evaluate":
        from ..eval.zoo_evaluate import evaluate_entry
        from ..zoo.store import default_store

        report = evaluate_entry(default_store(), cell.ref, split=cell.split or "eval")
    elif cell.kind == "tune":
        from ..resolve import find_path
        from ..tune.run import parse_grid, run_tune

        report = run_tune(find_path(cell.spec), list(cell.overrides), parse_grid(cell.candidates),
                          seeds=cell.seeds or None, score=cell.score or "windows")
    else:
        from ..training.run import run_training

        report = run_training(load_cell_spec(cell), source=cell.spec)
    # the modules of the process that computed the numbers (not the sweep driver's)
    report.setdefault("modules_used", modules_used())
    return report


def run_cell(cell: Cell, attempt: int = 0, cwd: str | None = None, threads: int | None = None,
             log: str | None = None) -> CellResult:
    """Run a cell as a worker does: from ``cwd`` (the sweep's working directory, where relative paths start),
    with ``threads`` torch threads, its output appended to ``log``; an exception becomes the result's error."""
    import torch

    if cwd and Path(cwd).is_dir():
        os.chdir(cwd)
    if threads:
        torch.set_num_threads(threads)
    t0 = time.time()
    with _output_to(log):
        try:
            report = run_cell_here(cell)
        except Exception as e:  # reported in the sweep's table; the other cells go on
            import traceback

            traceback.print_exc()
            return CellResult(cell.name, None, f"{type(e).__name__}: {e}", time.time() - t0, attempt, log,
                              retryable=not isinstance(e, _user_errors()))
    return CellResult(cell.name, report, None, time.time() - t0, attempt, log)


def _user_errors() -> tuple:
    """The errors of `more`'s own checks (as the CLI shows them): the same input fails the same way again."""
    from ..plugin_api.manager import PluginError
    from ..records import RecordError
    from ..spec.loader import SpecError
    from ..zoo.store import ZooError

    return (SpecError, PluginError, ZooError, RecordError)


@contextlib.contextmanager
def _output_to(log: str | None):
    """stdout and stderr (the rich console writes to stderr) appended to ``log`` while the cell runs."""
    if not log:
        yield
        return
    Path(log).parent.mkdir(parents=True, exist_ok=True)
    with open(log, "a", buffering=1) as f, contextlib.redirect_stdout(f), contextlib.redirect_stderr(f):
        print(f"=== {time.strftime('%Y-%m-%dT%H:%M:%S%z')} pid {os.getpid()}", flush=True)
        yield
