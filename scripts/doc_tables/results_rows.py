"""The tables of docs/results.md: one row per setting, each naming the record it reads and the command that writes
it, with the paper's number beside it where it has one."""

from __future__ import annotations

from dataclasses import dataclass

from record_tables import code_cell, minutes, rate, report

from doc_tables.tune_notes import settings_note
from more_framework.eval.metrics import wilson_interval
from more_framework.report.model import CompareReport, Latency, RunReport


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
_PT = f"more apply specs/push_t.yaml name=push_t_demos {G5} {SEEDS} {NOPUB} runtime.threads=1"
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
                f"more apply specs/push_t.yaml name=push_t_tau{t} edit.tau={t} {G5} {SEEDS} {NOPUB} runtime.threads=1",
                f"{_PAPER_TAU[t]} / - | - / -")
            for t in (0.2, 0.5, 0.7, 1.0)]
GAMMA_ROWS = [
    Row("gamma = 0.005 (the paper's)", "push_t_demos", "edited", _PT),
    Row("gamma = 0.02 (the spec's)", "push_t_gamma0.02", "edited",
        f"more apply specs/push_t.yaml name=push_t_gamma0.02 {SEEDS} {NOPUB}"),
]

# the spec's edit and more tune's choice of edit.lr x edit.ema (tune_push_t_lr_ema), each from 200 wider starts per
# training seed: 1200 rollouts per policy, enough to resolve the 3-point criterion of docs/method.md
_W200 = "eval.robustness.seeds=200"
_PT_W200 = f"more apply specs/push_t.yaml name=push_t_wide200 {SEEDS} {_W200} {NOPUB} runtime.threads=1"
_PT_FRESH = (f"more apply specs/push_t.yaml name=push_t_interp0.5_fresh200 edit.interpolate=0.5 {SEEDS} {_W200} "
             f"eval.robustness.seed_start=600000 {NOPUB} runtime.threads=1")
WIDE200_ROWS = [
    Row("Original policy", "push_t_wide200", "base", _PT_W200),
    Row("MoRE (the spec: gamma 0.02)", "push_t_wide200", "edited", _PT_W200),
    Row("MoRE + EMA of the edited weights (edit.ema=0.999: more tune's choice of lr x EMA; beyond the paper)",
        "push_t_ema_wide200", "edited",
        f"more apply specs/push_t.yaml name=push_t_ema_wide200 edit.ema=0.999 {SEEDS} {_W200} {NOPUB} "
        "runtime.threads=1"),
    Row("MoRE, redirect only where the mode is decided (edit.redirect_until_step=50: the geometry rule's window; "
        "beyond the paper)", "push_t_redirect50_wide200", "edited",
        f"more apply specs/push_t.yaml name=push_t_redirect50_wide200 edit.redirect_until_step=50 {SEEDS} {_W200} "
        f"{NOPUB}"),
    Row("MoRE + anchor to the base (edit.anchor=1, its weight fixed before any run; beyond the paper)",
        "push_t_anchor1_wide200", "edited",
        f"more apply specs/push_t.yaml name=push_t_anchor1_wide200 edit.anchor=1.0 {SEEDS} {_W200} {NOPUB} "
        "runtime.threads=1"),
    Row("MoRE + anchor to the base, redirect only before step 50 (edit.anchor=1, edit.redirect_until_step=50; "
        "beyond the paper)", "push_t_anchor1_redirect50_wide200", "edited",
        f"more apply specs/push_t.yaml name=push_t_anchor1_redirect50_wide200 edit.anchor=1.0 "
        f"edit.redirect_until_step=50 {SEEDS} {_W200} {NOPUB} runtime.threads=1"),
    Row("MoRE editing only the UNet's FiLM projections (runtime.trainable=film: 14 % of the weights; beyond the "
        "paper)", "push_t_film_wide200", "edited",
        f"more apply specs/push_t.yaml name=push_t_film_wide200 runtime.trainable=film {SEEDS} {_W200} {NOPUB}"),
    Row("MoRE at a third of the learning rate (edit.lr=3e-5: the smaller of more tune's two; beyond the paper)",
        "push_t_lr3e-5_wide200", "edited",
        f"more apply specs/push_t.yaml name=push_t_lr3e-5_wide200 edit.lr=3e-5 {SEEDS} {_W200} {NOPUB}"),
    Row("MoRE on every demonstration of the dataset (150 + 150: the retain term sees as many finishing pushes as the "
        "base's training did; beyond the paper)", "push_t_all_demos_wide200", "edited",
        f"more apply specs/push_t.yaml name=push_t_all_demos_wide200 data.per_mode.left=150 data.per_mode.right=150 "
        f"{SEEDS} {_W200} {NOPUB}"),
    Row("MoRE halfway from the base to the edit in weight space (edit.interpolate=0.5: WiSE-FT's interpolation, its "
        "factor fixed before the run; beyond the paper)", "push_t_interp0.5_wide200", "edited",
        f"more apply specs/push_t.yaml name=push_t_interp0.5_wide200 edit.interpolate=0.5 {SEEDS} {_W200} {NOPUB}"),
    Row("Original policy, 200 fresh wider starts per seed (reset seeds from 600000)", "push_t_interp0.5_fresh200",
        "base", _PT_FRESH),
    Row("MoRE halfway to the edit (edit.interpolate=0.5), 200 fresh wider starts per seed (reset seeds from 600000: "
        "the confirmation on starts never used before)", "push_t_interp0.5_fresh200", "edited", _PT_FRESH),
    Row("MoRE, interpolation factor chosen by the held-out editing loss (edit.interpolate=[0.25,0.5,0.75,1.0]; beyond "
        "the paper)", "push_t_interp_auto_wide200", "edited",
        "more apply specs/push_t.yaml name=push_t_interp_auto_wide200 edit.interpolate=[0.25,0.5,0.75,1.0] "
        f"{SEEDS} {_W200} {NOPUB}"),
]

