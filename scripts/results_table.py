"""Write every generated table (docs/results.md, docs/zoo.md, README.md, benchmarks/results/*.md) from the
committed run records in results/records/ and the zoo's recorded evaluations.

Each row names the command that writes its record (``--record NAME``; scripts/results_*.sh run them all); then
`python scripts/results_table.py` rewrites the generated blocks, and `--check` only says whether they are current
(the suite runs it). A row whose record is missing reads "not run"; one whose code has changed since its run is
marked with the files that changed.
"""

from __future__ import annotations

import json
import sys
from dataclasses import dataclass
from pathlib import Path

import pi05_memory
from doc_blocks import replace_in_text
from record_tables import code_cell, minutes, rate, report

from more_framework.eval.metrics import wilson_interval
from more_framework.report.model import CompareReport, Latency, RunReport

ROOT = Path(__file__).resolve().parent.parent

@dataclass(frozen=True)
class Row:
    """One line of a results table: the report it reads, how to read it, the command that writes that report, and
    the paper's number for the same setting ("SR Avg / Max | TCR Avg / Max"), where it has one."""

    name: str
    src: str | list[str]  # the record name(s) in results/records (several: the per-target filtered retrains)
    kind: str  # "base" / "edited" rows of an apply record, "compare:METHOD", "train" or "multi"
    cmd: str
    paper: str | None = None


SEEDS = "eval.training_seeds=[0,1,2]"
G5 = "edit.gamma=0.005"  # the paper's setting; the spec's default is 0.02
NOPUB = "publish.enabled=false"
BASE_ROWS = ""  # the base rows of an apply record are its original-policy evaluation


def _filtered(task: str, modes: tuple[str, ...], steps: int, extra: str, paper: str | None,
              backbone: str = "dp") -> Row:
    """The filtered-retrain reference: one `more train` of the base recipe per desired mode, on that mode only."""
    m = "{" + ",".join(modes) + "}"
    cmd = (f"more train specs/train/{task}_{backbone}_base.yaml name={task}_{backbone}_filtered_{m} keep_modes=[{m}] "
           f"targets=[[{m}]] training.steps={steps} {extra}")
    return Row("Filtered-retrain ref.", [f"{task}_{backbone}_filtered_{x}" for x in modes], "train", cmd, paper)


# ------------------------------------------------------------------------------------------------------ Push-T
_PT = f"more apply specs/push_t.yaml name=push_t_demos {G5} {SEEDS} {NOPUB}"
_PT_MORE = "98.3 / 100.0 | 98.7 / 100.0"
_PT_CPL = "90.3 / 96.0 | 94.0 / 100.0"
PUSH_T_ROWS = [
    Row("Original policy", "push_t_demos", "base", _PT + BASE_ROWS, "50.0 / 54.0 | 100.0 / 100.0"),
    Row("MoRE (demos 40L + 56R, gamma 0.005 as in the paper)", "push_t_demos", "edited", _PT,
        _PT_MORE),
    Row("MoRE (demos 40L + 56R, gamma 0.02: the spec)", "push_t_gamma0.02", "edited",
        f"more apply specs/push_t.yaml name=push_t_gamma0.02 {SEEDS} {NOPUB}", _PT_MORE),
    Row("MoRE + anchor to the base (gamma 0.02, edit.anchor=1: beyond the paper)", "push_t_anchor1", "edited",
        f"more apply specs/push_t.yaml name=push_t_anchor1 edit.anchor=1.0 {SEEDS} {NOPUB}"),
    Row("MoRE + anchor 3 to the base (gamma 0.02, edit.anchor=3: beyond the paper, not more tune's choice)",
        "push_t_anchor3", "edited", f"more apply specs/push_t.yaml name=push_t_anchor3 edit.anchor=3.0 {SEEDS} {NOPUB}"),
    Row("MoRE + anchor on the base's own rollouts (gamma 0.02, edit.anchor=1, edit.anchor_rollouts: 100 rollouts "
        "from the demonstrations' starts; beyond the paper)", "push_t_anchor1_rollouts", "edited",
        "more apply specs/push_t.yaml name=push_t_anchor1_rollouts edit.anchor=1.0 "
        f"'edit.anchor_rollouts={{labeler: geometry}}' {SEEDS} {NOPUB} runtime.threads=1"),
    Row("MoRE (rollouts)", "push_t_rollouts3", "edited",
        f"more apply specs/push_t_rollouts.yaml name=push_t_rollouts3 {SEEDS} {NOPUB}", "88.0 / 98.0 | 88.0 / 98.0"),
    Row("CPL (alpha 0.1, BC 25: the defaults)", "push_t_compare_cpl", "compare:cpl",
        f"more compare specs/push_t.yaml name=push_t_compare_cpl {SEEDS} --methods cpl", _PT_CPL),
    Row("CPL (alpha 1, no BC: the first defaults)", "push_t_compare", "compare:cpl",
        f"more compare specs/push_t.yaml name=push_t_compare {SEEDS} --methods cpl,dynaguide "
        "-o cpl.alpha=1 -o cpl.bc_coeff=0", _PT_CPL),
    Row("DynaGuide", "push_t_compare", "compare:dynaguide",
        f"more compare specs/push_t.yaml name=push_t_compare {SEEDS} --methods cpl,dynaguide "
        "-o cpl.alpha=1 -o cpl.bc_coeff=0", "49.7 / 52.7 | 100.0 / 100.0"),
    _filtered("push_t", ("left", "right"), 12000, f"publish.name=push_t/dp-filtered-{{left,right}} {NOPUB}",
              "100.0 / 100.0 | 100.0 / 100.0"),
]
# the paper ran its ablations on other tasks: retain/redirect-only on the Quadruped, the tau sweep on Push-Wall
ABLATION_ROWS = [
    Row("MoRE (full)", "push_t_demos", "edited", _PT, "84.3 / 95.3 | 84.7 / -"),
    Row("retain only", "push_t_retain_only", "edited",
        f"more apply specs/push_t.yaml name=push_t_retain_only edit.redirect=false {G5} {SEEDS} {NOPUB}", "49.0 / - | 100.0 / -"),
    Row("redirect only", "push_t_redirect_only", "edited",
        f"more apply specs/push_t.yaml name=push_t_redirect_only edit.retain=false {G5} {SEEDS} {NOPUB}",
        "27.0 / - | 53.0 / -"),
]
_PAPER_TAU = {0.2: "80.3", 0.5: "80.7", 0.7: "80.7", 1.0: "72.7"}
TAU_ROWS = [Row(f"tau = {t}", "push_t_demos", "edited", _PT, f"{_PAPER_TAU[t]} / - | - / -")
            if t == 0.5 else
            Row(f"tau = {t}", f"push_t_tau{t}", "edited",
                f"more apply specs/push_t.yaml name=push_t_tau{t} edit.tau={t} {G5} {SEEDS} {NOPUB}", f"{_PAPER_TAU[t]} / - | - / -")
            for t in (0.2, 0.5, 0.7, 1.0)]
