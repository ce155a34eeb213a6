"""A sweep file expanded into named cells, each with its equivalent serial command, and checked before any work:
every spec loads and validates with its overrides, record names are unique and can be written, no two cells
share an output directory (or a training state directory)."""

from __future__ import annotations

import shlex
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..records import RecordError, check_writable, is_more_program, load_record, record_path
from ..spec.loader import SpecError, load_yaml_model
from ..zoo.store import ZooError, default_store
from .schema import PLACEHOLDER, SweepCell, SweepFile


@dataclass
class Cell:
    """One run of a sweep: the serial command's arguments, and what the checks found out about it."""

    name: str  # the record name
    kind: str  # apply | compare | train | tune | zoo_evaluate
    spec: str | None  # the spec path as written in the sweep file (None: zoo_evaluate)
    overrides: list[str]
    methods: list[str] | None = None
    options: list[str] = field(default_factory=list)
    publish: bool = False
    #: tune only: the --grid values, --score and --seed
    candidates: list[str] = field(default_factory=list)
    score: str | None = None
    seeds: list[int] = field(default_factory=list)
    #: zoo_evaluate only: the entry and the split
    ref: str | None = None
    split: str | None = None
    #: set by :func:`check_cells`: the directories the run writes, and the dataset it generates if missing
    outputs: list[Path] = field(default_factory=list)
    generates: Path | None = None
    #: the record exists and was made by this cell's command: nothing to run
    done: bool = False
    #: run with overwrite=true (apply, compare): its output directory holds an unfinished or failed attempt of it,
    #: or the sweep was given --overwrite; the earlier files are moved to output_dir/superseded/, nothing deleted
    rerun: bool = False

    @property
    def command(self) -> str:
        """The serial command that does what this cell does (``more apply SPEC OVERRIDES --record NAME``)."""
        if self.kind == "zoo_evaluate":
            words = ["more", "zoo", "evaluate", self.ref] + (["--split", self.split] if self.split else [])
            return shlex.join([*words, "--record", self.name])
        words = ["more", self.kind, self.spec, *self.overrides]
        if self.kind == "compare":
            words += ["--methods", ",".join(self.methods)] if self.methods else []
            for o in self.options:
                words += ["-o", o]
            words += ["--publish"] if self.publish else []
        if self.kind == "tune":
            for g in self.candidates:
                words += ["--grid", g]
            words += ["--score", self.score] if self.score else []
            for s in self.seeds:
                words += ["--seed", str(s)]
        return shlex.join([*words, "--record", self.name])

    def to_dict(self) -> dict:
        return {"name": self.name, "kind": self.kind, "spec": self.spec, "overrides": list(self.overrides),
                "methods": self.methods, "options": list(self.options), "publish": self.publish,
                "candidates": list(self.candidates), "score": self.score, "seeds": list(self.seeds),
                "ref": self.ref, "split": self.split}


def format_value(v: Any) -> str:
    """A YAML value as an override's right-hand side (``[0,1,2]``, ``{size: 2}``, ``true``)."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if v is None:
        return "null"
    if isinstance(v, (list, tuple)):
        return "[" + ",".join(format_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{k}: {format_value(x)}" for k, x in v.items()) + "}"
    return str(v)


def name_value(v: Any) -> str:
    """A grid value as a part of a record name: lists flattened and joined with '-' (``[[left]]`` -> ``left``)."""
    if isinstance(v, (list, tuple)):
        return "-".join(name_value(x) for x in v)
    if isinstance(v, dict):
        return "-".join(f"{k}{name_value(x)}" for k, x in v.items())
    return format_value(v)


def _fill(template: str, point: dict[str, Any]) -> str:
    return PLACEHOLDER.sub(lambda m: name_value(point[m.group(1)]) if m.group(1) in point else m.group(0), template)


def expand(sweep: SweepFile) -> list[Cell]:
    """One :class:`Cell` per cell and grid point, in the file's order. Overrides: ``name=RECORD`` first (unless
    the cell sets ``name``, or is a tune, which writes no output directory), then the cell's own, then the grid
    point's ``FIELD=VALUE``."""
    cells = []
    for c in sweep.cells:
        for point in c.grid_points():
            cells.append(_cell(c, point))
    return cells


