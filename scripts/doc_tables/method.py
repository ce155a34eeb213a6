"""docs/method.md's generated blocks: the competence diagnostics, `more tune`, the proxy, the anchor on the base's
rollouts, and the tables of the diagnostic scripts (scripts/edit_path.py, scripts/push_t_wide_failures.py)."""

from __future__ import annotations

from record_tables import code_cell, minutes, rate, report

from doc_tables.results_rows import pooled_counts, rate_counts, run_report
from doc_tables.tune_notes import TUNE_RECORDS
from more_framework.eval.metrics import wilson_interval

#: the competence diagnostics of docs/method.md (sweeps/diagnostics/push_t_competence.yaml): (label, record)
DIAGNOSTICS = [
    ("full edit, the paper's editing set (40 + 56 demos)", "diag_push_t_full_40_56"),
    ("retain term only, the paper's editing set", "diag_push_t_retain_only_40_56"),
    ("full edit, every demonstration (150 + 150)", "diag_push_t_full_150_150"),
    ("retain term only, every demonstration", "diag_push_t_retain_only_150_150"),
    ("full edit + anchor to the base (edit.anchor=1), the paper's editing set", "diag_push_t_full_anchor1_40_56"),
    ("full edit + anchor to the base (edit.anchor=1), every demonstration", "diag_push_t_full_anchor1_150_150"),
]


def _tcr_vs(e: tuple[int, int, int], b: tuple[int, int, int]) -> str:
    """The edited TCR against the base TCR: the difference and whether their 95 % intervals are disjoint."""
    lo, hi = wilson_interval(e[1], e[2])
    blo, bhi = wilson_interval(b[1], b[2])
    d = 100 * e[1] / e[2] - 100 * b[1] / b[2]
    rel = "lower, intervals disjoint" if hi < blo else "higher, intervals disjoint" if lo > bhi else \
        "intervals overlapping"
    return f"{d:+.1f} ({rel})"


def diagnostics_block() -> str:
    """Where the Push-T edit's competence goes: each diagnostic run's base and edited policy on the evaluation's
    starts and on the wider starts, from its record."""
    lines = ["| setting | eval: SR / TCR, base -> edited | wider starts: SR / TCR, base -> edited (95 % CI) "
             "| wider-start TCR, edited - base | edited rollouts completed per mode (wider) | best step | code |",
             "|---|---|---|---|---|---|---|"]
    notes: list[str] = []
    for label, name in DIAGNOSTICS:
        rep = report(name)
        if rep is None:
            lines.append(f"| {label} | not run | | | | | no record |")
            continue
        r = run_report(rep)
        for t in r.targets:
            if t.base_robust is None or t.edited_robust is None:
                lines.append(f"| {label} | not run on wider starts | | | | | |")
                continue
            b, e, bw, ew = (rate_counts(x) for x in (t.base, t.edited, t.base_robust, t.edited_robust))
            modes = "; ".join(", ".join(f"{m} {k}" for m, k in (s.robustness.modes_completed or {}).items())
                              for s in t.edited.per_seed if s.robustness is not None)
            best = ", ".join(str(s.edit.get("best_step")) for s in t.edited.per_seed)
            lines.append(f"| {label} (target {t.label}, {len(t.edited.per_seed)} training seed{'s' if len(t.edited.per_seed) != 1 else ''}) | "
                         f"{100 * b[0] / b[2]:.0f} / {100 * b[1] / b[2]:.0f} -> {100 * e[0] / e[2]:.0f} / "
                         f"{100 * e[1] / e[2]:.0f} | {rate(bw[0], bw[2])} / {rate(bw[1], bw[2])} -> "
                         f"{rate(ew[0], ew[2])} / {rate(ew[1], ew[2])} | {_tcr_vs(ew, bw)} | {modes} | {best} "
                         f"| {code_cell(rep, notes, name)} |")
    notes = list(dict.fromkeys(notes))
    return "\n".join(lines + ([""] + notes if notes else []) + [
        "", "Command: `more sweep sweeps/diagnostics/push_t_competence.yaml` (each cell's serial command is in its "
        "record)."])