GAMMA_ROWS = [
    Row("gamma = 0.005 (the paper's)", "push_t_demos", "edited", _PT),
    Row("gamma = 0.02 (the spec's)", "push_t_gamma0.02", "edited",
        f"more apply specs/push_t.yaml name=push_t_gamma0.02 {SEEDS} {NOPUB}"),
]

# ------------------------------------------------------------------------------------- ManiSkill3 tasks
_PW = f"more apply specs/push_wall.yaml name=push_wall_demos {SEEDS} {NOPUB}"
_PW_CMP = f"more compare specs/push_wall.yaml name=push_wall_compare {SEEDS} --methods cpl,dynaguide"
WALL_ROWS = [
    Row("Original policy", "push_wall_demos", "base", _PW + BASE_ROWS, "37.0 / 38.0 | 74.0 / 74.0"),
    Row("MoRE (demos 30L + 30R, gamma 0.002)", "push_wall_demos", "edited", _PW,
        "80.7 / 80.7 | 80.7 / 80.7"),
    Row("CPL", "push_wall_compare", "compare:cpl", _PW_CMP, "50.7 / 58.7 | 53.0 / 61.3"),
    Row("DynaGuide", "push_wall_compare", "compare:dynaguide", _PW_CMP,
        "70.0 / 73.3 | 71.3 / 73.3"),
    _filtered("push_wall", ("left", "right"), 8000, NOPUB, "78.0 / 80.0 | 78.0 / 80.0"),
]
_ROUTES = ("L", "LG", "RG", "R")
_PP = f"more apply specs/push_pillars.yaml name=push_pillars_4to1 {SEEDS} {NOPUB}"
_PP_CMP = "more compare specs/push_pillars.yaml name=push_pillars_compare --methods cpl,dynaguide"
PILLARS_ROWS = [
    Row("Original policy", "push_pillars_4to1", "base", _PP + BASE_ROWS,
        "21.5 / 54.0 | 86.0 / 86.0"),
    Row("MoRE (demos 4 x 30, gamma 0.002)", "push_pillars_4to1", "edited", _PP,
        "72.3 / 96.0 | 80.7 / 99.3"),
    Row("CPL (1 training seed)", "push_pillars_compare", "compare:cpl", _PP_CMP,
        "49.5 / 62.7 | 57.0 / 70.7"),
    Row("DynaGuide (1 training seed)", "push_pillars_compare", "compare:dynaguide", _PP_CMP,
        "34.3 / 45.3 | 61.5 / 66.0"),
    _filtered("push_pillars", _ROUTES, 4000, NOPUB, "72.5 / 98.0 | 75.0 / 98.0"),
]
# the paper's Table 4 (its only multi-target Push-Pillars table) is for pi0.5: original -> MoRE SR, TCR
PILLARS_MULTI = [
    Row("4 -> 1", "push_pillars_4to1", "multi", _PP,
        "20.5 / 26.0 -> 59.0 / 74.0 | 82.0 -> 87.0 / 100.0"),
    Row("4 -> 2", "push_pillars_4to2", "multi",
        f"more apply specs/push_pillars.yaml name=push_pillars_4to2 'targets={{size: 2}}' {NOPUB}",
        "41.0 / 48.0 -> 70.3 / 76.0 | 82.0 -> 88.0 / 94.0"),
    Row("4 -> 3", "push_pillars_4to3", "multi",
        f"more apply specs/push_pillars.yaml name=push_pillars_4to3 'targets={{size: 3}}' {NOPUB}",
        "61.5 / 66.0 -> 72.0 / 76.0 | 82.0 -> 82.5 / 86.0"),
]