def _cell(c: SweepCell, point: dict[str, Any]) -> Cell:
    name = _fill(c.record, point)
    own = [_fill(o, point) for o in c.overrides]
    keys = {o.partition("=")[0].strip() for o in own} | set(point)
    named = "name" in keys or c.kind in ("tune", "zoo_evaluate")
    overrides = ([] if named else [f"name={name}"]) + own + [f"{k}={format_value(v)}" for k, v in point.items()]
    return Cell(name, c.kind, c.spec, overrides, c.methods, list(c.options), c.publish,
                [_fill(g, point) for g in c.candidates], c.score, list(c.seeds), c.ref, c.split)


def load_sweep(path: str | Path) -> list[Cell]:
    """The sweep file's cells (SpecError naming the field, the value and what is allowed)."""
    return expand(load_yaml_model(path, SweepFile))


def select(cells: list[Cell], only: list[str] | None) -> list[Cell]:
    """The cells named in ``only`` (all without it); an unknown name is an error that lists the cells."""
    if not only:
        return cells
    names = {c.name for c in cells}
    unknown = [n for n in only if n not in names]
    if unknown:
        raise ValueError(f"--only {unknown[0]!r}: no such cell; cells: {', '.join(c.name for c in cells)}")
    return [c for c in cells if c.name in only]


def load_cell_spec(cell: Cell, overrides: list[str] | None = None):
    """The cell's spec as its serial command loads it (with ``overrides`` added after the cell's own)."""
    from ..resolve import find_path

    path = find_path(cell.spec)
    extra = list(overrides or [])
    if cell.kind == "train":
        from ..spec.train_schema import TrainSpec

        return load_yaml_model(path, TrainSpec, cell.overrides + extra)
    from ..spec.loader import load_spec

    return load_spec(path, cell.overrides + extra)


def check_cells(cells: list[Cell], records: str | Path | None = None, overwrite: bool = False,
                overwrite_outputs: bool = False) -> list[str]:
    """Before any work, as the serial commands check before theirs: every problem of every cell, one line each
    (empty: the sweep can start). Marks the cells whose record this cell's command already wrote as ``done``
    (skipped unless ``overwrite``); a record of that name made by another command is refused.
    ``overwrite_outputs``: run every apply/compare cell with overwrite=true (`more apply --overwrite`)."""
    problems: list[str] = []
    seen: set[str] = set()
    owners: dict[Path, str] = {}
    for c in cells:
        if c.name in seen:
            problems.append(f"{c.name}: the record name is used by two cells")
            continue
        seen.add(c.name)
        try:
            _check_record(c, records, overwrite)
            c.rerun = c.rerun or (overwrite_outputs and c.kind != "train")
            _check_spec(c)
        except (SpecError, RecordError, ZooError, ValueError, FileNotFoundError) as e:
            problems.append(f"{c.name}: {e}")
            continue
        for out in c.outputs:
            if out in owners:
                problems.append(f"{c.name}: writes {out}, as cell {owners[out]} does; give one another name=... or "
                                "output_dir=...")
            owners.setdefault(out, c.name)
    return problems


def _check_record(c: Cell, records, overwrite: bool) -> None:
    record_path(c.name, records)  # a bad name
    rec = None if overwrite else load_record(c.name, records)
    if rec is not None:
        if not same_command(rec.get("command") or "", c.command, _same_entry(c, rec)):
            raise RecordError(f"record {c.name!r} exists ({record_path(c.name, records)}) and was made by "
                              f"another command ({rec.get('command')!r}); choose another record name or pass "
                              "--overwrite-record")
        c.done = True
        return
    check_writable(c.name, records, overwrite=overwrite)


