"""Write the results tables of docs/results.md from the reports of the runs named below.

Each row names the command that produces its report; run the commands (scripts/results_push_t.sh runs them all),
then `python scripts/results_table.py` rewrites the generated block of docs/results.md.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from doc_blocks import replace_block

ROOT = Path(__file__).resolve().parent.parent
BEGIN, END = "<!-- generated:push_t:begin -->", "<!-- generated:push_t:end -->"

# (row, report path, how to read it, command)
SEEDS = "eval.training_seeds=[0,1,2]"
G5 = "edit.gamma=0.005"  # the paper's setting; the spec's default is 0.02
PUSH_T_ROWS = [
    ("Original policy", "runs/push_t_demos/report.json", "base",
     f"more apply specs/push_t.yaml name=push_t_demos {G5} {SEEDS}  (its base-policy rows)"),
    ("MoRE (demos 40L + 56R, gamma 0.005 as in the paper)", "runs/push_t_demos/report.json", "edited",
     f"more apply specs/push_t.yaml name=push_t_demos {G5} {SEEDS}"),
    ("MoRE (demos 40L + 56R, gamma 0.02: the spec)", "runs/push_t_gamma0.02/report.json", "edited",
     f"more apply specs/push_t.yaml name=push_t_gamma0.02 {SEEDS}"),
    ("MoRE (rollouts)", "runs/push_t_rollouts3/report.json", "edited",
     f"more apply specs/push_t_rollouts.yaml name=push_t_rollouts3 {SEEDS}"),
    ("CPL (alpha 0.1, BC 25: the defaults)", "runs/push_t_compare_cpl/compare/compare.json", "compare:cpl",
     f"more compare specs/push_t.yaml name=push_t_compare_cpl {SEEDS} --methods cpl"),
    ("CPL (alpha 1, no BC: the first defaults)", "runs/push_t_compare/compare/compare.json", "compare:cpl",
     f"more compare specs/push_t.yaml name=push_t_compare {SEEDS} --methods cpl,dynaguide "
     "-o cpl.alpha=1 -o cpl.bc_coeff=0"),
    ("DynaGuide", "runs/push_t_compare/compare/compare.json", "compare:dynaguide",
     f"more compare specs/push_t.yaml name=push_t_compare {SEEDS} --methods cpl,dynaguide"),
    ("Filtered-retrain ref.", ["runs/train/push_t_dp_filtered_left/report.json",
                               "runs/train/push_t_dp_filtered_right/report.json"], "train",
     "more train specs/train/push_t_dp_base.yaml name=push_t_dp_filtered_{left,right} keep_modes=[{left,right}] "
     "targets=[[{left,right}]] training.steps=12000 publish.name=push_t/dp-filtered-{left,right}"),
]
ABLATION_ROWS = [
    ("MoRE (full)", "runs/push_t_demos/report.json", "edited",
     f"more apply specs/push_t.yaml name=push_t_demos {G5} {SEEDS}"),
    ("retain only", "runs/push_t_retain_only/report.json", "edited",
     f"more apply specs/push_t.yaml name=push_t_retain_only edit.redirect=false {G5} {SEEDS}"),
    ("redirect only", "runs/push_t_redirect_only/report.json", "edited",
     f"more apply specs/push_t.yaml name=push_t_redirect_only edit.retain=false {G5} {SEEDS}"),
]
TAU_ROWS = [(f"tau = {t}", f"runs/push_t_tau{t}/report.json" if t != 0.5 else "runs/push_t_demos/report.json",
             "edited", f"more apply specs/push_t.yaml name=push_t_tau{t} edit.tau={t} {G5} {SEEDS}"
             if t != 0.5 else f"more apply specs/push_t.yaml name=push_t_demos {G5} {SEEDS}")
            for t in (0.2, 0.5, 0.7, 1.0)]
GAMMA_ROWS = [
    ("gamma = 0.005 (the paper's)", "runs/push_t_demos/report.json", "edited",
     f"more apply specs/push_t.yaml name=push_t_demos {G5} {SEEDS}"),
    ("gamma = 0.02 (the spec's)", "runs/push_t_gamma0.02/report.json", "edited",
     f"more apply specs/push_t.yaml name=push_t_gamma0.02 {SEEDS}"),
]

PAPER = {
    "Original policy": "50.0 / 54.0 | 100.0 / 100.0",
    "MoRE (demos 40L + 56R, gamma 0.005 as in the paper)": "98.3 / 100.0 | 98.7 / 100.0",
    "MoRE (demos 40L + 56R, gamma 0.02: the spec)": "98.3 / 100.0 | 98.7 / 100.0",
    "MoRE (rollouts)": "88.0 / 98.0 | 88.0 / 98.0",
    "CPL (alpha 0.1, BC 25: the defaults)": "90.3 / 96.0 | 94.0 / 100.0",
    "CPL (alpha 1, no BC: the first defaults)": "90.3 / 96.0 | 94.0 / 100.0",
    "DynaGuide": "49.7 / 52.7 | 100.0 / 100.0",
    "Filtered-retrain ref.": "100.0 / 100.0 | 100.0 / 100.0",
}


# the paper ran its ablations on other tasks: retain/redirect-only on the Quadruped, the tau sweep on Push-Wall
PAPER_ABLATIONS = {"MoRE (full)": "84.3 / 95.3 | 84.7 / -", "retain only": "49.0 / - | 100.0 / -",
                   "redirect only": "27.0 / - | 53.0 / -"}
PAPER_TAU = {"tau = 0.2": "80.3 / - | - / -", "tau = 0.5": "80.7 / - | - / -", "tau = 0.7": "80.7 / - | - / -",
             "tau = 1.0": "72.7 / - | - / -"}


# ------------------------------------------------------------------------------------- ManiSkill3 tasks
MS_BEGIN, MS_END = "<!-- generated:maniskill:begin -->", "<!-- generated:maniskill:end -->"
NOPUB = "publish.enabled=false"
WALL_ROWS = [
    ("Original policy", "runs/push_wall_demos/report.json", "base",
     f"more apply specs/push_wall.yaml name=push_wall_demos {SEEDS} {NOPUB}  (its base-policy rows)"),
    ("MoRE (demos 30L + 30R, gamma 0.002)", "runs/push_wall_demos/report.json", "edited",
     f"more apply specs/push_wall.yaml name=push_wall_demos {SEEDS} {NOPUB}"),
    ("CPL (1 training seed)", "runs/push_wall_compare_cpl/compare/compare.json", "compare:cpl",
     "more compare specs/push_wall.yaml name=push_wall_compare_cpl --methods cpl"),
    ("DynaGuide", "runs/push_wall_compare/compare/compare.json", "compare:dynaguide",
     f"more compare specs/push_wall.yaml name=push_wall_compare {SEEDS} --methods cpl,dynaguide"),
    ("Filtered-retrain ref.", ["runs/train/push_wall_dp_filtered_left/report.json",
                               "runs/train/push_wall_dp_filtered_right/report.json"], "train",
     "more train specs/train/push_wall_dp_base.yaml name=push_wall_dp_filtered_{left,right} keep_modes=[{left,right}] "
     f"targets=[[{{left,right}}]] training.steps=8000 {NOPUB}"),
]
PAPER_WALL = {
    "Original policy": "37.0 / 38.0 | 74.0 / 74.0",
    "MoRE (demos 30L + 30R, gamma 0.002)": "80.7 / 80.7 | 80.7 / 80.7",
    "CPL (1 training seed)": "50.7 / 58.7 | 53.0 / 61.3",
    "DynaGuide": "70.0 / 73.3 | 71.3 / 73.3",
    "Filtered-retrain ref.": "78.0 / 80.0 | 78.0 / 80.0",
}
_ROUTES = ("L", "LG", "RG", "R")
PILLARS_ROWS = [
    ("Original policy", "runs/push_pillars_4to1/report.json", "base",
     f"more apply specs/push_pillars.yaml name=push_pillars_4to1 {SEEDS} {NOPUB}  (its base-policy rows)"),
    ("MoRE (demos 4 x 30, gamma 0.002)", "runs/push_pillars_4to1/report.json", "edited",
     f"more apply specs/push_pillars.yaml name=push_pillars_4to1 {SEEDS} {NOPUB}"),
    ("CPL", "runs/push_pillars_compare/compare/compare.json", "compare:cpl",
     f"more compare specs/push_pillars.yaml name=push_pillars_compare {SEEDS} --methods cpl,dynaguide"),
    ("DynaGuide", "runs/push_pillars_compare/compare/compare.json", "compare:dynaguide",
     f"more compare specs/push_pillars.yaml name=push_pillars_compare {SEEDS} --methods cpl,dynaguide"),
    ("Filtered-retrain ref.", [f"runs/train/push_pillars_dp_filtered_{m}/report.json" for m in _ROUTES], "train",
     "more train specs/train/push_pillars_dp_base.yaml name=push_pillars_dp_filtered_{L,LG,RG,R} "
     f"keep_modes=[{{L,LG,RG,R}}] targets=[[{{L,LG,RG,R}}]] training.steps=4000 {NOPUB}"),
]
PAPER_PILLARS = {
    "Original policy": "21.5 / 54.0 | 86.0 / 86.0",
    "MoRE (demos 4 x 30, gamma 0.002)": "72.3 / 96.0 | 80.7 / 99.3",
    "CPL": "49.5 / 62.7 | 57.0 / 70.7",
    "DynaGuide": "34.3 / 45.3 | 61.5 / 66.0",
    "Filtered-retrain ref.": "72.5 / 98.0 | 75.0 / 98.0",
}
# the paper's Table 4 (its only multi-target Push-Pillars table) is for pi0.5: original -> MoRE SR, TCR
PILLARS_MULTI = [
    ("4 -> 1", "runs/push_pillars_4to1/report.json", f"more apply specs/push_pillars.yaml name=push_pillars_4to1 "
     f"{SEEDS} {NOPUB}", "20.5 / 26.0 -> 59.0 / 74.0 | 82.0 -> 87.0 / 100.0"),
    ("4 -> 2", "runs/push_pillars_4to2/report.json", "more apply specs/push_pillars.yaml name=push_pillars_4to2 "
     f"'targets={{size: 2}}' {NOPUB}", "41.0 / 48.0 -> 70.3 / 76.0 | 82.0 -> 88.0 / 94.0"),
    ("4 -> 3", "runs/push_pillars_4to3/report.json", "more apply specs/push_pillars.yaml name=push_pillars_4to3 "
     f"'targets={{size: 3}}' {NOPUB}", "61.5 / 66.0 -> 72.0 / 76.0 | 82.0 -> 82.5 / 86.0"),
]


KN_BEGIN, KN_END = "<!-- generated:knife:begin -->", "<!-- generated:knife:end -->"
_KNIFE_T = "'targets=[[handle_first],[blade_first]]'"
KNIFE_ROWS = [
    ("Original policy", "runs/knife_3seeds/report.json", "base",
     f"more apply specs/knife_handover.yaml name=knife_3seeds {SEEDS} {_KNIFE_T} {NOPUB}  (its base-policy rows)"),
    ("MoRE (40 + 40 demos, gamma 0.005)", "runs/knife_3seeds/report.json", "edited",
     f"more apply specs/knife_handover.yaml name=knife_3seeds {SEEDS} {_KNIFE_T} {NOPUB}"),
    ("CPL (one training seed, handle-first)", "runs/knife_compare/compare/compare.json", "compare:cpl",
     "more compare specs/knife_handover.yaml name=knife_compare --methods cpl"),
]
# the paper's knife handover is on a real Franka (20 rollouts per target); ours is the MuJoCo scene, 50 per target
PAPER_KNIFE = {
    "Original policy": "45.0 / 50.0 | 90.0 / 90.0",
    "MoRE (40 + 40 demos, gamma 0.005)": "70.0 / 80.0 | 85.0 / 95.0",
}


def multi_table(rows) -> str:
    """The paper's Table 4 form: one line per mode change K -> |S|, original and MoRE, Avg / Max over the sets S."""
    head = ("| mode change | sets S | original SR Avg / Max | original TCR | MoRE SR Avg / Max | MoRE TCR Avg / Max "
            "| training seeds x rollouts | per set MoRE SR/TCR | paper (pi0.5) SR, original -> MoRE | paper (pi0.5) TCR, original -> MoRE |")
    lines = [head, "|---|---|---|---|---|---|---|---|---|---|"]
    for name, src, _, paper in rows:
        r = _load(src)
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
    lines += ["", "Commands:", ""] + [f"- {name}: `{cmd}`" for name, _, cmd, _ in rows]
    return "\n".join(lines)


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