# --------------------------------------------------------------------------------------------- knife handover
_KNIFE_T = "'targets=[[handle_first],[blade_first]]'"
# the knife spec leaves the wider-start evaluation off (it would lengthen the README's first command): the rows turn
# it on
_WIDE = "'eval.robustness={split: eval_wide}'"
_KN = f"more apply specs/knife_handover.yaml name=knife_3seeds {SEEDS} {_KNIFE_T} {_WIDE} {NOPUB}"
# the paper's knife handover is on a real Franka (20 rollouts per target); ours is the MuJoCo scene, 50 per target
KNIFE_ROWS = [
    Row("Original policy", "knife_3seeds", "base", _KN + BASE_ROWS, "45.0 / 50.0 | 90.0 / 90.0"),
    Row("MoRE (40 + 40 demos, gamma 0.005)", "knife_3seeds", "edited", _KN,
        "70.0 / 80.0 | 85.0 / 95.0"),
    Row("CPL (one training seed, handle-first)", "knife_compare", "compare:cpl",
        f"more compare specs/knife_handover.yaml name=knife_compare {_WIDE} --methods cpl"),
    Row("DynaGuide (guided flow sampling)", "knife_compare_dg3", "compare:dynaguide",
        f"more compare specs/knife_handover.yaml name=knife_compare_dg3 {SEEDS} {_KNIFE_T} {_WIDE} --methods dynaguide"),
    _filtered("knife_handover", ("handle_first", "blade_first"), 6000, NOPUB, None, backbone="pi05"),
]


@dataclass
class Cells:
    """A row's numbers read from its record(s): per target (completed in S, completed, rollouts)."""

    per: dict[str, tuple[int, int, int]]
    reports: list[dict]
    latency: str = ""
    wall_s: float | None = None
    #: every target's rollouts from the wider starts (``eval.robustness``) pooled: (in S, completed, n)
    wide: tuple[int, int, int] | None = None

    @property
    def pooled(self) -> tuple[int, int, int]:
        return tuple(sum(v[i] for v in self.per.values()) for i in range(3))


def _counts(d) -> tuple[int, int, int]:
    return int(d["completed_in_target"]), int(d["completed"]), int(d["n"])


def _pooled_counts(rates: list | None) -> tuple[int, int, int] | None:
    """(in S, completed, n) of several rate rows together; None when there are none or one is missing."""
    if not rates or any(x is None for x in rates):
        return None
    return tuple(sum(_counts(x)[i] for x in rates) for i in range(3))


def _latency_of(lat: Latency | None) -> str:
    if not lat or lat.ratio is None:
        return ""
    arch = lat.architecture or {}
    fl = lat.flops or {}
    same = arch.get("same_network")
    tag = " (same network and FLOPs)" if same else (" (FLOPs x{:.2f})".format(fl["edited"] / fl["base"])
                                                   if "base" in fl and fl.get("base") else "")
    return f"{lat.ratio:.2f}{tag}"


def run_report(rep: dict) -> RunReport:
    """An apply record's report, read through the report model."""
    return RunReport.model_validate(rep)


def cells(row: Row) -> Cells | None:
    """The row's numbers, or None if a record it needs is missing."""
    names = row.src if isinstance(row.src, list) else [row.src]
    reps = [report(n) for n in names]
    if any(r is None for r in reps):
        return None
    if row.kind == "train":
        per = {label: _counts(m) for r in reps for label, m in r["metrics"]["targets"].items()}
        return Cells(per, reps, "", sum(r.get("wall_s", 0.0) for r in reps))
    if row.kind.startswith("compare:"):
        c = CompareReport.model_validate(reps[0])
        x = c.row(row.kind.split(":", 1)[1])
        if x is None:
            return None
        lat = f"{x.latency_ratio:.2f}" if x.latency_ratio else ""
        wide = list(x.per_target_robust.values()) if x.per_target_robust else None
        return Cells({k: _counts(v) for k, v in x.per_target.items()}, reps, lat, c.wall_s, _pooled_counts(wide))
    r = run_report(reps[0])
    kind = "base" if row.kind == "base" else "edited"
    per = {t.label: _counts(getattr(t, kind)) for t in r.targets}
    lat = "1.00" if kind == "base" else _latency_of(r.latency)
    return Cells(per, reps, lat, r.timing.get("total_s"), _pooled_counts([getattr(t, f"{kind}_robust")
                                                                          for t in r.targets]))


def _avg_max(values: list[float]) -> str:
    return f"{sum(values) / len(values):.1f} / {max(values):.1f}"


def _summary(c: Cells) -> tuple[str, str, str, str, str, str]:
    sr = [100.0 * v[0] / v[2] for v in c.per.values()]
    tcr = [100.0 * v[1] / v[2] for v in c.per.values()]
    ksr, ktcr, n = c.pooled
    per = ", ".join(f"{k} {rate(v[0], v[2])} / {rate(v[1], v[2])}" for k, v in c.per.items())
    ns = "/".join(str(x) for x in sorted({v[2] for v in c.per.values()}))
    return _avg_max(sr), _avg_max(tcr), rate(ksr, n), rate(ktcr, n), per, ns


