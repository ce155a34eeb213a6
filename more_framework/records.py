"""Run records: the small, committed JSON files that every published number is generated from.

A record is the run's own report (``report.json`` of ``more apply``, ``compare.json`` of ``more compare``, the
training report of ``more train``, the candidates and choice of ``more tune``, an evaluation of ``more zoo
evaluate``) with the bulky parts left out (artifact paths), wrapped with the command that made it. The report
already carries the code fingerprint taken when the run started (commit, clean/dirty flag, one digest per source
file, the plugin packages that took part), the full resolved spec, the environment and the zoo digests of what it
loaded, so the record is enough to check a number against the code that produced it. ``scripts/results_table.py``
builds every results table from these files.

Records live in ``results/records/<name>.json`` of the checkout. Writing one never replaces an existing record
unless asked to (``overwrite=True``); the file is written to a temporary sibling and renamed into place.
"""

from __future__ import annotations

import json
import os
import re
import shlex
import sys
import time
from pathlib import Path

from .atomic import write_text_atomic

FORMAT = "more-record/1"
KINDS = ("apply", "compare", "train", "zoo_evaluate", "benchmark", "labeler_agreement", "tune", "offline",
         "edit_path", "wide_failures")
_NAME = re.compile(r"^[A-Za-z0-9_.\-]+$")
#: keys of a report that point into the run's output directory (pictures, recordings): not part of a record
_DROP = ("artifacts", "paths")


class RecordError(ValueError):
    """A record name, kind or file that cannot be used; the message says why."""


def records_dir(root: str | Path | None = None) -> Path:
    if root is not None:
        return Path(root)
    from .zoo.provenance import repo_root

    return repo_root() / "results" / "records"


def record_path(name: str, root: str | Path | None = None) -> Path:
    if not _NAME.match(name) or ".." in name:
        raise RecordError(f"bad record name {name!r}: letters, digits, '_', '.', '-' only")
    return records_dir(root) / f"{name}.json"


def check_writable(name: str, root: str | Path | None = None, overwrite: bool = False) -> Path:
    """Called before a run starts: the record's path, refused if a record of that name exists (unless
    ``overwrite``) or its folder cannot be written."""
    path = record_path(name, root)
    if path.exists() and not overwrite:
        raise RecordError(f"record {name!r} exists ({path}); choose another name or pass --overwrite-record")
    d = path.parent
    probe = d
    while not probe.exists():
        probe = probe.parent
    if not os.access(probe, os.W_OK):
        raise RecordError(f"cannot write records to {d}")
    return path


def compact(report: dict) -> dict:
    """The report without what only makes sense beside the run's output directory."""
    return {k: v for k, v in report.items() if k not in _DROP}


def modules_used() -> list[str]:
    """The source files (relative to the checkout) of every framework and built-in plugin module this process has
    imported: what a run's numbers can depend on. Called when the run's record is written, after all its work."""
    from .zoo.provenance import repo_root

    root = repo_root()
    packages = {}  # package -> (its folder in the checkout, the folder it was imported from)
    for name, folder in (("more_framework", "more_framework"), ("more_plugins", "plugins")):
        pkg = sys.modules.get(name)
        where = getattr(pkg, "__path__", None)
        if where:
            packages[name] = (folder, Path(list(where)[0]).resolve())
    out = set()
    for name, mod in list(sys.modules.items()):
        f = getattr(mod, "__file__", None)
        top = name.partition(".")[0]
        if not f or not f.endswith(".py") or top not in packages:
            continue
        folder, imported_from = packages[top]
        # by the package's own folder, so that a run from another checkout (a worktree whose editable install
        # points elsewhere) still names the files as this checkout's layout has them
        try:
            out.add(str(Path(folder) / Path(f).resolve().relative_to(imported_from)))
        except ValueError:
            try:
                out.add(str(Path(f).resolve().relative_to(root)))
            except ValueError:
                continue
    return sorted(out)


def make_record(report: dict, kind: str, name: str, command: str | None = None) -> dict:
    """The record of ``report``; ``command`` is the command that made it (default: this process's own, as typed;
    `more sweep` gives each cell's equivalent serial command)."""
    if kind not in KINDS:
        raise RecordError(f"unknown record kind {kind!r}; kinds: {', '.join(KINDS)}")
    rep = compact(report)
    rep.setdefault("modules_used", modules_used())
    # shell-quoted, so that a reader splits it into the words it was given (older records joined them with spaces)
    return {"format": FORMAT, "name": name, "kind": kind, "command": command or shlex.join(_command()),
            "recorded": time.strftime("%Y-%m-%dT%H:%M:%S%z"), "report": rep}


def _command() -> list[str]:
    argv = list(sys.argv)
    if argv and is_more_program(argv[0]):
        argv[0] = "more"
    return argv


def is_more_program(word: str) -> bool:
    """Whether a command's first word runs the `more` command line: the entry point, or ``python -m
    more_framework.cli`` (whose ``sys.argv[0]`` is the path of ``more_framework/cli.py``)."""
    return word == "more" or word.endswith("/more") or word.replace("\\", "/").endswith("more_framework/cli.py")


def dump_record(rec: dict) -> str:
    """A record's text: compact JSON on one line (the committed records stay small; ``python -m json.tool`` or
    ``jq`` shows one indented)."""
    return json.dumps(rec, separators=(",", ":"), default=float, sort_keys=False) + "\n"


def write_record(report: dict, kind: str, name: str, root: str | Path | None = None,
                 overwrite: bool = False, command: str | None = None) -> Path:
    """Write ``results/records/<name>.json`` atomically; never replaces a record unless ``overwrite``."""
    path = check_writable(name, root, overwrite)
    path.parent.mkdir(parents=True, exist_ok=True)
    text = dump_record(make_record(report, kind, name, command))
    # linked into place unless overwrite: a record that appeared meanwhile is never replaced silently
    write_text_atomic(path, text, replace=overwrite)
    return path


def load_record(name: str, root: str | Path | None = None) -> dict | None:
    """The record ``name`` (None if there is none); a file that is not a record is an error."""
    path = record_path(name, root)
    if not path.exists():
        return None
    try:
        rec = json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise RecordError(f"{path} is not valid JSON: {e}") from None
    if rec.get("format") != FORMAT or "report" not in rec:
        raise RecordError(f"{path} is not a {FORMAT} record")
    return rec
