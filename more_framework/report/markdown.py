"""The human-readable run report (``report.md``), written from the same :class:`~.model.RunReport` as
``report.json``. Nothing here knows a method: the method's own part is the ``method_section`` it contributed
(``EditMethod.report_section``)."""

from __future__ import annotations

from pathlib import Path

from ..eval.metrics import wilson_interval
from .model import Rates, RunReport, SummaryRow


def _pct(x) -> str:
    return "-" if x is None else f"{x:.1f}"


def _ci(row: Rates, key: str) -> str:
    """``92.3 [88.1, 95.2]``: a rate with its 95 % Wilson interval (the counts are in the row)."""
    ci = row.get(f"{key}_ci95")
    return _pct(row.get(key)) + (f" [{ci[0]:.1f}, {ci[1]:.1f}]" if ci else "")


def _pooled(s: SummaryRow) -> str:
    p = s.pooled
    if not p:
        return "-"
    return f"SR {_ci(p, 'sr')}, TCR {_ci(p, 'tcr')} ({p.n} rollouts)"


def _architecture_sentence(r: RunReport) -> str:
    """What the comparison of base and edited network showed; nothing is claimed that was not compared."""
    arch = r.latency.architecture if r.latency else None
    if not arch:
        return "The base and edited networks were not compared in this run; no claim is made about them."
    if r.method_kind == "steered":
        return (f"`{r.method}` steers inference: the policy it returns runs a different inference path from the "
                "base policy's (see the FLOPs above).")
    if arch.get("same_network"):
        return ("The edited checkpoint is the base policy's network with other weights: the same type, state-dict "
                "keys, shapes and dtypes, and the same FLOPs per action chunk (compared in this run).")
    bad = [k.replace("same_", "").replace("_", " ") for k, v in arch.items() if k != "same_network" and not v]
    return "The edited checkpoint differs from the base policy's network: " + ", ".join(bad) + " differ."


def header(r: RunReport) -> list[str]:
    """Title, description and what the run was: task, base, data, method, evaluation."""
    d = r.editing_data or {}
    L = [f"# Run `{r.name}`: `{r.method}`", ""]
    if r.description:
        L += [r.description, ""]
    return L + [
        f"- task: `{r.task}` (modes: {', '.join(r.modes)})",
        f"- base policy: `{r.base.checkpoint}` ({r.backbone}; digest `{str(r.base.digest)[:16]}`, "
        "verified against its manifest before use, or computed when it has none: docs/reliability.md)",
        f"- editing data: {d.get('source')}, episodes {d.get('episodes')} "
        f"(train {d.get('train_episodes')}, held-out {d.get('val_episodes')})",
        f"- method: `{r.method}` ({r.method_kind}); labeler: `{r.labeler}`; features: `{r.features}`",
        f"- evaluation: {r.eval.seeds} held-out initial states per target, training seeds {r.eval.training_seeds}"
        + (f"; wider starts: {r.eval.robustness['seeds']} of split `{r.eval.robustness['split']}`"
           if r.eval.robustness else ""),
        ""]


def _seed_sr(s: Rates) -> str:
    """One training seed's SR with its 95 % interval: ``92 [81-97]``."""
    ci = s.get("sr_ci95")
    if ci is None and s.completed_in_target is not None and s.n:
        ci = list(wilson_interval(s.completed_in_target, s.n))
    return f"{s.sr:.0f}" + (f" [{ci[0]:.0f}-{ci[1]:.0f}]" if ci else "")


def targets_table(r: RunReport) -> list[str]:
    """Base and edited SR / TCR per target, with intervals, counts and the SR of each training seed."""
    L = ["## Results per target", "",
         "Rates in percent with 95 % Wilson intervals; the counts behind each are given beside it.", "",
         "| target S | base SR | base TCR | base rollouts | edited SR | edited TCR | edited rollouts (completed, in S) "
         "| SR per training seed |",
         "|---|---|---|---|---|---|---|---|"]
    for t in r.targets:
        b, e = t.base, t.edited
        per = ", ".join(_seed_sr(s) for s in e.per_seed)
        done = "?" if e.completed is None else e.completed
        in_s = "?" if e.completed_in_target is None else e.completed_in_target
        L.append(f"| {t.label} | {_ci(b, 'sr')} | {_ci(b, 'tcr')} | {b.n} | {_ci(e, 'sr')} | {_ci(e, 'tcr')} | "
                 f"{e.n} ({done}, {in_s}) | {per} |")
    return L