def _same_entry(c: Cell, rec: dict) -> bool:
    """A zoo_evaluate cell's record evaluated the entry the cell names, byte for byte (its digest), whichever zoo
    folder the record's command gave."""
    if c.kind != "zoo_evaluate":
        return False
    try:
        return rec["report"].get("entry_digest") == default_store().resolve(c.ref).digest
    except (ZooError, KeyError, AttributeError):
        return False


#: flags of a recorded command that do not change what it computes
_NOT_WORK = ("--overwrite-record", "--overwrite")


def same_command(recorded: str, command: str, ignore_zoo: bool = False) -> bool:
    """Whether a record's command is this command: the same command and spec, and the same other words in any
    order (as the shell splits them, whatever the quoting: a record written from the shell joins its words with
    spaces), less the overwrite flags and ``name=`` (which names the output folder only, as the results tables'
    spec check treats it); with ``ignore_zoo``, less ``--zoo PATH`` (the caller has checked that the record
    evaluated the very entry the cell names: PATH is another checkout's absolute path)."""
    def words(s: str) -> tuple:
        try:
            w = shlex.split(s)
        except ValueError:
            w = s.split()
        if w and is_more_program(w[0]):  # the entry point, or `python -m more_framework.cli` (older records)
            w[0] = "more"
        w = shlex.split(" ".join(x for x in w if x not in _NOT_WORK))
        if ignore_zoo and "--zoo" in w[:-1]:
            i = w.index("--zoo")
            w = w[:i] + w[i + 2:]
        return tuple(w[:3]), sorted(x for x in w[3:] if not x.startswith("name="))

    return words(recorded) == words(command)


def _check_spec(c: Cell) -> None:
    from ..resolve import find_path, output_path

    if c.kind == "zoo_evaluate":  # as `more zoo evaluate` checks it: the entry verifies, the evaluation is new
        check_zoo_evaluation(c)
        return
    spec = load_cell_spec(c)
    if c.kind == "train":
        c.outputs = [(find_path(".") / d.format(name=spec.name)).resolve() for d in (spec.output_dir,
                                                                                    spec.state_dir)]
        return
    from ..compare import DEFAULT_METHODS, create_methods, parse_method_options
    from ..resolve import check_outputs

    if c.kind == "compare":
        create_methods(spec, c.methods or DEFAULT_METHODS.split(","), c.spec, parse_method_options(c.options))
    if c.kind == "tune":  # writes nothing but its record; its candidates are checked as `more tune` checks them
        from ..tune.run import candidate_specs, parse_grid

        candidate_specs(find_path(c.spec), c.overrides, parse_grid(c.candidates, f"{c.name}: candidates"))
        return
    out = output_path(spec).resolve()
    c.outputs = [out]
    if not c.done:
        c.rerun = c.rerun or unfinished_attempt(out)
        check_outputs(load_cell_spec(c, run_overrides(c)) if c.rerun else spec, c.spec)
    data = spec.data
    if data.source == "demos" and data.generate is not None and not find_path(data.dataset).is_dir():
        c.generates = find_path(data.dataset).resolve()


def check_zoo_evaluation(c: Cell) -> None:
    """The cell's entry resolves and verifies, and has no evaluation of this id yet (one is never replaced)."""
    from ..eval.zoo_evaluate import check_new_evaluation

    if not c.done:
        check_new_evaluation(default_store(), c.ref, split=c.split or "eval")
    else:
        default_store().resolve(c.ref, verify=True)


def run_overrides(c: Cell) -> list[str]:
    """What a cell runs with beyond its own overrides: overwrite=true when it is a re-run (:attr:`Cell.rerun`)."""
    return ["overwrite=true"] if c.rerun and c.kind in ("apply", "compare") else []


def unfinished_attempt(out: Path) -> bool:
    """``out`` holds a run that did not finish: its resolved spec without a report, or a report of a failure."""
    import json

    if not (out / "spec.resolved.json").exists():
        return False
    try:
        return bool(json.loads((out / "report.json").read_text()).get("failed")) if (out / "report.json").exists() \
            else True
    except (OSError, ValueError):
        return False


def _default_methods() -> list[str]:
    """`more compare`'s default --methods."""
    return ["more", "cpl", "dynaguide"]