# ------------------------------------------------------------------------------------- ManiSkill3 tasks
_PW = f"more apply specs/push_wall.yaml name=push_wall_demos {SEEDS} {NOPUB}"
_PW_CMP = f"more compare specs/push_wall.yaml name=push_wall_compare {SEEDS} --methods cpl,dynaguide"
WALL_ROWS = [
    Row("Original policy", "push_wall_demos", "base", _PW + BASE_ROWS, "37.0 / 38.0 | 74.0 / 74.0"),
    Row("MoRE (demos 30L + 30R, gamma 0.002)", "push_wall_demos", "edited", _PW,
        "80.7 / 80.7 | 80.7 / 80.7"),
    Row("MoRE (gamma 0.01: more tune's choice from 0.002 / 0.005 / 0.01 / 0.02, scored at the held-out initial "
        "states)", "push_wall_tuned", "edited",
        f"more apply specs/push_wall.yaml name=push_wall_tuned edit.gamma=0.01 {SEEDS} {NOPUB} runtime.threads=1"),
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


def rate_counts(d) -> tuple[int, int, int]:
    """(in S, completed, n) of one rate row."""
    return int(d["completed_in_target"]), int(d["completed"]), int(d["n"])


def pooled_counts(rates: list | None) -> tuple[int, int, int] | None:
    """(in S, completed, n) of several rate rows together; None when there are none or one is missing."""
    if not rates or any(x is None for x in rates):
        return None
    return tuple(sum(rate_counts(x)[i] for x in rates) for i in range(3))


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
        per = {label: rate_counts(m) for r in reps for label, m in r["metrics"]["targets"].items()}
        return Cells(per, reps, "", sum(r.get("wall_s", 0.0) for r in reps))
    if row.kind.startswith("compare:"):
        c = CompareReport.model_validate(reps[0])
        x = c.row(row.kind.split(":", 1)[1])
        if x is None:
            return None
        lat = f"{x.latency_ratio:.2f}" if x.latency_ratio else ""
        wide = list(x.per_target_robust.values()) if x.per_target_robust else None
        return Cells({k: rate_counts(v) for k, v in x.per_target.items()}, reps, lat, c.wall_s, pooled_counts(wide))
    r = run_report(reps[0])
    kind = "base" if row.kind == "base" else "edited"
    per = {t.label: rate_counts(getattr(t, kind)) for t in r.targets}
    lat = "1.00" if kind == "base" else _latency_of(r.latency)
    return Cells(per, reps, lat, r.timing.get("total_s"), pooled_counts([getattr(t, f"{kind}_robust")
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
            ("Wider starts, 200 per training seed (Push-T, editing from demonstrations)", table(WIDE200_ROWS)),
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