def robustness_table(r: RunReport) -> list[str]:
    """The same policies on the wider starts of ``eval.robustness`` (nothing when the run had none)."""
    rows = [t for t in r.targets if t.base_robust is not None and t.edited_robust is not None]
    if not rows:
        return []
    rb = r.eval.robustness or {}
    L = ["", f"## Wider starts (`{rb.get('split', '?')}`)", "",
         f"The same policies from {rb.get('seeds', '?')} other starts per training seed (reset seeds from "
         f"{rb.get('seed_start', '?')}) of the task's wider split: competence beyond the evaluation's starts.", "",
         "| target S | base SR | base TCR | edited SR | edited TCR | edited TCR - base TCR | rollouts |",
         "|---|---|---|---|---|---|---|"]
    for t in rows:
        b, e = t.base_robust, t.edited_robust
        L.append(f"| {t.label} | {_ci(b, 'sr')} | {_ci(b, 'tcr')} | {_ci(e, 'sr')} | {_ci(e, 'tcr')} | "
                 f"{e.tcr - b.tcr:+.1f} | {b.n} / {e.n} |")
    return L


def summary_table(r: RunReport) -> list[str]:
    """Avg / Max over the targets and the pooled rates, original and edited."""
    s = r.summary

    def row(name: str, x: SummaryRow) -> str:
        return (f"| {name} | {_pct(x.sr.avg)} / {_pct(x.sr.max)} | {_pct(x.tcr.avg)} / {_pct(x.tcr.max)} | "
                f"{_pooled(x)} |")

    return ["", "Avg / Max over targets, and every target's rollouts pooled:", "",
            "| policy | SR avg / max | TCR avg / max | pooled |", "|---|---|---|---|",
            row("original", s.base), row(r.method, s.edited), ""]


def latency_section(r: RunReport) -> list[str]:
    """The inference latency of base and edited policy, what their networks' comparison showed, their FLOPs."""
    lat = r.latency
    if not lat or lat.ratio is None:
        return []
    L = ["## Inference latency", "",
         f"One `predict_action_chunk` call (batch 1), median of {lat.repeats} interleaved calls: base "
         f"{lat.base_ms:.2f} ms, edited {lat.edited_ms:.2f} ms, ratio **{lat.ratio:.3f}** "
         + (f"(CPU time of the calls: {lat.cpu_ratio:.3f}) " if lat.cpu_ratio is not None else "")
         + "(median of per-round ratios).", "", _architecture_sentence(r), ""]
    fl = lat.flops or {}
    if "base" in fl:
        L += [f"FLOPs of one action chunk (batch 1, exact count): base {fl['base'] / 1e6:.2f} M, edited "
              f"{fl['edited'] / 1e6:.2f} M (ratio {fl['edited'] / max(fl['base'], 1):.3f}).", ""]
    return L


def method_part(r: RunReport) -> list[str]:
    """What the method contributed (``EditMethod.report_section``), or a line naming it."""
    if r.method_section is not None:
        return list(r.method_section)
    return [f"Method `{r.method}` ({r.method_kind}).", ""]


def artifacts_section(r: RunReport) -> list[str]:
    """The pictures, the recording and the zoo entries published."""
    art = r.artifacts or {}
    L = []
    if art.get("plot"):
        L += ["## Rollouts", "", f"![rollouts]({Path(art['plot']).name})", ""]
    for name, img in art.get("frames", {}).items():
        L += [f"Camera frames ({name}), before and after the edit:", "", f"![{name}]({Path(img).name})", ""]
    if art.get("rerun"):
        L += [f"Rerun recording: `{art['rerun']}` (open with `rerun {Path(art['rerun']).name}`).", ""]
    pub = [t for t in r.targets if t.zoo_entry]
    if pub:
        L += ["## Published", ""] + [f"- {t.label}: `{t.zoo_entry}`" for t in pub] + [""]
    return L


def render_markdown(report: RunReport | dict) -> str:
    r = report if isinstance(report, RunReport) else RunReport.model_validate(report)
    L = (header(r) + targets_table(r) + robustness_table(r) + summary_table(r) + latency_section(r) + method_part(r)
         + artifacts_section(r) + [f"Wall time: {r.timing['total_s']:.0f} s.", ""])
    return "\n".join(L)


def write_markdown(report: RunReport | dict, path: Path) -> Path:
    """``report.md`` of a run (a report dict, as read from ``report.json``, is read through the model)."""
    path.write_text(render_markdown(report))
    return path


def failure_markdown(rep: RunReport) -> str:
    """``report.md`` of a failed run: the error and each target evaluated before it."""
    L = [f"# Run `{rep.name}`: FAILED", "", f"The run failed during {rep.failed.stage}:", "",
         f"    {rep.failed.error}", "", f"- base policy: `{rep.base.checkpoint}` ({rep.backbone})",
         f"- method: `{rep.method}`", "", "## Completed before the failure", ""]
    if rep.completed:
        L += ["Rates in percent with 95 % Wilson intervals.", "",
              "| target S | training seed | edited SR | edited TCR | rollouts | zoo entry |", "|---|---|---|---|---|---|"]
        for d in rep.completed:
            e = d.edited
            L.append(f"| {d.label} | {d.training_seed} | {_ci(e, 'sr')} | {_ci(e, 'tcr')} | {e.n} | "
                     f"{d.zoo_entry or '-'} |")
    else:
        L.append("No target was edited and evaluated.")
    return "\n".join(L + [""])