def table(rows, paper=None, paper_label="paper") -> str:
    head = "| method | SR Avg / Max | TCR Avg / Max | per target SR/TCR | rollouts per target | latency vs base |"
    sep = "|---|---|---|---|---|---|"
    if paper:
        head += f" {paper_label} SR | {paper_label} TCR |"
        sep += "---|---|"
    lines = [head, sep]
    for name, src, kind, _ in rows:
        sr, tcr, cells, n = _fmt(_row(kind, src))
        line = f"| {name} | {sr} | {tcr} | {cells} | {n} | {_latency(kind, src)} |"
        if paper:
            p = paper.get(name, "- | -").split(" | ")
            line += f" {p[0]} | {p[1]} |"
        lines.append(line)
    lines += ["", "Commands:", ""] + [f"- {name}: `{cmd}`" for name, _, _, cmd in rows]
    return "\n".join(lines)


def main() -> int:
    block = "\n\n".join([
        BEGIN,
        "### Push-T (Diffusion Policy, 2 -> 1, targets left and right)\n\n" + table(PUSH_T_ROWS, PAPER),
        "### Ablations (Push-T, editing from demonstrations, gamma 0.005)\n\n"
        + table(ABLATION_ROWS, PAPER_ABLATIONS, "paper (Quadruped)"),
        "### Gate threshold tau (Push-T, editing from demonstrations, gamma 0.005)\n\n"
        + table(TAU_ROWS, PAPER_TAU, "paper (Push-Wall, gamma 0.002)"),
        "### Redirect weight gamma (Push-T, editing from demonstrations, tau 0.5)\n\n" + table(GAMMA_ROWS),
        END,
    ])
    replace_block(ROOT / "docs" / "results.md", BEGIN, END, block)
    ms = "\n\n".join([
        MS_BEGIN,
        "### Push-Wall (Diffusion Policy, 2 -> 1, targets left and right)\n\n" + table(WALL_ROWS, PAPER_WALL),
        "### Push-Pillars (Diffusion Policy, 4 -> 1, targets L, LG, RG, R)\n\n" + table(PILLARS_ROWS, PAPER_PILLARS),
        "### Push-Pillars multi-target edits (Table 4 form, Diffusion Policy)\n\n" + multi_table(PILLARS_MULTI),
        MS_END,
    ])
    replace_block(ROOT / "docs" / "results.md", MS_BEGIN, MS_END, ms, heading="## ManiSkill3 tasks (generated)\n\n")
    kn = "\n\n".join([
        KN_BEGIN,
        "### Knife handover (π0.5-architecture VLA, 2 -> 1, targets handle-first and blade-first)\n\n"
        + table(KNIFE_ROWS, PAPER_KNIFE, "paper (real robot)"),
        KN_END,
    ])
    replace_block(ROOT / "docs" / "results.md", KN_BEGIN, KN_END, kn, heading="## Knife handover (generated)\n\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
