"""The human-readable run report (``report.md``), written from the same dict as ``report.json``."""

from __future__ import annotations

from pathlib import Path


def _pct(x) -> str:
    return "-" if x is None else f"{x:.1f}"


def _ci(row: dict, key: str) -> str:
    """``92.3 [88.1, 95.2]``: a rate with its 95 % Wilson interval (the counts are in the row)."""
    ci = row.get(f"{key}_ci95")
    return _pct(row.get(key)) + (f" [{ci[0]:.1f}, {ci[1]:.1f}]" if ci else "")


def _pooled(s: dict) -> str:
    p = s.get("pooled")
    if not p:
        return "-"
    return f"SR {_ci(p, 'sr')}, TCR {_ci(p, 'tcr')} ({p['n']} rollouts)"


def _architecture_sentence(r: dict) -> str:
    """What the comparison of base and edited network showed; nothing is claimed that was not compared."""
    arch = (r.get("latency") or {}).get("architecture")
    if not arch:
        return "The base and edited networks were not compared in this run; no claim is made about them."
    if r.get("method_kind") == "steered":
        return (f"`{r['method']}` steers inference: the policy it returns runs a different inference path from the "
                "base policy's (see the FLOPs above).")
    if arch.get("same_network"):
        return ("The edited checkpoint is the base policy's network with other weights: the same type, state-dict "
                "keys, shapes and dtypes, and the same FLOPs per action chunk (compared in this run).")
    bad = [k.replace("same_", "").replace("_", " ") for k, v in arch.items() if k != "same_network" and not v]
    return "The edited checkpoint differs from the base policy's network: " + ", ".join(bad) + " differ."


def write_markdown(report: dict, path: Path) -> Path:
    r = report
    L = [f"# MoRE run `{r['name']}`", ""]
    if r.get("description"):
        L += [r["description"], ""]
    L += [
        f"- task: `{r['task']}` (modes: {', '.join(r['modes'])})",
        f"- base policy: `{r['base']['checkpoint']}` ({r['backbone']}; digest `{str(r['base'].get('digest'))[:16]}`, "
        "verified against its manifest before use, or computed when it has none: docs/reliability.md)",
        f"- editing data: {r['editing_data']['source']}, episodes {r['editing_data']['episodes']} "
        f"(train {r['editing_data']['train_episodes']}, held-out {r['editing_data']['val_episodes']})",
        f"- method: `{r['method']}` ({r['method_kind']}); labeler: `{r['labeler']}`; features: `{r['features']}`",
        f"- edit: gamma={r['settings']['edit']['gamma']}, tau={r['settings']['edit']['tau']}, "
        f"steps={r['settings']['edit']['steps']}, lr={r['settings']['edit']['lr']}, "
        f"retain={r['settings']['edit']['retain']}, redirect={r['settings']['edit']['redirect']}",
        f"- evaluation: {r['eval']['seeds']} held-out initial states per target, training seeds "
        f"{r['eval']['training_seeds']}",
        "",
        "## Results per target",
        "",
        "Rates in percent with 95 % Wilson intervals; the counts behind each are given beside it.",
        "",
        "| target S | base SR | base TCR | base rollouts | edited SR | edited TCR | edited rollouts (completed, in S) "
        "| SR per training seed |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for t in r["targets"]:
        b, e = t["base"], t["edited"]
        per = ", ".join(f"{s['sr']:.0f}" for s in e["per_seed"])
        L.append(f"| {t['label']} | {_ci(b, 'sr')} | {_ci(b, 'tcr')} | {b['n']} | {_ci(e, 'sr')} | {_ci(e, 'tcr')} | "
                 f"{e['n']} ({e.get('completed', '?')}, {e.get('completed_in_target', '?')}) | {per} |")
    s = r["summary"]
    L += ["", "Avg / Max over targets, and every target's rollouts pooled:", "",
          "| policy | SR avg / max | TCR avg / max | pooled |", "|---|---|---|---|",
          f"| original | {_pct(s['base']['sr']['avg'])} / {_pct(s['base']['sr']['max'])} | "
          f"{_pct(s['base']['tcr']['avg'])} / {_pct(s['base']['tcr']['max'])} | {_pooled(s['base'])} |",
          f"| {r['method']} | {_pct(s['edited']['sr']['avg'])} / {_pct(s['edited']['sr']['max'])} | "
          f"{_pct(s['edited']['tcr']['avg'])} / {_pct(s['edited']['tcr']['max'])} | {_pooled(s['edited'])} |", ""]
    lat = r.get("latency")
    if lat:
        L += ["## Inference latency", "",
              f"One `predict_action_chunk` call (batch 1), median of {lat['repeats']} interleaved calls: base "
              f"{lat['base_ms']:.2f} ms, edited {lat['edited_ms']:.2f} ms, ratio **{lat['ratio']:.3f}** "
              + (f"(CPU time of the calls: {lat['cpu_ratio']:.3f}) " if "cpu_ratio" in lat else "")
              + "(median of per-round ratios).", "", _architecture_sentence(r), ""]
        fl = lat.get("flops") or {}
        if "base" in fl:
            L += [f"FLOPs of one action chunk (batch 1, exact count): base {fl['base'] / 1e6:.2f} M, edited "
                  f"{fl['edited'] / 1e6:.2f} M (ratio {fl['edited'] / max(fl['base'], 1):.3f}).", ""]
    if r.get("method") == "more":
        L += ["## Classifier and edit", "", "| training seed | classifier held-out acc | target | best edit step | "
              "held-out loss | edit wall s |", "|---|---|---|---|---|---|"]
        for t in r["targets"]:
            for ps in t["edited"]["per_seed"]:
                c = r["prepare"][str(ps["training_seed"])]["classifier"]
                L.append(f"| {ps['training_seed']} | {100 * c['val_accuracy']:.1f}% | {t['label']} | "
                         f"{ps['edit']['best_step']} | {ps['edit']['best_val_loss']:.4f} | "
                         f"{ps['edit']['wall_s']:.0f} |")
        L += [""]
    else:
        L += [f"Method `{r['method']}` ({r['method_kind']}).", ""]
    art = r.get("artifacts", {})
    if art.get("plot"):
        L += ["## Rollouts", "", f"![rollouts]({Path(art['plot']).name})", ""]
    for name, img in art.get("frames", {}).items():
        L += [f"Camera frames ({name}), before and after the edit:", "", f"![{name}]({Path(img).name})", ""]
    if art.get("rerun"):
        L += [f"Rerun recording: `{art['rerun']}` (open with `rerun {Path(art['rerun']).name}`).", ""]
    pub = [t for t in r["targets"] if t.get("zoo_entry")]
    if pub:
        L += ["## Published", ""] + [f"- {t['label']}: `{t['zoo_entry']}`" for t in pub] + [""]
    L += [f"Wall time: {r['timing']['total_s']:.0f} s.", ""]
    path.write_text("\n".join(L))
    return path
