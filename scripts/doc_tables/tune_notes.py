"""Which settings of a results row `more tune` chose: the note under the tables of docs/results.md and the tune
block of docs/method.md both read it."""

from __future__ import annotations

from record_tables import report

#: the `more tune` records (docs/method.md, "Choosing the edit's settings"): their choice, and which results rows
#: run it
TUNE_RECORDS = ["tune_push_t", "tune_push_t_lr_ema"]


def _spec_value(spec: dict, axis: str):
    """The value of ``edit.FIELD`` in a record's resolved spec; a field the spec predates has its default (the
    value the run used: fields are added with the paper's behaviour as default)."""
    from more_plugins.methods.more_spec import EditSection

    section, _, field = axis.partition(".")
    values = spec.get(section) or {}
    if field in values:
        return values[field]
    return EditSection().model_dump().get(field) if section == "edit" else None


def settings_note(rows) -> list[str]:
    """Which rows' edit settings are the choice of a `more tune` record on the same task, backbone and base, and
    which were set by hand (a row whose record has no `edit` section, a baseline, is neither)."""
    tunes = [(n, t) for n, t in ((n, report(n)) for n in TUNE_RECORDS) if t is not None]
    chosen, hand = [], []
    for row in rows:
        if row.kind != "edited":
            continue
        rep = report(row.src)
        if rep is None or not (rep.get("spec") or {}).get("edit"):
            continue
        base = (rep.get("base") or {}).get("checkpoint")
        name, tune = next(((n, t) for n, t in tunes if (t["task"], t["backbone"], t["base"]) ==
                           (rep.get("task"), rep.get("backbone"), base)), (None, None))
        if tune is not None and all(_spec_value(rep["spec"], a) == v for a, v in tune["chosen"]["settings"].items()):
            chosen.append(f"{row.name} (`{name}`)")
        else:
            hand.append(row.name)
    if not chosen and not hand:
        return []
    out = ["", "Edit settings (generated from the records):", ""]
    if chosen:
        out.append("- chosen on held-out editing data by `more tune`: " + "; ".join(chosen) + ".")
    if hand:
        out.append("- set by hand: " + "; ".join(hand) + ".")
    return out