def _record_names(row: Row) -> str:
    names = row.src if isinstance(row.src, list) else [row.src]
    return ", ".join(f"`{n}`" for n in names)


def table(rows, paper_label="paper") -> str:
    head = ("| method | SR Avg / Max | TCR Avg / Max | SR pooled (95 % CI) | TCR pooled (95 % CI) "
            "| wider starts: SR / TCR pooled (95 % CI) | per target SR / TCR (95 % CI) | rollouts per target "
            "| latency vs base | code | run time |")
    sep = "|---|---|---|---|---|---|---|---|---|---|---|"
    paper = any(row.paper for row in rows)
    if paper:
        head += f" {paper_label} SR | {paper_label} TCR |"
        sep += "---|---|"
    lines, notes = [head, sep], []
    for row in rows:
        c = cells(row)
        if c is None:
            line = f"| {row.name} | not run | | | | | | | | no record | |"
        else:
            sr, tcr, psr, ptcr, per, ns = _summary(c)
            code = "; ".join(dict.fromkeys(code_cell(r, notes, row.name) for r in c.reports))
            wide = f"{rate(c.wide[0], c.wide[2])} / {rate(c.wide[1], c.wide[2])}" if c.wide else "not run"
            line = (f"| {row.name} | {sr} | {tcr} | {psr} | {ptcr} | {wide} | {per} | {ns} | {c.latency} | {code} "
                    f"| {minutes(c.wall_s)} |")
        if paper:
            p = (row.paper or "- | -").split(" | ")
            line += f" {p[0]} | {p[1]} |"
        lines.append(line)
    notes = list(dict.fromkeys(notes))
    return "\n".join(lines + ([""] + notes if notes else []) + findings(rows) + settings_note(rows) + _commands(rows))


def _paper_avg(row: Row, part: int) -> float | None:
    if not row.paper:
        return None
    try:
        return float(row.paper.split(" | ")[part].split(" / ")[0].split(" -> ")[-1])
    except (ValueError, IndexError):
        return None


def findings(rows) -> list[str]:
    """Sentences that follow from the records: each row against the table's original policy (pooled SR and
    TCR with their intervals) and against the paper's Avg, only where both numbers exist."""
    base = next((cells(r) for r in rows if r.kind == "base"), None)
    out = []
    for row in rows:
        c = cells(row)
        if c is None or row.kind == "base":
            continue
        ksr, ktcr, n = c.pooled
        lo, hi = wilson_interval(ksr, n)
        parts = []
        if base is not None:
            bsr, btcr, bn = base.pooled
            blo, bhi = wilson_interval(bsr, bn)
            rel = ("higher than" if lo > bhi else "lower than" if hi < blo else "not distinguishable from")
            parts.append(f"SR {100 * ksr / n:.1f} is {rel} the original's {100 * bsr / bn:.1f} "
                         f"(95 % intervals {'disjoint' if rel != 'not distinguishable from' else 'overlapping'})")
            tlo, thi = wilson_interval(ktcr, n)
            btlo, bthi = wilson_interval(btcr, bn)
            d = 100 * ktcr / n - 100 * btcr / bn
            trel = "lower" if thi < btlo else "higher" if tlo > bthi else "within the intervals of"
            parts.append(f"TCR {100 * ktcr / n:.1f} vs {100 * btcr / bn:.1f} ({d:+.1f} points, "
                         + (f"{trel} the original's)" if trel.startswith("within") else f"{trel}, intervals disjoint)"))
        p = _paper_avg(row, 0)
        if p is not None:
            where = "inside" if lo <= p <= hi else ("above" if p > hi else "below")
            parts.append(f"the paper's SR Avg {p:.1f} lies {where} our pooled interval ({lo:.1f}-{hi:.1f})")
        if parts:
            out.append(f"- {row.name}: " + "; ".join(parts) + ".")
    return ["", "What the records say (generated):", ""] + out if out else []


def multi_table(rows) -> str:
    """The paper's Table 4 form: one line per mode change K -> |S|, original and MoRE, Avg / Max over the sets S."""
    head = ("| mode change | sets S | original SR Avg / Max | original TCR pooled (95 % CI) | MoRE SR Avg / Max "
            "| MoRE SR pooled (95 % CI) | MoRE TCR Avg / Max | training seeds x rollouts | per set MoRE SR / TCR "
            "| code | run time | paper (pi0.5) SR, original -> MoRE | paper (pi0.5) TCR, original -> MoRE |")
    lines, notes = [head, "|---|---|---|---|---|---|---|---|---|---|---|---|---|"], []
    for row in rows:
        r = report(row.src)
        p = (row.paper or "- | -").split(" | ")
        if r is None:
            lines.append(f"| {row.name} | not run | | | | | | | | no record | | {p[0]} | {p[1]} |")
            continue
        b = cells(Row(row.name, row.src, "base", row.cmd))
        e = cells(Row(row.name, row.src, "edited", row.cmd))
        bsr, _, _, btcr, _, _ = _summary(b)
        esr, etcr, epsr, _, _, _ = _summary(e)
        per = ", ".join(f"{k} {100 * v[0] / v[2]:.1f}/{100 * v[1] / v[2]:.1f}" for k, v in e.per.items())
        rr = run_report(r)
        seeds = len(rr.targets[0].edited.per_seed) or "?"
        lines.append(f"| {row.name} | {len(e.per)} | {bsr} | {btcr} | {esr} | {epsr} | {etcr} | {seeds} x "
                     f"{rr.eval.seeds} | {per} | {code_cell(r, notes, row.name)} | {minutes(e.wall_s)} "
                     f"| {p[0]} | {p[1]} |")
    notes = list(dict.fromkeys(notes))
    return "\n".join(lines + ([""] + notes if notes else []) + _commands(rows))


