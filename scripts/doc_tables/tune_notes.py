"""Which settings of a results row `more tune` chose: the note under the tables of docs/results.md and the tune
block of docs/method.md both read it."""

from __future__ import annotations

from record_tables import command_words, report

#: the `more tune` records (docs/method.md, "Choosing the edit's settings"): their choice, and which results rows
#: run it
TUNE_RECORDS = ["tune_push_t", "tune_push_t_lr_ema", "tune_push_t_interp", "tune_push_t_interp_initial",
                "tune_push_wall_interp_initial", "tune_push_wall_gamma_initial", "tune_knife_gamma_initial",
                "tune_push_pillars_gamma_initial"]


def _spec_value(spec: dict, axis: str):
    """The value of ``edit.FIELD`` in a record's resolved spec; a field the spec predates has its default (the
    value the run used: fields are added with the paper's behaviour as default)."""
    from more_plugins.methods.more_spec import EditSection

    section, _, field = axis.partition(".")
    values = spec.get(section) or {}
    if field in values:
        return values[field]
    return EditSection().model_dump().get(field) if section == "edit" else None


def _same(axis: str, value, chosen) -> bool:
    """Whether a row's value of ``axis`` is the tune's choice; ``edit.interpolate`` 1 is no interpolation."""
    if axis == "edit.interpolate":
        value, chosen = (1.0 if x is None else x for x in (value, chosen))
    return value == chosen


#: command-line overrides that change what is run or reported, not the method's settings
_NOT_SETTINGS = ("name", "eval.", "publish.", "runtime.threads", "runtime.device", "output_dir", "zoo")


def setting_overrides(command: str) -> list[str]:
    """The overrides of a record's command that set the method's inputs or settings (``edit.lr=3e-5``,
    ``runtime.trainable=film``, ``data.per_mode.left=150``), not where it runs or how much it evaluates."""
    words = command_words(command)
    out = []
    for word in words[1] if words else []:
        key = word.partition("=")[0]
        if not any(key == x or (x.endswith(".") and key.startswith(x)) for x in _NOT_SETTINGS):
            out.append(word)
    return out


def _before(tune: dict, rep: dict) -> bool:
    """Whether the tune was recorded before the row's run started (a choice made afterwards, or while it ran, did
    not choose its settings, even where it agrees with them); a record without its start time counts from its end."""
    from datetime import datetime

    def when(stamp):
        return datetime.strptime(stamp, "%Y-%m-%dT%H:%M:%S%z") if stamp else None

    t, r = when(tune.get("_recorded")), when(rep.get("started") or rep.get("_recorded"))
    return t is not None and r is not None and t <= r


def settings_note(rows) -> list[str]:
    """Which rows' edit settings are the choice of a `more tune` record on the same task, backbone and base, and
    which were set by hand (a row whose record has no `edit` section, a baseline, is neither).

    For each setting, the tune that speaks for it is the latest one recorded before the row's run started whose
    grid has it; a row whose value differs from that tune's choice set it by hand, even where an older tune chose
    its value."""
    tunes = [(n, t) for n, t in ((n, report(n)) for n in TUNE_RECORDS) if t is not None]
    chosen, hand = [], []
    for row in rows:
        if row.kind != "edited":
            continue
        rep = report(row.src)
        if rep is None or not (rep.get("spec") or {}).get("edit"):
            continue
        base = (rep.get("base") or {}).get("checkpoint")
        earlier = sorted(((n, t) for n, t in tunes if (t["task"], t["backbone"], t["base"]) ==
                          (rep.get("task"), rep.get("backbone"), base) and _before(t, rep)),
                         key=lambda nt: nt[1]["_recorded"])
        speaks: dict[str, tuple[str, object]] = {}  # axis -> (the latest tune with it, its choice)
        for n, t in earlier:
            for a, v in t["chosen"]["settings"].items():
                speaks[a] = (n, v)
        against, missed = [], set()
        for a, (n, v) in speaks.items():
            mine = _spec_value(rep["spec"], a)
            if not _same(a, mine, v):
                against.append(f"{a}={mine} against `{n}`'s {v}")
                missed.add(n)
        # a tune is the row's choice only where the row takes every setting that tune still speaks for
        used = [n for n, _ in earlier if n in {m for m, _ in speaks.values()} and n not in missed]
        others = [o for o in setting_overrides(rep.get("_command", ""))
                  if o.partition("=")[0] not in speaks] + against
        names = " and ".join(f"`{n}`" for n in used)
        if used and not others:
            chosen.append(f"{row.name} ({names})")
        elif used:
            hand.append(f"{row.name} (by hand: {', '.join(others)}; the rest {names}'s choice)")
        else:
            hand.append(row.name + (f" (by hand: {', '.join(against)})" if against else ""))
    if not chosen and not hand:
        return []
    out = ["", "Edit settings (generated from the records):", ""]
    if chosen:
        out.append("- chosen on held-out editing data by `more tune`: " + "; ".join(chosen) + ".")
    if hand:
        out.append("- set by hand: " + "; ".join(hand) + ".")
    return out
