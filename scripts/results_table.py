"""Write the results tables of docs/results.md from the reports of the runs named below.

Each row names the command that produces its report; run the commands (scripts/results_push_t.sh runs them all),
then `python scripts/results_table.py` rewrites the generated block of docs/results.md.
"""

from __future__ import annotations

import json
import sys
from dataclasses import dataclass
from pathlib import Path

from doc_blocks import replace_block

ROOT = Path(__file__).resolve().parent.parent

@dataclass(frozen=True)
class Row:
    """One line of a results table: the report it reads, how to read it, the command that writes that report, and
    the paper's number for the same setting ("SR Avg / Max | TCR Avg / Max"), where it has one."""

    name: str
    src: str | list[str]  # report.json / compare.json, or the per-target reports of filtered retrains
    kind: str  # "base" / "edited" rows of an apply report, "compare:METHOD", or "train"
    cmd: str
    paper: str | None = None


SEEDS = "eval.training_seeds=[0,1,2]"
G5 = "edit.gamma=0.005"  # the paper's setting; the spec's default is 0.02
NOPUB = "publish.enabled=false"
BASE_ROWS = "  (its base-policy rows)"


def _filtered(task: str, modes: tuple[str, ...], steps: int, extra: str, paper: str | None,
              backbone: str = "dp") -> Row:
    """The filtered-retrain reference: one `more train` of the base recipe per desired mode, on that mode only."""
    m = "{" + ",".join(modes) + "}"
    cmd = (f"more train specs/train/{task}_{backbone}_base.yaml name={task}_{backbone}_filtered_{m} keep_modes=[{m}] "
           f"targets=[[{m}]] training.steps={steps} {extra}")
    return Row("Filtered-retrain ref.", [f"runs/train/{task}_{backbone}_filtered_{x}/report.json" for x in modes],
               "train", cmd, paper)


# ------------------------------------------------------------------------------------------------------ Push-T
_PT = f"more apply specs/push_t.yaml name=push_t_demos {G5} {SEEDS}"
_PT_MORE = "98.3 / 100.0 | 98.7 / 100.0"
_PT_CPL = "90.3 / 96.0 | 94.0 / 100.0"
PUSH_T_ROWS = [
    Row("Original policy", "runs/push_t_demos/report.json", "base", _PT + BASE_ROWS, "50.0 / 54.0 | 100.0 / 100.0"),
    Row("MoRE (demos 40L + 56R, gamma 0.005 as in the paper)", "runs/push_t_demos/report.json", "edited", _PT,
        _PT_MORE),
    Row("MoRE (demos 40L + 56R, gamma 0.02: the spec)", "runs/push_t_gamma0.02/report.json", "edited",
        f"more apply specs/push_t.yaml name=push_t_gamma0.02 {SEEDS}", _PT_MORE),
    Row("MoRE (rollouts)", "runs/push_t_rollouts3/report.json", "edited",
        f"more apply specs/push_t_rollouts.yaml name=push_t_rollouts3 {SEEDS}", "88.0 / 98.0 | 88.0 / 98.0"),
    Row("CPL (alpha 0.1, BC 25: the defaults)", "runs/push_t_compare_cpl/compare/compare.json", "compare:cpl",
        f"more compare specs/push_t.yaml name=push_t_compare_cpl {SEEDS} --methods cpl", _PT_CPL),
    Row("CPL (alpha 1, no BC: the first defaults)", "runs/push_t_compare/compare/compare.json", "compare:cpl",
        f"more compare specs/push_t.yaml name=push_t_compare {SEEDS} --methods cpl,dynaguide "
        "-o cpl.alpha=1 -o cpl.bc_coeff=0", _PT_CPL),
    Row("DynaGuide", "runs/push_t_compare/compare/compare.json", "compare:dynaguide",
        f"more compare specs/push_t.yaml name=push_t_compare {SEEDS} --methods cpl,dynaguide",
        "49.7 / 52.7 | 100.0 / 100.0"),
    _filtered("push_t", ("left", "right"), 12000, "publish.name=push_t/dp-filtered-{left,right}",
              "100.0 / 100.0 | 100.0 / 100.0"),
]
# the paper ran its ablations on other tasks: retain/redirect-only on the Quadruped, the tau sweep on Push-Wall
ABLATION_ROWS = [
    Row("MoRE (full)", "runs/push_t_demos/report.json", "edited", _PT, "84.3 / 95.3 | 84.7 / -"),
    Row("retain only", "runs/push_t_retain_only/report.json", "edited",
        f"more apply specs/push_t.yaml name=push_t_retain_only edit.redirect=false {G5} {SEEDS}", "49.0 / - | 100.0 / -"),
    Row("redirect only", "runs/push_t_redirect_only/report.json", "edited",
        f"more apply specs/push_t.yaml name=push_t_redirect_only edit.retain=false {G5} {SEEDS}",
        "27.0 / - | 53.0 / -"),
]
_PAPER_TAU = {0.2: "80.3", 0.5: "80.7", 0.7: "80.7", 1.0: "72.7"}
TAU_ROWS = [Row(f"tau = {t}", "runs/push_t_demos/report.json", "edited", _PT, f"{_PAPER_TAU[t]} / - | - / -")
            if t == 0.5 else
            Row(f"tau = {t}", f"runs/push_t_tau{t}/report.json", "edited",
                f"more apply specs/push_t.yaml name=push_t_tau{t} edit.tau={t} {G5} {SEEDS}", f"{_PAPER_TAU[t]} / - | - / -")
            for t in (0.2, 0.5, 0.7, 1.0)]