def _commands(rows) -> list[str]:
    return ["", "Commands (each writes its record to `results/records/`):", ""] + [
        f"- {row.name}: `{row.cmd} --record {_record_arg(row)}`"
        + (" (its original-policy rollouts)" if row.kind == "base" else "") for row in rows]


def _record_arg(row: Row) -> str:
    """The record name(s) of a row as the shell writes them: ``prefix_{a,b}`` for the per-target records."""
    if isinstance(row.src, str):
        return row.src
    import os

    prefix = os.path.commonprefix(list(row.src))
    prefix = prefix[: prefix.rindex("_") + 1] if "_" in prefix else ""
    return prefix + "{" + ",".join(x[len(prefix):] for x in row.src) + "}"


def blocks() -> list:
    """The generated blocks of docs/results.md: (marker, heading written before the block when it is new, its
    tables as (title, markdown)), read from the runs' reports now."""
    return [
        ("push_t", "", [
            ("Push-T (Diffusion Policy, 2 -> 1, targets left and right)", table(PUSH_T_ROWS)),
            ("Ablations (Push-T, editing from demonstrations, gamma 0.005)", table(ABLATION_ROWS, "paper (Quadruped)")),
            ("Gate threshold tau (Push-T, editing from demonstrations, gamma 0.005)",
             table(TAU_ROWS, "paper (Push-Wall, gamma 0.002)")),
            ("Redirect weight gamma (Push-T, editing from demonstrations, tau 0.5)", table(GAMMA_ROWS)),
        ]),
        ("maniskill", "## ManiSkill3 tasks (generated)\n\n", [
            ("Push-Wall (Diffusion Policy, 2 -> 1, targets left and right)", table(WALL_ROWS)),
            ("Push-Pillars (Diffusion Policy, 4 -> 1, targets L, LG, RG, R)", table(PILLARS_ROWS)),
            ("Push-Pillars multi-target edits (Table 4 form, Diffusion Policy)", multi_table(PILLARS_MULTI)),
        ]),
        ("knife", "## Knife handover (generated)\n\n", [
            ("Knife handover (π0.5-architecture VLA, 2 -> 1, targets handle-first and blade-first)",
             table(KNIFE_ROWS, "paper (real robot; ours: sim analogue)")),
        ]),
    ]


def labeler_block() -> str:
    import labeler_agreement as la

    rows, notes, missing = [], [], []
    for task in la.DATASETS:
        r = report(la.record_name(task))
        if r is None:
            missing.append(task)
        else:
            rows.append(r)
    if not rows:
        return "not run (no record)"
    text = la.markdown(rows, rows[0]["per_mode"], rows[0]["threshold"])
    codes = [f"{r['task']} {code_cell(r, notes, r['task'])}" for r in rows]
    text += "\n\nCode of each record: " + ", ".join(codes) + "."
    if missing:
        text += " Not run (no record): " + ", ".join(missing) + "."
    return text + ("\n\n" + "\n".join(dict.fromkeys(notes)) if notes else "")


#: the record of the README's first command (`more apply`, the knife-handover spec)
README_RECORD = "readme_knife_handover"
README_CMD = f"more apply specs/knife_handover.yaml {NOPUB}"


def readme_block() -> str:
    r = report(README_RECORD)
    if r is None:
        return (f"The result of this command has no committed record yet (`{README_CMD} --record {README_RECORD}` "
                "makes it).")
    rr = run_report(r)
    t = rr.targets[0]
    b, e = t.base, t.edited
    notes: list[str] = []
    code = code_cell(r, notes, "this run")
    same = ((rr.latency.architecture if rr.latency else None) or {}).get("same_network")
    cost = ("at the base policy's inference cost (the same network, the same FLOPs per action chunk)" if same
            else "(the edited network differs from the base's: see the report)")
    text = (f"The result, from the committed record `results/records/{README_RECORD}.json` (commit {code}, "
            f"{b.n} new knife positions, {minutes(rr.timing.get('total_s'))} on "
            f"{rr.environment.get('cpus', '?')} CPU cores): {t.label.replace('_', '-')} in "
            f"{rate(b.completed_in_target, b.n)} % of the original policy's rollouts and "
            f"{rate(e.completed_in_target, e.n)} % of the edited policy's, task completion "
            f"{rate(b.completed, b.n)} % -> {rate(e.completed, e.n)} % (95 % Wilson intervals), {cost}.")
    return text + ("\n\n" + "\n".join(notes) if notes else "")


