"""``more compare``: several edit methods on the same base policy, editing data and evaluation seeds, in one table
of the paper's Table 1 form (SR / TCR Avg / Max), with inference latency relative to the base and edit wall time."""

from __future__ import annotations

import time
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from .engine import MethodRun, loaded_checkpoints, method_settings, prepare, run_method, write_atomic  # noqa: E402
from .eval.metrics import wilson_interval  # noqa: E402
from .plugin_api.interfaces import EditMethod  # noqa: E402
from .plugin_api.manager import default_registry  # noqa: E402
from .progress import console  # noqa: E402
from .report.model import AvgMax, BaseRef, CompareReport, CompareRow, Counts, Rates, SeedCounts, SeedResult  # noqa: E402
from .report.plots import plot_rollouts  # noqa: E402
from .resolve import create_method, resolve_spec  # noqa: E402
from .spec.loader import SpecError  # noqa: E402
from .spec.schema import EditSpec, target_label  # noqa: E402
from .zoo.provenance import plugin_fingerprints  # noqa: E402


def _counts(row: Rates) -> Counts:
    """SR / TCR of a pooled row with the rollout counts behind them."""
    out = {"sr": row.sr, "tcr": row.tcr, "n": row.n}
    for k in ("completed", "completed_in_target"):
        if k in row:
            out[k] = row[k]
    per_seed = row.get("per_seed")
    if "completed" not in row and per_seed:
        out["completed"] = sum(s.completed for s in per_seed)
        out["completed_in_target"] = sum(s.completed_in_target for s in per_seed)
    return Counts(**out)


def _seed_counts(s: SeedResult) -> SeedCounts:
    return SeedCounts(**{k: s[k] for k in ("training_seed", "n", "completed", "completed_in_target", "sr", "tcr",
                                           "modes") if k in s})


def _rate(v: Counts, key: str) -> str:
    """A per-target rate with its 95 % Wilson interval and the rollouts behind it."""
    if key not in v:
        return f"{v['sr' if key == 'completed_in_target' else 'tcr']:.1f}"
    lo, hi = wilson_interval(v[key], v.n)
    return f"{100 * v[key] / v.n:.1f} [{lo:.0f}, {hi:.0f}] (n {v.n})"


def _fmt(d: AvgMax) -> str:
    return f"{d.avg:.1f} / {d.max:.1f}"


#: the methods `more compare` runs without --methods (the default of its option in cli.py)
DEFAULT_METHODS = "more,cpl,dynaguide"


def parse_method_options(items: list[str]) -> dict[str, dict]:
    """``-o METHOD.KEY=VALUE`` strings (YAML values) as ``{method: {key: value}}``; ValueError on a malformed one."""
    import yaml

    opts: dict[str, dict] = {}
    for item in items:
        key, eq, value = item.partition("=")
        m, dot, k = key.partition(".")
        if not (eq and dot and m and k):
            raise ValueError(f"--option takes METHOD.KEY=VALUE, got {item!r}")
        opts.setdefault(m, {})[k] = yaml.safe_load(value)
    return opts


def create_methods(spec: EditSpec, methods: list[str], source: str = "<spec>",
                   method_options: dict[str, dict] | None = None) -> list[tuple[EditMethod, dict]]:
    """Every compared method with the options it is given (the spec's ``method.options`` for the spec's own
    method, then ``-o NAME.KEY=VALUE``), each validated by the method's options model; before any work."""
    reg = default_registry()
    created = []
    for name in methods:
        opts = dict(spec.method.options) if name == spec.method.name else {}
        given = (method_options or {}).get(name, {})
        opts.update(given)
        field = f"-o {name}" if given else "method.options"
        created.append((create_method(reg, spec.policy.backbone, name, opts, source, field="--methods",
                                      options_field=field), opts))
    problems = [p for method, _ in created for p in method.spec_problems(spec) or []]
    if problems:
        raise SpecError(source, problems)
    return created


def compare_methods(spec: EditSpec, methods: list[str], source: str = "<spec>",
                    method_options: dict[str, dict] | None = None, publish: bool = False) -> CompareReport:
    """``more compare``: each method on the same prepared base, data and seeds; ``compare/compare.json`` (the
    :class:`CompareReport`, returned with ``paths``), its markdown table and plots."""
    t0 = time.time()
    if publish and spec.publish.enabled and "{method}" not in spec.publish.name:
        raise ValueError(f"publish.name {spec.publish.name!r} has no {{method}}: `more compare --publish` would file "
                         "every method's checkpoint under one name; put {method} in the name")
    created = create_methods(spec, methods, source, method_options)
    p = prepare(spec, source, resolved=resolve_spec(spec, source=source, method_checks=False))
    try:
        # the compared methods' packages belong to the code fingerprint taken at the start (before any of them runs)
        p.code.setdefault("plugins", []).extend(plugin_fingerprints([m for m, _ in created]))
        runs: list[MethodRun] = []
        for m, _ in created:
            console.print(f"[bold]method {m.name}[/bold] ({m.kind})")
            runs.append(run_method(p, m, publish=publish))
        out = p.out / "compare"
        out.mkdir(parents=True, exist_ok=True)
        report = compare_report(p, spec, runs, created, time.time() - t0)
        write_atomic(out / "compare.json", report.to_json())
        _markdown(report, out / "compare.md")
        _bar_plot(report, out / "compare.png")
        _rollouts_plot(p, spec, runs, out / "rollouts.png")
        report.paths = {"json": str(out / "compare.json"), "markdown": str(out / "compare.md"),
                        "plot": str(out / "compare.png"), "rollouts": str(out / "rollouts.png")}
    finally:
        p.release()
    return report