GAMMA_ROWS = [
    Row("gamma = 0.005 (the paper's)", "runs/push_t_demos/report.json", "edited", _PT),
    Row("gamma = 0.02 (the spec's)", "runs/push_t_gamma0.02/report.json", "edited",
        f"more apply specs/push_t.yaml name=push_t_gamma0.02 {SEEDS}"),
]

# ------------------------------------------------------------------------------------- ManiSkill3 tasks
_PW = f"more apply specs/push_wall.yaml name=push_wall_demos {SEEDS} {NOPUB}"
_PW_CMP = f"more compare specs/push_wall.yaml name=push_wall_compare {SEEDS} --methods cpl,dynaguide"
WALL_ROWS = [
    Row("Original policy", "runs/push_wall_demos/report.json", "base", _PW + BASE_ROWS, "37.0 / 38.0 | 74.0 / 74.0"),
    Row("MoRE (demos 30L + 30R, gamma 0.002)", "runs/push_wall_demos/report.json", "edited", _PW,
        "80.7 / 80.7 | 80.7 / 80.7"),
    Row("CPL", "runs/push_wall_compare/compare/compare.json", "compare:cpl", _PW_CMP, "50.7 / 58.7 | 53.0 / 61.3"),
    Row("DynaGuide", "runs/push_wall_compare/compare/compare.json", "compare:dynaguide", _PW_CMP,
        "70.0 / 73.3 | 71.3 / 73.3"),
    _filtered("push_wall", ("left", "right"), 8000, NOPUB, "78.0 / 80.0 | 78.0 / 80.0"),
]
_ROUTES = ("L", "LG", "RG", "R")
_PP = f"more apply specs/push_pillars.yaml name=push_pillars_4to1 {SEEDS} {NOPUB}"
_PP_CMP = "more compare specs/push_pillars.yaml name=push_pillars_compare --methods cpl,dynaguide"
PILLARS_ROWS = [
    Row("Original policy", "runs/push_pillars_4to1/report.json", "base", _PP + BASE_ROWS,
        "21.5 / 54.0 | 86.0 / 86.0"),
    Row("MoRE (demos 4 x 30, gamma 0.002)", "runs/push_pillars_4to1/report.json", "edited", _PP,
        "72.3 / 96.0 | 80.7 / 99.3"),
    Row("CPL (1 training seed)", "runs/push_pillars_compare/compare/compare.json", "compare:cpl", _PP_CMP,
        "49.5 / 62.7 | 57.0 / 70.7"),
    Row("DynaGuide (1 training seed)", "runs/push_pillars_compare/compare/compare.json", "compare:dynaguide", _PP_CMP,
        "34.3 / 45.3 | 61.5 / 66.0"),
    _filtered("push_pillars", _ROUTES, 4000, NOPUB, "72.5 / 98.0 | 75.0 / 98.0"),
]
# the paper's Table 4 (its only multi-target Push-Pillars table) is for pi0.5: original -> MoRE SR, TCR
PILLARS_MULTI = [
    Row("4 -> 1", "runs/push_pillars_4to1/report.json", "multi", _PP,
        "20.5 / 26.0 -> 59.0 / 74.0 | 82.0 -> 87.0 / 100.0"),
    Row("4 -> 2", "runs/push_pillars_4to2/report.json", "multi",
        f"more apply specs/push_pillars.yaml name=push_pillars_4to2 'targets={{size: 2}}' {NOPUB}",
        "41.0 / 48.0 -> 70.3 / 76.0 | 82.0 -> 88.0 / 94.0"),
    Row("4 -> 3", "runs/push_pillars_4to3/report.json", "multi",
        f"more apply specs/push_pillars.yaml name=push_pillars_4to3 'targets={{size: 3}}' {NOPUB}",
        "61.5 / 66.0 -> 72.0 / 76.0 | 82.0 -> 82.5 / 86.0"),
]

