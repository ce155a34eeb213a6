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
    ("CPL", "runs/push_t_compare/compare/compare.json", "compare:cpl",
     f"more compare specs/push_t.yaml name=push_t_compare {SEEDS} --methods cpl,dynaguide"),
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
    "CPL": "90.3 / 96.0 | 94.0 / 100.0",
    "DynaGuide": "49.7 / 52.7 | 100.0 / 100.0",
    "Filtered-retrain ref.": "100.0 / 100.0 | 100.0 / 100.0",
}


# the paper ran its ablations on other tasks: retain/redirect-only on the Quadruped, the tau sweep on Push-Wall
PAPER_ABLATIONS = {"MoRE (full)": "84.3 / 95.3 | 84.7 / -", "retain only": "49.0 / - | 100.0 / -",
                   "redirect only": "27.0 / - | 53.0 / -"}
PAPER_TAU = {"tau = 0.2": "80.3 / - | - / -", "tau = 0.5": "80.7 / - | - / -", "tau = 0.7": "80.7 / - | - / -",
             "tau = 1.0": "72.7 / - | - / -"}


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
    return 0


if __name__ == "__main__":
    sys.exit(main())