def zoo_block() -> str:
    """Every shipped entry with its recorded evaluations (`more zoo evaluate`), checked against the entry."""
    from more_framework.zoo.store import ZooStore

    store = ZooStore(ROOT / "zoo")
    # the record of each `more zoo evaluate --record` run holds the modules it imported: the precise staleness check
    used = {}
    for f in sorted((ROOT / "results" / "records").glob("*.json")):
        rec = report(f.stem) or {}
        if "zoo_evaluation" in rec and "modules_used" in rec:
            used[(rec["entry"], rec["zoo_evaluation"]["id"])] = rec["modules_used"]
    lines = ["| reference | kind | evaluation | rollouts | TCR (95 % CI) | modes of the rollouts | SR per single "
             "mode | code |", "|---|---|---|---|---|---|---|---|"]
    notes: list[str] = []
    for entry in store.list():
        kind = entry.provenance.get("kind", "?")
        evals = [x for x in store.evaluations(entry)]
        if not evals:
            lines.append(f"| `{entry.ref}` | {kind} | none recorded | | | | | |")
        for x in evals:
            if not x["ok"]:
                lines.append(f"| `{entry.ref}` | {kind} | `{x['id']}`: **{x['problem']}** | | | | | |")
                continue
            ev = dict(x["evaluation"])
            if (entry.ref, x["id"]) in used:
                ev.setdefault("modules_used", used[(entry.ref, x["id"])])
            modes = ", ".join(f"{m} {c}" for m, c in sorted(ev["modes"].items()))
            srs = ", ".join(f"{k} {v['sr']:.0f}" for k, v in ev["targets"].items())
            lines.append(f"| `{entry.ref}` | {kind} | `{x['id']}` | {ev['n']} | {rate(ev['completed'], ev['n'])} "
                         f"| {modes} | {srs} | {code_cell(ev, notes, entry.ref + ' ' + x['id'])} |")
    return "\n".join(lines + ([""] + list(dict.fromkeys(notes)) if notes else []))


def _command_of(prov: dict) -> str:
    """The command that made an entry, from its provenance (``more ...`` without the interpreter's path)."""
    argv = list((prov.get("environment") or {}).get("argv") or [])
    if not argv:
        return ""
    argv[0] = Path(argv[0]).name
    return "`" + " ".join(argv) + "`"


def _parameters(entry) -> str:
    """The entry's parameter count from its safetensors headers (no weights read)."""
    from more_framework.inspect import read_weights_header

    n = sum(t.numel for t in read_weights_header(entry.path)[0].values())
    return f"{n / 1e6:.2f} M" if n else ""


def _code_of(prov: dict) -> str:
    """The commit the entry's provenance names and when its fingerprint was taken."""
    code = prov.get("code") or {}
    commit = (code.get("git_commit") or "unknown")[:7]
    dirty = " (dirty tree)" if code.get("git_dirty") else ""
    if "files" not in code:  # entries published before fingerprints had one digest per file (and were taken at start)
        return f"{commit}{dirty} (old format: the commit only)"
    return f"{commit}{dirty} (at the run's start)"


def entries_block() -> str:
    """Every shipped entry: kind, what it is (its spec's description), size, the command and code that made it,
    and which of the repository's specs use it, all read from the store and the specs."""
    from omegaconf import OmegaConf

    from more_framework.zoo.store import ZooStore

    uses: dict[str, list[str]] = {}
    for spec in sorted((ROOT / "specs").glob("*.yaml")):
        ckpt = str(OmegaConf.select(OmegaConf.load(spec), "policy.checkpoint") or "")
        if ckpt.startswith("zoo:"):
            uses.setdefault(ckpt.removeprefix("zoo:"), []).append(f"`specs/{spec.name}`")
    lines = ["| reference | kind | what | parameters | made by | code | used by |", "|---|---|---|---|---|---|---|"]
    for entry in ZooStore(ROOT / "zoo").list():
        prov = entry.provenance
        what = ((prov.get("spec") or {}).get("description") or "").replace("|", "/")
        parent = (prov.get("parent") or {}).get("ref")
        what += f" (edit of `{parent}`)" if parent else ""
        lines.append(f"| `{entry.ref}` | {prov.get('kind', '?')} | {what} | {_parameters(entry)} | "
                     f"{_command_of(prov)} | {_code_of(prov)} | {', '.join(uses.get(entry.ref, [])) or '-'} |")
    return "\n".join(lines)


FAULT_SUITES = ("tests/test_reliability_outputs.py", "tests/test_reliability_checks.py")


