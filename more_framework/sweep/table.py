"""The merged table of a sweep: per cell and target, SR / TCR with 95 % Wilson intervals of the base and the
edited (or trained) policy, read through the typed report models, with the cell's status and wall time."""

from __future__ import annotations

from rich.table import Table

from ..eval.metrics import wilson_interval
from ..report.model import CompareReport, RunReport
from .ray_runner import Outcome

COLUMNS = ("cell", "target", "method", "base SR", "base TCR", "SR", "TCR", "n", "status", "wall")


def rate(k: int | None, n: int | None, pct: float | None = None) -> str:
    """``92.0 [81, 97]``: the rate in percent with its 95 % Wilson interval (the rate alone without counts)."""
    if k is None or not n:
        return "-" if pct is None else f"{pct:.1f}"
    lo, hi = wilson_interval(k, n)
    return f"{100 * k / n:.1f} [{lo:.0f}, {hi:.0f}]"


def _sr_tcr(c) -> tuple[str, str]:
    return rate(c.get("completed_in_target"), c.get("n"), c.get("sr")), rate(c.get("completed"), c.get("n"),
                                                                          c.get("tcr"))


def rows(o: Outcome) -> list[tuple[str, ...]]:
    """The table's lines for one cell (one without numbers when it has no report)."""
    status = o.status
    wall = "-" if o.wall_s is None else f"{o.wall_s / 60:.1f} min"
    rep = o.report
    if not rep:
        return [(o.cell.name, "-", "-", "-", "-", "-", "-", "-", status, wall)]
    lines = []
    if o.cell.kind == "apply":
        r = RunReport.model_validate(rep)
        for t in r.targets:
            lines.append((t.label, r.method, *_sr_tcr(t.base), *_sr_tcr(t.edited), f"{t.base.n} / {t.edited.n}"))
    elif o.cell.kind == "compare":
        c = CompareReport.model_validate(rep)
        base = c.row("original policy")
        for row in c.rows:
            if row is base:
                continue
            for label, v in row.per_target.items():
                b = base.per_target.get(label) if base else None
                lines.append((label, row.method, *(_sr_tcr(b) if b else ("-", "-")), *_sr_tcr(v), str(v.n)))
    elif o.cell.kind == "tune":
        chosen = " ".join((rep.get("chosen") or {}).get("overrides") or []) or "-"
        lines.append(("-", f"tune: {chosen}", "-", "-", "-", "-", str(len(rep.get("candidates") or []))
                      + " candidates"))
    elif o.cell.kind == "zoo_evaluate":
        for label, m in (rep.get("targets") or {}).items():
            lines.append((label, f"zoo: {rep.get('entry', o.cell.ref)}", "-", "-", *_sr_tcr(m), str(m.get("n", "-"))))
    else:
        for label, m in (rep.get("metrics") or {}).get("targets", {}).items():
            lines.append((label, "train", "-", "-", *_sr_tcr(m), str(m.get("n", "-"))))
    if not lines:
        return [(o.cell.name, "-", "-", "-", "-", "-", "-", "-", status, wall)]
    return [((o.cell.name if i == 0 else ""), *x, (status if i == 0 else ""), (wall if i == 0 else ""))
            for i, x in enumerate(lines)]


def merged_table(outcomes: list[Outcome], title: str = "sweep") -> Table:
    t = Table(title=f"{title}: SR / TCR (%, 95 % Wilson interval)")
    for c in COLUMNS:
        t.add_column(c, overflow="fold")
    for o in outcomes:
        for line in rows(o):
            t.add_row(*line)
    return t


def failures(outcomes: list[Outcome]) -> list[str]:
    """One line per cell that did not finish: its error and where its log is."""
    return [f"{o.cell.name}: {o.status}" + (f" after {o.attempts} attempt(s): {o.error}" if o.error else "")
            + (f" (log {o.log})" if o.log else "") for o in outcomes if o.status in ("failed", "cancelled")]