def tune_block() -> str:
    """Each `more tune` record: every candidate's held-out scores, the rule's threshold and the choice."""
    parts = []
    for name in TUNE_RECORDS:
        rep = report(name)
        if rep is None:
            parts.append(f"`{name}`: not run (no record).")
            continue
        notes: list[str] = []
        axes = list(rep["grid"])
        rule = rep["rule"]
        targets = [tuple(x["target"]) for x in rep["candidates"][0]["per_target"]]
        # the redirect score R the record's rule used (records before `--score` used the windows' view)
        what = ("initial-state share in S" if rule.get("score", "windows") == "initial" else
                "held-out redirected share")
        head = ("| " + " | ".join(a.removeprefix("edit.") for a in axes) + f" | {what}, per target "
                "| redirected, mean | retain loss vs base, mean | best edit step | eligible | chosen |")
        lines = [f"{rep['task']} ({rep['backbone']}, base {rep['base']}), training seed(s) "
                 f"{', '.join(map(str, rep['training_seeds']))}, {rep['editing_data']['val_windows']} held-out "
                 f"windows; code {code_cell(rep, notes, name)}.", "", head,
                 "|" + "---|" * (len(axes) + 6)]
        for i, c in enumerate(rep["candidates"]):
            per = ", ".join(f"{'+'.join(x['target'])} {x['redirected']:.3f}" for x in c["per_target"])
            steps = ", ".join(str(x["best_step"]) for x in c["per_target"])
            lines.append("| " + " | ".join(str(c["settings"][a]) for a in axes) + f" | {per} | "
                         f"{c['redirected']:.3f} | x{c['retain_ratio']:.3f} | {steps} | "
                         f"{'yes' if i in rule['eligible'] else 'no'} | {'**chosen**' if i == rep['chosen']['index'] else ''} |")
        lines += ["", f"The base policy's {what}: {rule['redirected_base']:.3f} (targets "
                  f"{', '.join('+'.join(t) for t in targets)}); eligible from {rule['redirect_threshold']:.3f} "
                  f"({100 * rule['share']:.0f} % of the way from it to the grid's largest). Chosen: "
                  f"`{' '.join(rep['chosen']['overrides'])}`. Command: `{rep['_command']}`; "
                  f"{minutes(rep['timing']['total_s'])}."]
        parts.append("\n".join(lines + ([""] + list(dict.fromkeys(notes)) if notes else [])))
    return "\n\n".join(parts)


#: the Push-T records that evaluated wider starts: how the competence proxy of `more tune` (the held-out retain loss
#: of the selected checkpoint over the base's, from each edit's own held-out checks) sits beside the wider-start TCR
PROXY_RECORDS = ["push_t_demos", "push_t_gamma0.02", "push_t_anchor1", "push_t_anchor3", "push_t_anchor1_rollouts", *(name for _, name in DIAGNOSTICS)]


def diagnostic_script_block(module_name: str) -> str:
    """The tables a diagnostic script renders from its records (its ``RECORDS`` and ``markdown``)."""
    import importlib

    mod = importlib.import_module(module_name)
    parts, notes = [], []
    for name in mod.RECORDS:
        rep = report(name)
        if rep is None:
            parts.append(f"`{name}`: not run (no record).")
            continue
        parts.append(f"`{name}` (code {code_cell(rep, notes, name)}):\n\n{mod.markdown(rep)}")
    notes = list(dict.fromkeys(notes))
    return "\n\n".join(parts + (["\n".join(notes)] if notes else []))


#: the anchor on the base's rollouts against the anchor on the demonstrations (same gamma, weight, seeds)
ANCHOR_PAIR = ("push_t_anchor1_rollouts", "push_t_anchor1")


def anchor_rollouts_block() -> str:
    """What the anchor on the base's rollouts did to the wider-start TCR, beside the anchor on the demonstrations and
    the base, in words that follow the records (pooled counts, 95 % Wilson intervals)."""
    reps = [report(n) for n in ANCHOR_PAIR]
    if any(r is None for r in reps):
        return "Not run: " + ", ".join(f"`{n}`" for n, r in zip(ANCHOR_PAIR, reps) if r is None) + " (no record)."
    runs = [run_report(r) for r in reps]
    (k_a, n_a), (k_d, n_d) = [(c[1], c[2]) for c in (pooled_counts([t.edited_robust for t in r.targets])
                                                      for r in runs)]
    kb, nb = pooled_counts([t.base_robust for t in runs[0].targets])[1:]

    def relation(k1, n1, k2, n2) -> str:
        (lo1, hi1), (lo2, hi2) = wilson_interval(k1, n1), wilson_interval(k2, n2)
        word = "below" if k1 / n1 < k2 / n2 else "above" if k1 / n1 > k2 / n2 else "equal to"
        sep = "intervals overlapping" if lo1 <= hi2 and lo2 <= hi1 else "intervals apart"
        return f"{word} ({sep})"

    notes: list[str] = []
    codes = ", ".join(f"`{n}` {code_cell(r, notes, n)}" for n, r in zip(ANCHOR_PAIR, reps))
    return (f"Wider-start TCR pooled over targets and training seeds: the anchor on the base's rollouts "
            f"{rate(k_a, n_a)}, {relation(k_a, n_a, k_d, n_d)} the anchor on the demonstrations' windows "
            f"{rate(k_d, n_d)}, and {relation(k_a, n_a, kb, nb)} the base's {rate(kb, nb)} (records {codes})."
            + ("\n\n" + "\n".join(dict.fromkeys(notes)) if notes else ""))