def _with_robust(row: CompareRow, r: MethodRun, side: str) -> CompareRow:
    """``row`` with the ``side`` policy's per-target counts from the wider starts, when the run has them (the
    field stays unset otherwise, so a comparison without them is written as before)."""
    wide = {t.label: getattr(t, f"{side}_robust") for t in r.targets}
    if wide and all(v is not None for v in wide.values()):
        row.per_target_robust = {k: _counts(v) for k, v in wide.items()}
    return row


def _base_row(first: MethodRun) -> CompareRow:
    """The original policy's line: the base rates the first method's run measured."""
    return _with_robust(CompareRow(method="original policy", kind="-", sr=first.summary.base.sr,
                                   tcr=first.summary.base.tcr, latency_ratio=1.0, edit_s_per_target=0.0,
                                   per_target={t.label: _counts(t.base) for t in first.targets}), first, "base")


def _method_row(r: MethodRun, method: EditMethod, options: dict, spec: EditSpec) -> CompareRow:
    row = CompareRow(method=r.name, kind=r.kind, sr=r.summary.edited.sr, tcr=r.summary.edited.tcr,
                     latency_ratio=r.latency["ratio"] if r.latency else None,
                     latency_ms=r.latency["edited_ms"] if r.latency else None,
                     edit_s_per_target=r.timing["edit_s_per_target"], options=dict(options),
                     per_target={t.label: _counts(t.edited) for t in r.targets},
                     per_seed={t.label: [_seed_counts(s) for s in t.edited.per_seed] for t in r.targets},
                     settings=method_settings(method, spec))
    return _with_robust(row, r, "edited")


def compare_report(p, spec: EditSpec, runs: list[MethodRun], created: list[tuple[EditMethod, dict]],
                   wall_s: float) -> CompareReport:
    """The comparison's report: one row for the original policy and one per method."""
    rows = ([_base_row(runs[0])] if runs else []) + [_method_row(r, m, o, spec) for r, (m, o) in zip(runs, created)]
    base_sr = AvgMax(avg=runs[0].summary.base.sr.avg, max=runs[0].summary.base.sr.max) if runs else None
    return CompareReport(
        name=spec.name, task=p.resolved.task.name, backbone=p.resolved.backbone.name,
        targets=[target_label(t) for t in spec.target_sets()], eval_seeds=spec.eval.seeds,
        training_seeds=list(spec.eval.training_seeds), rows=rows, base_sr=base_sr,
        base_latency_ms=runs[0].latency["base_ms"] if runs and runs[0].latency else None, wall_s=wall_s,
        editing_data=p.data.summary, base=BaseRef(checkpoint=p.resolved.base_ref, digest=p.resolved.base_digest),
        code=p.code, environment=p.environment, started=p.started, loaded=loaded_checkpoints(p.resolved),
        spec=p.spec_dict)


def _rollouts_plot(p, spec: EditSpec, runs: list[MethodRun], path: Path) -> None:
    """The first target's rollouts, the original policy's and each method's."""
    panels = [("original policy", p.base_eps, p.base_modes)]
    first = spec.target_sets()[0]
    panels += [(f"{r.name} -> {target_label(first)}", *r.edited_eps[first]) for r in runs]
    plot_rollouts(p.resolved.task, panels, list(spec.modes), path)


def _markdown(rep: CompareReport, path: Path) -> None:
    L = [f"# Method comparison `{rep.name}`", "",
         f"Task `{rep.task}`, backbone `{rep.backbone}`, targets {', '.join(rep.targets)}; "
         f"{rep.eval_seeds} held-out initial states per target, training seeds {rep.training_seeds}.", "",
         "| method | kind | SR Avg / Max | TCR Avg / Max | latency vs base | edit s / target "
         "| per target SR / TCR [95 % Wilson interval] (rollouts) |",
         "|---|---|---|---|---|---|---|"]
    for r in rep.rows:
        lat = "-" if r.latency_ratio is None else f"{r.latency_ratio:.2f}x"
        per = ", ".join(f"{k} {_rate(v, 'completed_in_target')} / {_rate(v, 'completed')}"
                        for k, v in r.per_target.items())
        L.append(f"| {r.method} | {r.kind} | {_fmt(r.sr)} | {_fmt(r.tcr)} | {lat} | {r.edit_s_per_target:.0f} | "
                 f"{per} |")
    L += ["", "`edited`: new weights, the base policy's inference path; `steered`: inference itself changes.",
          f"Base latency {rep.base_latency_ms:.2f} ms per action chunk (batch 1)." if rep.base_latency_ms else "",
          "", "![comparison](compare.png)", "", "![rollouts](rollouts.png)", ""]
    path.write_text("\n".join(L))


def _bar_plot(rep: CompareReport, path: Path) -> None:
    rows = rep.rows
    names = [r.method for r in rows]
    x = range(len(rows))
    fig, ax = plt.subplots(figsize=(1.6 * len(rows) + 2, 3.4))
    w = 0.38
    ax.bar([i - w / 2 for i in x], [r.sr.avg for r in rows], w, label="SR (avg over targets)")
    ax.bar([i + w / 2 for i in x], [r.tcr.avg for r in rows], w, label="TCR (avg over targets)")
    for i, r in zip(x, rows):
        if r.latency_ratio is not None:
            ax.text(i, 103, f"{r.latency_ratio:.2f}x", ha="center", fontsize=8)
    ax.set_xticks(list(x), names, fontsize=8)
    ax.set_ylim(0, 112)
    ax.set_ylabel("%")
    ax.set_title(f"{rep.name}: SR / TCR, latency vs base above the bars", fontsize=9)
    ax.legend(fontsize=8, loc="lower right")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