# --------------------------------------------------------------------------------------------- knife handover
_KNIFE_T = "'targets=[[handle_first],[blade_first]]'"
_KN = f"more apply specs/knife_handover.yaml name=knife_3seeds {SEEDS} {_KNIFE_T} {NOPUB}"
# the paper's knife handover is on a real Franka (20 rollouts per target); ours is the MuJoCo scene, 50 per target
KNIFE_ROWS = [
    Row("Original policy", "runs/knife_3seeds/report.json", "base", _KN + BASE_ROWS, "45.0 / 50.0 | 90.0 / 90.0"),
    Row("MoRE (40 + 40 demos, gamma 0.005)", "runs/knife_3seeds/report.json", "edited", _KN,
        "70.0 / 80.0 | 85.0 / 95.0"),
    Row("CPL (one training seed, handle-first)", "runs/knife_compare/compare/compare.json", "compare:cpl",
        "more compare specs/knife_handover.yaml name=knife_compare --methods cpl"),
    Row("DynaGuide (guided flow sampling)", "runs/knife_compare_dg3/compare/compare.json", "compare:dynaguide",
        f"more compare specs/knife_handover.yaml name=knife_compare_dg3 {SEEDS} {_KNIFE_T} --methods dynaguide"),
    _filtered("knife_handover", ("handle_first", "blade_first"), 6000, NOPUB, None, backbone="pi05"),
]


def multi_table(rows) -> str:
    """The paper's Table 4 form: one line per mode change K -> |S|, original and MoRE, Avg / Max over the sets S."""
    head = ("| mode change | sets S | original SR Avg / Max | original TCR | MoRE SR Avg / Max | MoRE TCR Avg / Max "
            "| training seeds x rollouts | per set MoRE SR/TCR | paper (pi0.5) SR, original -> MoRE | paper (pi0.5) TCR, original -> MoRE |")
    lines = [head, "|---|---|---|---|---|---|---|---|---|---|"]
    for row in rows:
        name, paper = row.name, row.paper
        r = _load(row.src)
        if r is None:
            lines.append(f"| {name} | not run | | | | | | | {paper} |")
            continue
        base = {t["label"]: (t["base"]["sr"], t["base"]["tcr"], t["base"]["n"]) for t in r["targets"]}
        ed = {t["label"]: (t["edited"]["sr"], t["edited"]["tcr"], t["edited"]["n"]) for t in r["targets"]}
        bsr, btcr, _, _ = _fmt(base)
        esr, etcr, cells, n = _fmt(ed)
        seeds = len(r["targets"][0]["edited"].get("per_seed", [])) or "?"
        lines.append(f"| {name} | {len(ed)} | {bsr} | {btcr.split(' / ')[0]} | {esr} | {etcr} | {seeds} x 50 "
                     f"| {cells} | {paper} |")
    return "\n".join(lines + _commands(rows))


