"""What the diagnostic scripts (edit_path.py, push_t_wide_failures.py) share: a MoRE spec with wider starts, checked,
resolved and fingerprinted before any work; their command line; and their record, refused before any work when it
exists."""

from __future__ import annotations

import argparse
import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from more_framework.records import KINDS, check_writable, modules_used, write_record  # noqa: E402
from more_framework.resolve import resolve_spec  # noqa: E402
from more_framework.spec.loader import load_spec, spec_to_dict  # noqa: E402
from more_framework.zoo.provenance import code_fingerprint, environment_info  # noqa: E402


@dataclass
class Diagnostic:
    """The checked spec, its resolved plugins and the code fingerprint taken before any work."""

    spec_path: str
    overrides: list[str]
    spec: object
    resolved: object
    code: dict
    started: str = field(default_factory=lambda: time.strftime("%Y-%m-%dT%H:%M:%S%z"))
    t0: float = field(default_factory=time.time)

    def provenance(self) -> dict:
        """The record's common part: spec, code, environment, timing and the modules the run used."""
        return {"spec_path": self.spec_path, "overrides": self.overrides, "spec": spec_to_dict(self.spec),
                "code": self.code, "environment": environment_info(), "started": self.started,
                "wall_s": time.time() - self.t0, "modules_used": modules_used()}


def prepare(spec_path: str, overrides: list[str], what: str, task: str | None = None) -> Diagnostic:
    """Load and check the spec (MoRE, ``eval.robustness`` set, ``task`` where given; a SystemExit naming ``what``
    otherwise), apply ``runtime.threads`` as `more apply` does, resolve it and fingerprint the code."""
    spec = load_spec(ROOT / spec_path if not Path(spec_path).is_absolute() else spec_path, overrides)
    if spec.method.name != "more":
        raise SystemExit(f"{spec_path}: {what} follows MoRE's edit; method.name is {spec.method.name!r}")
    if task is not None and spec.task.name != task:
        raise SystemExit(f"{spec_path}: {what} is for the {task} task; task.name is {spec.task.name!r}")
    if spec.eval.robustness is None:
        raise SystemExit(f"{spec_path}: the spec has no eval.robustness (the wider starts this diagnostic is for)")
    if spec.runtime.threads is not None:  # as `more apply` runs with it
        import torch

        torch.set_num_threads(spec.runtime.threads)
    r = resolve_spec(spec)
    code = code_fingerprint([r.task, r.backbone, r.extractor, r.labeler, r.method])  # before any work
    return Diagnostic(spec_path, list(overrides), spec, r, code)


def parser(description: str) -> argparse.ArgumentParser:
    """The diagnostic scripts' command line: the spec, its overrides, the record and the training seed."""
    ap = argparse.ArgumentParser(description=description)
    ap.add_argument("spec")
    ap.add_argument("overrides", nargs="*", help="spec overrides (field=value), as `more apply` takes them")
    ap.add_argument("--record", required=True, help="record name (results/records/NAME.json)")
    ap.add_argument("--seed", type=int, default=0, help="the training seed")
    ap.add_argument("--overwrite-record", action="store_true")
    ap.add_argument("--records", default=None, help="the records folder (default results/records)")
    return ap


def check_record(kind: str, a: argparse.Namespace) -> None:
    """Before any work: the record may be written (it does not exist, or --overwrite-record) and its kind is known."""
    os.environ.setdefault("MORE_PROGRESS", "0")
    check_writable(a.record, root=a.records, overwrite=a.overwrite_record)
    if kind not in KINDS:
        raise SystemExit(f"record kind {kind!r} unknown to more_framework.records (kinds: {', '.join(KINDS)})")


def write(kind: str, rec: dict, a: argparse.Namespace) -> Path:
    path = write_record(rec, kind, a.record, root=a.records, overwrite=a.overwrite_record)
    print(f"record: {path}")
    return path