def proxy_block() -> str:
    lines = ["| record | edits (targets x training seeds) | held-out retain loss vs base at the kept step, mean "
             "(range) | wider starts: TCR, base -> edited, pooled (95 % CI) | code |", "|---|---|---|---|---|"]
    notes: list[str] = []
    for name in PROXY_RECORDS:
        rep = report(name)
        if rep is None:
            lines.append(f"| `{name}` | not run | | | no record |")
            continue
        r = run_report(rep)
        ratios = []
        for t in r.targets:
            for ps in t.edited.per_seed:
                h = {x["step"]: x for x in ps.edit.get("history", [])}
                best = h.get(ps.edit.get("best_step"))
                if best and 0 in h and h[0].get("val_retain"):
                    ratios.append(best["val_retain"] / h[0]["val_retain"])
        bw = pooled_counts([t.base_robust for t in r.targets])
        ew = pooled_counts([t.edited_robust for t in r.targets])
        if not ratios or bw is None or ew is None:
            lines.append(f"| `{name}` | no wider starts or no held-out history | | | {code_cell(rep, notes, name)} |")
            continue
        lines.append(f"| `{name}` | {len(ratios)} | x{sum(ratios) / len(ratios):.3f} (x{min(ratios):.3f}-"
                     f"x{max(ratios):.3f}) | {rate(bw[1], bw[2])} -> {rate(ew[1], ew[2])} | "
                     f"{code_cell(rep, notes, name)} |")
    notes = list(dict.fromkeys(notes))
    return "\n".join(lines + ([""] + notes if notes else []))


#: issue 17's criterion from 200 wider starts per training seed: (label, record); the base is each record's own
WIDE200 = [("the spec's edit (gamma 0.02)", "push_t_wide200"),
           ("+ EMA of the edited weights (edit.ema=0.999, more tune's choice)", "push_t_ema_wide200"),
           ("redirect only before step 50 (edit.redirect_until_step=50)", "push_t_redirect50_wide200"),
           ("+ anchor to the base (edit.anchor=1)", "push_t_anchor1_wide200"),
           ("+ anchor to the base, redirect only before step 50", "push_t_anchor1_redirect50_wide200"),
           ("only the UNet's FiLM projections edited (runtime.trainable=film)", "push_t_film_wide200"),
           ("learning rate 3e-5 (edit.lr=3e-5)", "push_t_lr3e-5_wide200"),
           ("every demonstration as editing data (150 + 150)", "push_t_all_demos_wide200"),
           ("halfway from the base to the edit in weight space (edit.interpolate=0.5)", "push_t_interp0.5_wide200"),
           ("the same, from 200 fresh wider starts per seed (reset seeds from 600000, never used before)",
            "push_t_interp0.5_fresh200"),
           ("the factor chosen by the held-out editing loss from 0.25 / 0.5 / 0.75 / 1 (edit.interpolate=[...])",
            "push_t_interp_auto_wide200")]


#: the criterion per task, for the shipped setting and the held-out choice: (task, setting, record)
CRITERION = [("Push-T", "the spec's edit (gamma 0.02), 200 wider starts per seed", "push_t_wide200"),
             ("Push-T", "halfway to the edit (edit.interpolate=0.5, more tune --score initial's choice), 200 fresh "
              "wider starts per seed", "push_t_interp0.5_fresh200"),
             ("Push-Wall", "the spec's edit (gamma 0.002, the paper's)", "push_wall_demos"),
             ("Push-Wall", "gamma 0.01 (more tune --score initial's choice)", "push_wall_tuned"),
             ("Push-Pillars", "the spec's edit (4 -> 1)", "push_pillars_4to1"),
             ("Knife handover", "the spec's edit (gamma 0.005, the paper's)", "knife_3seeds")]


def _criterion_counts(rep: dict):
    """(eval SR counts of the edit, eval counts of the base, wider-start counts of the edit and of the base), each
    pooled over targets and seeds; None when the record has no wider-start evaluation."""
    run = run_report(rep)
    counts = tuple(pooled_counts([getattr(t, k) for t in run.targets])
                   for k in ("edited", "base", "edited_robust", "base_robust"))
    return None if None in counts else counts


def _pct(c, i: int) -> float:
    return 100 * c[i] / c[2]