def _commands(rows) -> list[str]:
    return ["", "Commands:", ""] + [f"- {row.name}: `{row.cmd}`" for row in rows]


def _load(path):
        p = ROOT / path
        return json.loads(p.read_text()) if p.exists() else None


def _row(kind, src):
        """-> per-target {label: (sr, tcr, n)} or None if the report is missing."""
        if kind.startswith("compare:"):
            r = _load(src)
            if r is None:
                return None
            row = next((x for x in r["rows"] if x["method"] == kind.split(":", 1)[1]), None)
            if row is None:
                return None
            return {k: (v["sr"], v["tcr"], v["n"]) for k, v in row["per_target"].items()}
        if kind == "train":
            per = {}
            for p in src:
                r = _load(p)
                if r is None:
                    return None
                for label, m in r["metrics"]["targets"].items():
                    per[label] = (m["sr"], m["tcr"], m["n"])
            return per
        r = _load(src)
        if r is None:
            return None
        return {t["label"]: (t[kind]["sr"], t[kind]["tcr"], t[kind]["n"]) for t in r["targets"]}


def _fmt(per):
        if per is None:
            return "not run", "not run", "", ""
        sr = [v[0] for v in per.values()]
        tcr = [v[1] for v in per.values()]
        n = sorted({v[2] for v in per.values()})
        cells = ", ".join(f"{k} {v[0]:.1f}/{v[1]:.1f}" for k, v in per.items())
        return (f"{sum(sr) / len(sr):.1f} / {max(sr):.1f}", f"{sum(tcr) / len(tcr):.1f} / {max(tcr):.1f}",
                cells, "/".join(str(x) for x in n))


def _latency(kind, src):
        """Inference latency of the row's policy relative to the base policy, where measured."""
        if kind == "base":
            return "1.00"
        if isinstance(src, list):
            return "1.00 (same architecture)"
        r = _load(src)
        if r is None:
            return ""
        if kind.startswith("compare:"):
            row = next((x for x in r["rows"] if x["method"] == kind.split(":", 1)[1]), None)
            return f"{row['latency_ratio']:.2f}" if row and row.get("latency_ratio") else ""
        lat = r.get("latency")
        return f"{lat['ratio']:.2f}" if lat else ""


def table(rows, paper_label="paper") -> str:
        head = "| method | SR Avg / Max | TCR Avg / Max | per target SR/TCR | rollouts per target | latency vs base |"
        sep = "|---|---|---|---|---|---|"
        paper = any(row.paper for row in rows)
        if paper:
            head += f" {paper_label} SR | {paper_label} TCR |"
            sep += "---|---|"
        lines = [head, sep]
        for row in rows:
            sr, tcr, cells, n = _fmt(_row(row.kind, row.src))
            line = f"| {row.name} | {sr} | {tcr} | {cells} | {n} | {_latency(row.kind, row.src)} |"
            if paper:
                p = (row.paper or "- | -").split(" | ")
                line += f" {p[0]} | {p[1]} |"
            lines.append(line)
        return "\n".join(lines + _commands(rows))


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
             table(KNIFE_ROWS, "paper (real robot)")),
        ]),
    ]


def main() -> int:
    for marker, heading, tables in blocks():
        begin, end = f"<!-- generated:{marker}:begin -->", f"<!-- generated:{marker}:end -->"
        block = "\n\n".join([begin] + [f"### {title}\n\n{body}" for title, body in tables] + [end])
        replace_block(ROOT / "docs" / "results.md", begin, end, block, heading=heading)
    return 0


if __name__ == "__main__":
    sys.exit(main())