def fault_tables() -> str:
    """The fault-injection figures, from the ``FAULTS`` tables of the fault suites (each key must be a test of
    its module, so a renamed or deleted test cannot keep its count)."""
    import ast

    per_category: dict[str, list] = {}
    rows = []
    for rel in FAULT_SUITES:
        tree = ast.parse((ROOT / rel).read_text())
        tests = {n.name for n in tree.body if isinstance(n, ast.FunctionDef) and n.name.startswith("test_")}
        faults = next(ast.literal_eval(n.value) for n in tree.body if isinstance(n, ast.Assign)
                      and any(getattr(t, "id", None) == "FAULTS" for t in n.targets))
        for test, cats in faults.items():
            if test not in tests:
                raise SystemExit(f"{rel}: FAULTS names {test}, which is not a test of that module")
            for cat, n in cats.items():
                per_category.setdefault(cat, [0, 0])
                per_category[cat][0] += n
                per_category[cat][1] += 1
            rows.append(f"| `{rel}::{test}` | " + ", ".join(f"{c}: {n}" for c, n in cats.items()) + " |")
    total = sum(v[0] for v in per_category.values())
    head = ["| fault | injected | tests |", "|---|---|---|"]
    head += [f"| {c} | {v[0]} | {v[1]} |" for c, v in sorted(per_category.items())]
    head += [f"| **all** | **{total}** | **{len(rows)}** |", ""]
    return "\n".join(head + ["| test | faults |", "|---|---|"] + rows)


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
            b, e, bw, ew = (_counts(x) for x in (t.base, t.edited, t.base_robust, t.edited_robust))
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


#: the `more tune` records (docs/method.md, "Choosing the edit's settings"): their choice, and which results rows
#: run it
TUNE_RECORDS = ["tune_push_t"]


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
    (k_a, n_a), (k_d, n_d) = [(c[1], c[2]) for c in (_pooled_counts([t.edited_robust for t in r.targets])
                                                      for r in runs)]
    kb, nb = _pooled_counts([t.base_robust for t in runs[0].targets])[1:]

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
        bw = _pooled_counts([t.base_robust for t in r.targets])
        ew = _pooled_counts([t.edited_robust for t in r.targets])
        if not ratios or bw is None or ew is None:
            lines.append(f"| `{name}` | no wider starts or no held-out history | | | {code_cell(rep, notes, name)} |")
            continue
        lines.append(f"| `{name}` | {len(ratios)} | x{sum(ratios) / len(ratios):.3f} (x{min(ratios):.3f}-"
                     f"x{max(ratios):.3f}) | {rate(bw[1], bw[2])} -> {rate(ew[1], ew[2])} | "
                     f"{code_cell(rep, notes, name)} |")
    notes = list(dict.fromkeys(notes))
    return "\n".join(lines + ([""] + notes if notes else []))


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


def gait_block() -> str:
    """The quadruped task's gait entries: training (env steps, wall time, chunks and the code each ran), the learning
    curve and the command tracking measured by ``gait/publish.py``, all from the entries' provenance."""
    from more_framework.zoo.store import ZooStore

    store = ZooStore(ROOT / "zoo")
    entries = [e for e in store.list() if e.provenance.get("kind") == "gait"]
    out = [] if entries else ["No gait entry yet (`python -m more_plugins.quadruped.gait.publish`, above).", ""]
    out += _gait_training_lines()
    for e in entries:
        p = e.provenance
        tr = p["training"]
        chunks = _chunk_codes(tr["chunks"])
        out += [f"**`{e.ref}`**: {tr['env_steps'] / 1e6:.1f} M environment steps in {tr['wall_s'] / 3600:.2f} h of "
                f"training on {p['environment'].get('cpus', '?')} CPU cores ({len(tr['chunks'])} chunk(s); code at each "
                f"chunk's start: {chunks}); published by code {(p['code'].get('git_commit') or '?')[:7]}"
                f"{' (dirty tree)' if p['code'].get('git_dirty') else ''}.", "",
                *_tracking_rows(p["metrics"]["tracking"])]
        out += _curve_lines(tr["curve"])
    return "\n".join(out).rstrip()


GAIT_TRAINING = ROOT / "results" / "training" / "go1_gait"


def _chunk_codes(chunks: list[dict]) -> str:
    """``1: abc1234, 2: def5678 (dirty tree)``: the code each training chunk started on."""
    return ", ".join(f"{c['chunk']}: {(c['code'].get('git_commit') or '?')[:7]}"
                     f"{' (dirty tree)' if c['code'].get('git_dirty') else ''}" for c in chunks)


def _tracking_rows(tracking: dict) -> list[str]:
    lines = ["| command set | commands | falls | planar velocity error (m/s): mean / median / p90 | standing still "
             "| yaw-rate error (rad/s): mean / median / p90 | standing still |", "|---|---|---|---|---|---|---|"]
    for name, sm in tracking.items():
        v, w, still = sm["v_err"], sm["yaw_rate_err"], sm["standing_still"]
        lines.append(f"| {name} | {sm['n']} | {sm['falls']} | {v['mean']:.3f} / {v['median']:.3f} / {v['p90']:.3f} "
                     f"| {still['v_err']:.3f} | {w['mean']:.3f} / {w['median']:.3f} / {w['p90']:.3f} "
                     f"| {still['yaw_rate_err']:.3f} |")
    return lines


