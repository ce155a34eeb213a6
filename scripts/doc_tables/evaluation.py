"""docs/evaluation.md: how far the offline estimate tracks closed-loop success."""

from __future__ import annotations

from record_tables import code_cell, rate, report

from doc_tables.results_rows import run_report

#: offline (open-loop) records beside the closed-loop records of the same spec, edits and seeds (docs/evaluation.md,
#: "How far the offline estimate tracks closed-loop success"): (offline record, closed-loop record)
OFFLINE_PAIRS = [("push_t_offline_gamma0.005", "push_t_demos"), ("push_t_offline_anchor3", "push_t_anchor3"),
                 ("push_wall_offline", "push_wall_demos")]
#: task names in the tracking summary
TASK_TITLES = {"push_t": "Push-T", "push_wall": "Push-Wall (ManiSkill3)", "push_pillars": "Push-Pillars (ManiSkill3)"}
#: the reading rule, fixed with the table: an estimate tracks closed-loop SR when r >= 0.8 and the mean difference
#: is at most 10 points
TRACKS_R, TRACKS_POINTS = 0.8, 10.0


def _in_s(side: dict) -> tuple[int, int]:
    """Held-out windows whose sampled chunk the classifier puts in S (undesired-mode and desired-mode together)."""
    red, kept = side["redirected_windows"], side["kept_windows"]
    return red["k"] + kept["k"], red["n"] + kept["n"]


def _initial_cell(sc: dict, who: str) -> tuple[str, float | None]:
    """The initial-state share of a policy (``who``: base or edited) as a cell, and as a fraction (None: the record
    predates the initial-state view)."""
    ini = sc.get("initial")
    if not ini or not ini.get("episodes"):
        return "-", None
    side = ini[who]
    lo, hi = side["share_ci95"]
    return f"{side['share']:.1f} ({lo:.1f}-{hi:.1f}), {ini['episodes']} states", side["share"] / 100


def _tracking(label: str, pairs: list[tuple[float, float]], what: str) -> str:
    import numpy as np

    sr, est = np.array(pairs).T
    corr = float(np.corrcoef(sr, est)[0, 1]) if sr.std() > 0 and est.std() > 0 else float("nan")
    diff = 100 * np.abs(sr - est)
    tracks = corr >= TRACKS_R and diff.mean() <= TRACKS_POINTS
    return (f"- {label}, {what}: over {len(pairs)} policies r = {corr:.2f}, mean difference {diff.mean():.1f} "
            f"points (largest {diff.max():.1f}): " + ("**tracks**" if tracks else "does **not** track") +
            " closed-loop SR by the rule above.")


def offline_block() -> str:
    lines = ["| offline record | closed-loop record | S | training seed | closed loop: SR (95 % CI) | offline: held-out "
             "windows whose sampled chunk is in S (95 % CI) | offline: initial states, share of sampled chunks in S "
             "(95 % CI over states) | offline: undesired-mode windows put in S | offline: retain loss vs base | "
             "code (offline / closed loop) |", "|---|---|---|---|---|---|---|---|---|---|"]
    notes: list[str] = []
    windows: dict[str, list] = {}
    initial: dict[str, list] = {}
    for off_name, cl_name in OFFLINE_PAIRS:
        off, cl = report(off_name), report(cl_name)
        if off is None or cl is None:
            missing = " and ".join(f"`{n}`" for n, rec in ((off_name, off), (cl_name, cl)) if rec is None)
            lines.append(f"| `{off_name}` | `{cl_name}` | not run ({missing}: no record) | | | | | | | |")
            continue
        r = run_report(cl)
        task = TASK_TITLES.get(r.task, r.task)
        codes = f"{code_cell(off, notes, off_name)} / {code_cell(cl, notes, cl_name)}"
        closed = {tuple(t.target): t for t in r.targets}
        for t in off["targets"]:
            row = closed.get(tuple(t["target"]))
            if row is None:
                continue
            seeds = {ps.training_seed: ps for ps in row.edited.per_seed}
            first = t["per_seed"][0]["scores"]
            view = "sampled" if "sampled" in first["views"] else "features"
            k, n = _in_s(first[view]["base"])
            b = row.base
            cell, share = _initial_cell(first, "base")
            red = first[view]["base"]["redirected_windows"]
            lines.append(f"| `{off_name}` | `{cl_name}` | {t['label']} | base | {rate(b.completed_in_target, b.n)} | "
                         f"{rate(k, n)} | {cell} | {rate(red['k'], red['n'])} | x1 | {codes} |")
            windows.setdefault(task, []).append((b.completed_in_target / b.n, k / n))
            if share is not None:
                initial.setdefault(task, []).append((b.completed_in_target / b.n, share))
            for s in t["per_seed"]:
                ps = seeds.get(s["training_seed"])
                if ps is None:
                    continue
                sc = s["scores"]
                k, n = _in_s(sc[view]["edited"])
                red = sc[view]["edited"]["redirected_windows"]
                rt = sc["retain"]
                cell, share = _initial_cell(sc, "edited")
                lines.append(f"| `{off_name}` | `{cl_name}` | {t['label']} | {s['training_seed']} | "
                             f"{rate(ps.completed_in_target, ps.n)} | {rate(k, n)} | {cell} | {rate(red['k'], red['n'])} | "
                             f"x{rt['ratio']:.3f} ({rt['ratio_ci95'][0]:.3f}-{rt['ratio_ci95'][1]:.3f}) | {codes} |")
                windows.setdefault(task, []).append((ps.completed_in_target / ps.n, k / n))
                if share is not None:
                    initial.setdefault(task, []).append((ps.completed_in_target / ps.n, share))
    summary = [_tracking(task, pairs, "all held-out windows") for task, pairs in windows.items() if len(pairs) >= 3]
    summary += [_tracking(task, pairs, "initial states") for task, pairs in initial.items() if len(pairs) >= 3]
    if summary:
        lines += ["", f"Does the offline estimate track the closed-loop SR? (rule: r >= {TRACKS_R} and a mean "
                  f"difference of at most {TRACKS_POINTS:.0f} points; the SR counts completions, the estimates only "
                  "the mode, so a low completion rate alone keeps an estimate from tracking)", "", *summary]
    notes = list(dict.fromkeys(notes))
    return "\n".join(lines + ([""] + notes if notes else []))