def criterion_block() -> str:
    """Issue 17's criterion on every task: wider-start TCR against the base's in the same run, and SR on the
    evaluation's starts, with the base's own completion there (an SR cannot exceed the TCR it is part of)."""
    lines = ["| task | setting | eval SR pooled (95 % CI) | base's eval TCR | wider-start TCR pooled (95 % CI) | "
             "base's wider-start TCR | edited - base | TCR >= base - 3 | SR >= 95 | code |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    notes: list[str] = []
    for task, label, name in CRITERION:
        rep = report(name)
        counts = _criterion_counts(rep) if rep is not None else None
        if counts is None:
            why = f"not run (`{name}`: no record)" if rep is None else f"(no wider-start evaluation in `{name}`)"
            lines.append(f"| {task} | {label} | {why} | | | | | | | {code_cell(rep, notes, name)} |".replace("|  |", "| |"))
            continue
        ev, bev, wide, base = counts
        d = _pct(wide, 1) - _pct(base, 1)
        lines.append(f"| {task} | {label} | {rate(ev[0], ev[2])} | {rate(bev[1], bev[2])} | {rate(wide[1], wide[2])} "
                     f"| {rate(base[1], base[2])} | {d:+.1f} | {'yes' if d >= -3 else 'no'} "
                     f"| {'yes' if _pct(ev, 0) >= 95 else 'no'} | {code_cell(rep, notes, name)} |")
    return "\n".join(lines + ([""] + list(dict.fromkeys(notes)) if notes else []))


def wide200_block() -> str:
    """Each setting's pooled SR (evaluation starts) and wider-start TCR against the base's, and whether it meets
    the criterion of docs/method.md (wider TCR >= the base's - 3 and SR >= 95, on the point estimates)."""
    lines = ["| setting | eval SR pooled (95 % CI) | wider-start TCR pooled (95 % CI) | base's wider-start TCR | "
             "edited - base | meets TCR >= base - 3 and SR >= 95 | code |", "|---|---|---|---|---|---|---|"]
    notes: list[str] = []
    for label, name in WIDE200:
        rep = report(name)
        counts = _criterion_counts(rep) if rep is not None else None
        if counts is None:
            why = f"not run (`{name}`: no record)" if rep is None else f"(no wider-start evaluation in `{name}`)"
            lines.append(f"| {label} | {why} | | | | | {code_cell(rep, notes, name)} |".replace("|  |", "| |"))
            continue
        ev, _, wide, base = counts
        d = _pct(wide, 1) - _pct(base, 1)
        ok = d >= -3 and _pct(ev, 0) >= 95
        lines.append(f"| {label} | {rate(ev[0], ev[2])} | {rate(wide[1], wide[2])} | {rate(base[1], base[2])} | "
                     f"{d:+.1f} | {'yes' if ok else 'no'} | {code_cell(rep, notes, name)} |")
    return "\n".join(lines + ([""] + list(dict.fromkeys(notes)) if notes else []))


#: the record whose edits the held-out loss along the interpolation is read from
INTERP_RECORD = "push_t_interp0.5_wide200"


def interpolation_loss_block() -> str:
    """In how many of a record's edits the held-out editing loss at the interpolated weights is below the kept
    checkpoint's (the step the edit itself chose by that loss)."""
    rep = report(INTERP_RECORD)
    if rep is None:
        return f"Not run: `{INTERP_RECORD}` (no record)."
    pairs = []
    for t in rep["targets"]:
        for ps in (t.get("edited") or {}).get("per_seed") or []:
            e = ps.get("edit") or {}
            kept = next((h for h in e.get("history", []) if h["step"] == e.get("best_step")), None)
            if e.get("interpolated") and kept is not None:
                pairs.append((e["interpolated"]["val_loss"], kept["val_loss"], e["interpolated"]["factor"]))
    if not pairs:
        return f"`{INTERP_RECORD}` has no interpolated edits."
    lower = sum(a < b for a, b, _ in pairs)
    ratio = sum(a / b for a, b, _ in pairs) / len(pairs)
    notes: list[str] = []
    cell = code_cell(rep, notes, INTERP_RECORD)
    factors = sorted({f for _, _, f in pairs})
    at = f"factor {factors[0]}" if len(factors) == 1 else f"the factor each kept ({', '.join(map(str, factors))})"
    return "\n".join([f"In {lower} of the {len(pairs)} edits of `{INTERP_RECORD}` (code {cell}) the held-out editing loss "
                      f"at {at} is below the kept checkpoint's (on average x{ratio:.3f} of it).",
                      *(["", *dict.fromkeys(notes)] if notes else [])])
