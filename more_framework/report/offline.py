"""The report of an offline (open-loop) ``more apply`` run: :class:`OfflineReport` (``report.json``) and its
markdown. It says in its first line that no closed-loop rollout was run, and never shows a success rate."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from pydantic import Field

from .model import Failure, Latency, ReportModel, RunHeader

OPEN_LOOP = ("Open-loop estimate: no rollout was run. The numbers are what a mode classifier, trained on the base "
             "policy's features and then frozen, says of each policy's outputs on the held-out editing episodes; they "
             "are not success rates. See docs/evaluation.md, 'Offline evaluation', for how far they track closed-loop "
             "results.")


class OfflineTarget(ReportModel):
    target: list[str]
    label: str
    #: per training seed: :func:`more_framework.eval.offline.offline_scores`, the edit's info and wall time
    per_seed: list[dict[str, Any]] = Field(default_factory=list)
    zoo_entry: str | None = None


class OfflineReport(RunHeader):
    """``report.json`` of an offline run (written with the fields set, as every report: the engine sets ``kind`` and
    ``note``)."""

    kind: str = "offline"
    note: str = OPEN_LOOP
    eval: dict[str, Any] | None = None
    #: per training seed, the evaluation classifier's held-out accuracy and the method's prepare info
    classifier: dict[str, Any] = Field(default_factory=dict)
    prepare: dict[str, Any] = Field(default_factory=dict)
    targets: list[OfflineTarget] = Field(default_factory=list)
    latency: Latency | None = None
    timing: dict[str, float] = Field(default_factory=dict)
    artifacts: dict[str, Any] | None = None
    code: dict[str, Any] = Field(default_factory=dict)
    environment: dict[str, Any] = Field(default_factory=dict)
    started: str = ""
    loaded: dict[str, Any] = Field(default_factory=dict)
    spec: dict[str, Any] = Field(default_factory=dict)
    failed: Failure | None = None


def _rate(r: dict | None) -> str:
    if not r or not r.get("n"):
        return "-"
    lo, hi = r["ci95"]
    return f"{r['rate']:.1f} ({lo:.1f}-{hi:.1f}), {r['k']}/{r['n']}"


VIEWS = {"sampled": "sampled chunks (classified at diffusion step 0)",
         "features": "window features under the policy's weights (random noise)"}


def offline_markdown(report: OfflineReport) -> str:
    r = report
    lines = [f"# more apply, offline: {r.name}", "", f"**{r.note}**", ""]
    if r.failed is not None:
        lines += [f"**The run failed** during {r.failed.stage}: `{r.failed.error}`", ""]
    lines += [f"task `{r.task}`, backbone `{r.backbone}`, method `{r.method}`, base `{r.base.checkpoint if r.base else '?'}`",
              ""]
    if r.editing_data:
        lines += [f"Editing data: {r.editing_data.get('episodes')} episodes; held out: "
                  f"{r.editing_data.get('val_episodes')} ({r.editing_data.get('val_windows')} windows).", ""]
    for t in r.targets:
        lines += [f"## S = {{{', '.join(t.target)}}}", ""]
        for s in t.per_seed:
            sc = s["scores"]
            lines += [f"Training seed {s['training_seed']}. In S means a classifier probability of S of at least "
                      "0.5; an episode counts when most of its windows are in S. Rates in %, 95 % Wilson interval, "
                      "count.", "",
                      "| view | measure | base | edited |", "|---|---|---|---|"]
            for view in sc["views"]:
                for m, what in (("redirected_episodes", "undesired-mode episodes put in S"),
                                ("redirected_windows", "undesired-mode windows put in S"),
                                ("kept_episodes", "desired-mode episodes left in S"),
                                ("kept_windows", "desired-mode windows left in S")):
                    lines.append(f"| {VIEWS[view]} | {what} | {_rate(sc[view]['base'][m])} | "
                                 f"{_rate(sc[view]['edited'][m])} |")
            ini = sc.get("initial")
            if ini and ini.get("episodes"):
                share = {w: f"{ini[w]['share']:.1f} ({ini[w]['share_ci95'][0]:.1f}-{ini[w]['share_ci95'][1]:.1f})"
                         for w in ("base", "edited")}
                lines.append(f"| initial states: {VIEWS[ini['view']]}, {ini['draws']} draws at the first window of "
                             f"each of {ini['episodes']} held-out episodes | share of draws in S (95 % bootstrap over "
                             f"episodes) | {share['base']} | {share['edited']} |")
            rt = sc["retain"]
            if rt.get("ratio") is not None:
                lo, hi = rt["ratio_ci95"]
                lines.append(f"| BC loss | held-out desired-mode windows ({rt['windows']}) | {rt['base']:.4f} | "
                             f"{rt['edited']:.4f} (x{rt['ratio']:.3f}, 95 % bootstrap over {rt['episodes']} "
                             f"episodes {lo:.3f}-{hi:.3f}) |")
            lines += ["", "Per held-out episode: the classifier's mean mode distribution "
                      f"({VIEWS[sc['views'][0]]}), base -> edited.", "",
                      "| episode | recorded mode | windows | base | edited | initial state: draws in S, base -> edited |",
                      "|---|---|---|---|---|---|"]
            for e in sc["per_episode"]:
                dist = {w: ", ".join(f"{m} {100 * p:.0f}" for m, p in e[w].items()) for w in ("base", "edited")}
                src = e["source"] if e["source"] is not None else e["episode"]
                ini_e = e.get("initial_in_s")
                ini_c = f"{100 * ini_e['base']:.0f} -> {100 * ini_e['edited']:.0f} %" if ini_e else "-"
                lines.append(f"| {src} | {e['mode']} | {e['windows']} | {dist['base']} | {dist['edited']} | {ini_c} |")
            lines.append("")
        if t.zoo_entry:
            lines += [f"Published: `{t.zoo_entry}` (ready to deploy; evaluate it on the robot).", ""]
    if r.latency is not None and r.latency.architecture:
        a = r.latency.architecture
        same = "the same network as the base (state-dict keys, shapes, dtypes, FLOPs)" if a.get("same_network") \
            else f"not the base's network ({a})"
        lines += [f"Edited checkpoint: {same}; latency ratio {r.latency.ratio:.2f}.", ""]
    return "\n".join(lines) + "\n"


def write_offline(out: Path, report: OfflineReport, atomic_write) -> tuple[Path, Path]:
    jpath, mpath = out / "report.json", out / "report.md"
    report.artifacts = {**(report.artifacts or {}), "json": str(jpath), "markdown": str(mpath)}
    atomic_write(mpath, offline_markdown(report))
    atomic_write(jpath, report.to_json())
    return jpath, mpath