def _gait_training_lines() -> list[str]:
    """The committed training state of the gait (results/training/go1_gait): where it is, and the tracking reports
    made on exports of it."""
    if not (GAIT_TRAINING / "params.json").is_file():
        return []
    params = json.loads((GAIT_TRAINING / "params.json").read_text())
    chunks = [json.loads(x) for x in (GAIT_TRAINING / "chunks.jsonl").read_text().splitlines() if x.strip()]
    curve = [json.loads(x) for x in (GAIT_TRAINING / "curve.jsonl").read_text().splitlines() if x.strip()]
    code = _chunk_codes(chunks)
    out = [f"**Training state** (`results/training/go1_gait/`): {params['env_steps'] / 1e6:.1f} M environment steps "
           f"in {params['wall_s'] / 3600:.2f} h, {params['chunks']} chunk(s) (code at each chunk's start: {code})."]
    for f in sorted(GAIT_TRAINING.glob("tracking_*.json")):
        rep = json.loads(f.read_text())
        c = rep["code"]
        out += ["", f"Tracking of an export at {rep['trained']['env_steps'] / 1e6:.1f} M steps (`{f.name}`, code "
                f"{(c.get('git_commit') or '?')[:7]}{' (dirty tree)' if c.get('git_dirty') else ''}):", "",
                *_tracking_rows({k: v["summary"] for k, v in rep["tracking"]["sets"].items()})]
    return out + _curve_lines(curve) + [""]


def _curve_lines(rows: list[dict]) -> list[str]:
    """Brax's evaluations of a gait run, one row each."""
    out = ["", "Learning curve (Brax's evaluation episodes, 1000 steps at most, with Playground's observation noise; "
           "the tracking columns are the per-step mean of Playground's tracking rewards, exp(-error^2 / 0.25) scaled "
           "by 1.0 for the planar velocity and 0.5 for the yaw rate, so at most 1.0 and 0.5):", "",
           "| env steps (M) | hours | episode reward | episode length | linear tracking / step | yaw tracking / step "
           "| env steps/s |", "|---|---|---|---|---|---|---|"]
    for r in (r for r in rows if "eval/episode_reward" in r):
        n = max(r.get("eval/avg_episode_length", 1.0), 1.0)
        sps = f"{r['training/sps']:.0f}" if "training/sps" in r else "-"
        out.append(f"| {r['env_steps'] / 1e6:.1f} | {r['wall_s'] / 3600:.2f} | {r['eval/episode_reward']:.2f} "
                   f"| {n:.0f} | {r.get('eval/episode_reward/tracking_lin_vel', 0.0) / n:.3f} "
                   f"| {r.get('eval/episode_reward/tracking_ang_vel', 0.0) / n:.3f} | {sps} |")
    return out


def documents() -> dict[Path, list[tuple[str, str, str]]]:
    """Every generated block: document -> [(marker, heading written before a new block, content)]."""
    results = [(marker, heading, "\n\n".join(f"### {title}\n\n{body}" for title, body in tables))
               for marker, heading, tables in blocks()]
    results.append(("labeler", "## Learned labeler: agreement with the geometry rule\n\n", labeler_block()))
    return {ROOT / "docs" / "results.md": results,
            ROOT / "README.md": [("readme", "", readme_block())],
            ROOT / "docs" / "zoo.md": [("entries", "", entries_block()),
                                       ("zoo", "## Evaluations of the shipped entries\n\n", zoo_block())],
            ROOT / "docs" / "reliability.md": [("faults", "", fault_tables())],
            ROOT / "docs" / "method.md": [("diagnostics", "", diagnostics_block()), ("tune", "", tune_block()),
                                          ("proxy", "", proxy_block()),
                                          ("edit_path", "", diagnostic_script_block("edit_path")),
                                          ("wide_failures", "", diagnostic_script_block("push_t_wide_failures")),
                                          ("anchor_rollouts", "", anchor_rollouts_block())],
            ROOT / "docs" / "pi05.md": [("pi05_memory", "", pi05_memory.memory_block())],
            ROOT / "docs" / "evaluation.md": [("offline", "", offline_block())],
            ROOT / "docs" / "tasks" / "quadruped.md": [("gait", "## The shipped gait\n\n", gait_block())]}


def rendered() -> dict[Path, str]:
    """The new text of every generated document (the results documents and the benchmark pages)."""
    import bench_render

    out = {}
    for doc, items in documents().items():
        text = doc.read_text()
        for marker, heading, content in items:
            begin, end = f"<!-- generated:{marker}:begin -->", f"<!-- generated:{marker}:end -->"
            text = replace_in_text(text, begin, end, f"{begin}\n\n{content}\n\n{end}", heading)
        out[doc] = text
    out.update(bench_render.rendered())
    return out


def main(argv: list[str] | None = None) -> int:
    import argparse

    ap = argparse.ArgumentParser(description="rewrite the generated tables from the committed run records")
    ap.add_argument("--check", action="store_true", help="write nothing; exit 1 if a document differs")
    a = ap.parse_args(argv)
    stale = []
    for path, text in rendered().items():
        old = path.read_text() if path.exists() else None
        if old == text:
            continue
        stale.append(path)
        if not a.check:
            path.write_text(text)
            print(f"updated {path.relative_to(ROOT)}")
    if a.check and stale:
        print("out of date with the records: " + ", ".join(str(p.relative_to(ROOT)) for p in stale)
              + "; run python scripts/results_table.py")
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
