"""Numbers in prose, read from the records: ``<!-- n RECORD ROLE METRIC -->87.3<!-- /n -->``.

A sentence in docs/ that quotes a result marks the number so; `scripts/results_table.py` rewrites what lies between
the markers from the record, exactly as the tables do, and `tests/test_evidence.py` fails when a document's text
differs. A re-run that moves a number therefore shows in the diff of the sentence that quotes it, where a reader of
the diff can see whether the sentence still holds (the words around a number are not rewritten).

``ROLE`` is ``base`` or ``edited`` (the two policies of an apply record) or ``compare:METHOD`` (a method's row of a
compare record; ``compare:original_policy`` is its row of the original policy). ``METRIC`` is one of

* ``sr``, ``tcr``: pooled over targets and training seeds, on the evaluation's starts (``87.3``);
* ``wide_sr``, ``wide_tcr``: the same on the wider starts of ``eval.robustness``;
* any of those with ``_ci``: the rate with its 95 % Wilson interval (``87.3 (83.1-90.5)``);
* ``n``, ``wide_n``: rollouts per target; ``completed``, ``wide_completed``: completed rollouts per target (both
  only where every target has the same count);
* ``tcr_vs_base``, ``wide_tcr_vs_base`` (role ``edited``): the edited policy's pooled TCR less the base's in the
  same record, in points, signed (``-2.2``);
* ``factors`` (role ``edited``): the interpolation factor each edit kept (``0.75 in 4 and 0.5 in 2 of the 6
  edits``);
* ``chosen`` (role ``tune``): what a `more tune` record chose (``edit.gamma=0.01``);
* ``commit``: the short commit the record ran on.
"""

from __future__ import annotations

import re

from record_tables import rate, report

from doc_tables.results_rows import Row, cells

#: a marker; one written in backticks (inline code, as in the docs that explain markers) is left as it is
MARK = re.compile(r"(?<!`)<!-- n ([^\s>]+) ([^\s>]+) ([^\s>]+) -->(.*?)<!-- /n -->", re.S)

_RATES = {"sr": 0, "tcr": 1}


class InlineError(ValueError):
    """A marker that names no record, role or metric this module can read."""


def _counts(record: str, role: str):
    if role not in ("base", "edited") and not role.startswith("compare:"):
        raise InlineError(f"inline number: role {role!r} of {record!r} is not base, edited or compare:METHOD")
    c = cells(Row("", record, role, ""))
    if c is None and role.startswith("compare:") and "_" in role:  # a row named with spaces: compare:original_policy
        c = cells(Row("", record, role.replace("_", " "), ""))
    if c is None:
        raise InlineError(f"inline number: record {record!r} (role {role}) is missing")
    return c


def _per_target(values: list[int], what: str, record: str) -> str:
    if len(set(values)) != 1:
        raise InlineError(f"inline number: {what} of {record!r} differs between targets ({values})")
    return str(values[0])


def value(record: str, role: str, metric: str) -> str:
    """The text of one marked number."""
    if metric == "commit":
        rep = report(record)
        if rep is None:
            raise InlineError(f"inline number: record {record!r} is missing")
        return ((rep.get("code") or {}).get("git_commit") or "unknown")[:7]
    if metric == "chosen":  # a tune record's choice (role tune)
        rep = report(record)
        chosen = ((rep or {}).get("chosen") or {}).get("overrides")
        if not chosen:
            raise InlineError(f"inline number: record {record!r} is missing or chose nothing")
        return " ".join(chosen)
    if metric == "factors":
        return _factors(record, role)
    c = _counts(record, role)
    if metric in ("tcr_vs_base", "wide_tcr_vs_base"):
        if role != "edited":
            raise InlineError(f"inline number: {metric} is the edited policy's (role edited), not {role!r}")
        b = _counts(record, "base")
        e, o = (c.wide, b.wide) if metric.startswith("wide_") else (c.pooled, b.pooled)
        if e is None or o is None:
            raise InlineError(f"inline number: record {record!r} has no wider-start rollouts for {metric}")
        return f"{100.0 * e[1] / e[2] - 100.0 * o[1] / o[2]:+.1f}"
    name, ci = (metric[:-3], True) if metric.endswith("_ci") else (metric, False)
    wide = name.startswith("wide_")
    base = name[5:] if wide else name
    counts = c.wide if wide else c.pooled
    if wide and counts is None:
        raise InlineError(f"inline number: record {record!r} has no wider-start rollouts for {metric}")
    if base in _RATES:
        k, n = counts[_RATES[base]], counts[2]
        return rate(k, n) if ci else f"{100.0 * k / n:.1f}"
    if ci:
        raise InlineError(f"inline number: {metric} has no interval")
    if base == "n" and not wide:
        return _per_target([v[2] for v in c.per.values()], "rollouts", record)
    if base == "completed" and not wide:
        return _per_target([v[1] for v in c.per.values()], "completed rollouts", record)
    if wide and base in ("n", "completed"):
        rep = c.reports[0]
        key = f"{role}_robust"
        per = [t.get(key) for t in rep.get("targets", [])]
        if not per or any(p is None for p in per):
            raise InlineError(f"inline number: record {record!r} has no per-target wider starts for {metric}")
        field = "n" if base == "n" else "completed"
        return _per_target([int(p[field]) for p in per], f"wider-start {field}", record)
    raise InlineError(f"inline number: unknown metric {metric!r} (known: sr, tcr, wide_sr, wide_tcr, each with "
                      "_ci; n, completed, wide_n, wide_completed; commit)")


def _factors(record: str, role: str) -> str:
    rep = report(record)
    if rep is None:
        raise InlineError(f"inline number: record {record!r} is missing")
    kept = [((ps.get("edit") or {}).get("interpolated") or {}).get("factor")
            for t in rep.get("targets", []) for ps in ((t.get(role) or {}).get("per_seed") or [])]
    if not kept or any(f is None for f in kept):
        raise InlineError(f"inline number: the {role} edits of {record!r} record no interpolation factor")
    counts = sorted(((kept.count(f), f) for f in set(kept)), key=lambda x: (-x[0], x[1]))
    parts = [f"{f:g} in {n}" for n, f in counts]
    said = parts[0] if len(parts) == 1 else ", ".join(parts[:-1]) + " and " + parts[-1]
    return f"{said} of the {len(kept)} edits"


def fill(text: str) -> str:
    """``text`` with every marked number rewritten from its record."""
    return MARK.sub(lambda m: f"<!-- n {m[1]} {m[2]} {m[3]} -->{value(m[1], m[2], m[3])}<!-- /n -->", text)
