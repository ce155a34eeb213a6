"""The engine: spec -> resolved plugins -> labeled editing data -> classifier -> gated edit -> closed-loop eval
-> zoo + report. Each stage lives in its own module; this file only wires them in one direction."""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from .data.editing import EditingData, build_editing_data
from .eval.latency import compare_latency
from .eval.metrics import avg_max, rollout_summary, seed_std
from .eval.rollout import rollout_policy
from .method.more import edit_policy, fit_mode_classifier
from .progress import console
from .report.markdown import write_markdown
from .report.plots import plot_rollouts
from .report.rerun_log import record_rollouts
from .resolve import Resolved, find_path, resolve_spec
from .spec.loader import spec_to_dict
from .spec.schema import EditSpec, target_label
from .zoo.provenance import code_fingerprint, environment_info


@dataclass
class RunResult:
    report: dict
    report_json: Path
    report_md: Path
    output_dir: Path


def _eval_seeds(spec: EditSpec) -> list[int]:
    return list(range(spec.eval.seed_start, spec.eval.seed_start + spec.eval.seeds))


def _latency(base, edited, data: EditingData, repeats: int) -> dict:
    b = data.val.batch(torch.arange(1))
    obs = {k: v for k, v in b["obs"].items()}
    lat = compare_latency({"base": base, "edited": edited}, obs, repeats=repeats)
    return {"base_ms": 1e3 * lat["base"]["median_s"], "edited_ms": 1e3 * lat["edited"]["median_s"],
            "ratio": lat["edited"]["median_s"] / lat["base"]["median_s"], "repeats": repeats}


def publish_edited(r: Resolved, policy, target, metrics: dict, data: EditingData, training_seed: int,
                   spec_dict: dict) -> str:
    spec = r.spec
    zoo = r.zoo if spec.publish.zoo is None else type(r.zoo)(find_path(spec.publish.zoo))
    name = spec.publish.name.format(task=r.task.name, backbone=r.backbone.name, target=target_label(target),
                                    name=spec.name)
    prov = {
        "kind": "edited",
        "method": "more",
        "backbone": r.backbone.name,
        "task": r.task.name,
        "target": list(target),
        "parent": {"ref": r.base_entry.ref if r.base_entry else str(r.base_path),
                   "digest": r.base_entry.digest if r.base_entry else None},
        "spec": spec_dict,
        "training_seed": training_seed,
        "data": {"fingerprint": data.fingerprint, **data.summary},
        "code": code_fingerprint(),
        "environment": environment_info(),
        "metrics": metrics,
    }
    entry = zoo.publish(name, lambda d: r.backbone.save(policy, d), prov)
    return entry.ref


def run_spec(spec: EditSpec, source: str = "<spec>", resolved: Resolved | None = None) -> RunResult:
    t_start = time.time()
    r = resolved or resolve_spec(spec, source=source)
    torch.manual_seed(spec.seed)
    out = find_path(".") / spec.output_dir.format(name=spec.name)
    out.mkdir(parents=True, exist_ok=True)
    spec_dict = spec_to_dict(spec)
    (out / "spec.resolved.json").write_text(json.dumps(spec_dict, indent=2))
    timing: dict = {}

    console.print(f"[bold]more[/bold] {spec.name}: task {r.task.name}, backbone {r.backbone.name}, "
                  f"base {r.base_entry.ref if r.base_entry else r.base_path}")
    base = r.load_base()

    t = time.time()
    data = build_editing_data(r.task, r.labeler, base, spec.data, list(spec.modes), seed=spec.seed,
                              dataset_path=find_path(spec.data.dataset) if spec.data.source == "demos" else None)
    timing["editing_data_s"] = time.time() - t
    console.print(f"editing data: {data.summary['episodes']} episodes, {data.summary['train_windows']} train / "
                  f"{data.summary['val_windows']} held-out windows")

    seeds = _eval_seeds(spec)
    t = time.time()
    base_eps = rollout_policy(r.task, base, seeds, split=spec.eval.split, sample_seed=spec.seed,
                              description="eval: base policy")
    base_modes = [r.task.geometry_mode(e) for e in base_eps]
    timing["eval_base_s"] = time.time() - t

    targets = spec.target_sets()
    base_rows = {t_: rollout_summary([e.success for e in base_eps], base_modes, t_) for t_ in targets}
    per_target = {t_: [] for t_ in targets}
    edited_eps: dict = {}
    classifier_info: dict = {}
    published: dict = {}
    edit_times, eval_times = [], []
    latency = None
    for ts in spec.eval.training_seeds:
        t = time.time()
        clf = fit_mode_classifier(r.extractor, base, data, spec.classifier, seed=ts)
        classifier_info[str(ts)] = {"val_accuracy": clf.val_accuracy, "val_loss": clf.val_loss,
                                    "train_accuracy": clf.train_accuracy, "best_epoch": clf.best_epoch,
                                    "wall_s": time.time() - t}
        console.print(f"classifier (seed {ts}): held-out accuracy {100 * clf.val_accuracy:.1f}% "
                      f"(epoch {clf.best_epoch})")
        for target in targets:
            res = edit_policy(base, r.extractor, clf.classifier, data, target, spec.edit, seed=ts)
            edit_times.append(res.wall_s)
            t = time.time()
            eps = rollout_policy(r.task, res.policy, seeds, split=spec.eval.split, sample_seed=spec.seed,
                                 description=f"eval: edited -> {target_label(target)} (seed {ts})")
            eval_times.append(time.time() - t)
            modes = [r.task.geometry_mode(e) for e in eps]
            summ = rollout_summary([e.success for e in eps], modes, target)
            summ.update(training_seed=ts, edit={"best_step": res.best_step, "best_val_loss": res.best_val_loss,
                                                "wall_s": res.wall_s, "history": res.history})
            per_target[target].append(summ)
            console.print(f"  -> {target_label(target)} (seed {ts}): SR {summ['sr']:.1f}  TCR {summ['tcr']:.1f}  "
                          f"modes {summ['modes']}")
            if ts == spec.eval.training_seeds[0]:
                edited_eps[target] = (eps, modes)
                if latency is None:
                    latency = _latency(base, res.policy, data, spec.eval.latency_repeats)
                if spec.publish.enabled:
                    published[target] = publish_edited(r, res.policy, target, {
                        "sr": summ["sr"], "tcr": summ["tcr"], "n": summ["n"],
                        "base_sr": base_rows[target]["sr"], "base_tcr": base_rows[target]["tcr"],
                        "eval_seeds": [seeds[0], seeds[-1]]}, data, ts, spec_dict)
    timing["edit_s"] = float(np.sum(edit_times))
    timing["eval_edited_s"] = float(np.sum(eval_times))

    target_rows = []
    for target in targets:
        b = base_rows[target]
        runs = per_target[target]
        n = sum(x["n"] for x in runs)
        aligned = sum(x["completed_in_target"] for x in runs)
        completed = sum(x["completed"] for x in runs)
        edited = {"n": n, "sr": 100.0 * aligned / n, "tcr": 100.0 * completed / n,
                  "sr_std_over_seeds": seed_std(runs, "sr"), "tcr_std_over_seeds": seed_std(runs, "tcr"),
                  "per_seed": [{k: v for k, v in x.items()} for x in runs]}
        target_rows.append({"target": list(target), "label": target_label(target), "base": b, "edited": edited,
                            "zoo_entry": published.get(target)})
    summary = {
        "base": {"sr": avg_max([t["base"]["sr"] for t in target_rows]),
                 "tcr": avg_max([t["base"]["tcr"] for t in target_rows])},
        "edited": {"sr": avg_max([t["edited"]["sr"] for t in target_rows]),
                   "tcr": avg_max([t["edited"]["tcr"] for t in target_rows])},
    }

    artifacts: dict = {}
    panels = [("original policy", base_eps, base_modes)]
    panels += [(f"MoRE -> {target_label(t_)}", *edited_eps[t_]) for t_ in targets]
    artifacts["plot"] = str(plot_rollouts(r.task, panels, list(spec.modes), out / "rollouts.png",
                                          title=f"{spec.name}: rollouts coloured by geometry mode"))
    if spec.eval.record_rerun:
        groups = {"base": (base_eps, base_modes)}
        groups.update({f"edited/{target_label(t_)}": edited_eps[t_] for t_ in targets})
        rrd = record_rollouts(r.task, groups, list(spec.modes), out / "rollouts.rrd")
        artifacts["rerun"] = str(rrd)
    timing["total_s"] = time.time() - t_start

    report = {
        "name": spec.name,
        "description": spec.description,
        "task": r.task.name,
        "modes": list(spec.modes),
        "backbone": r.backbone.name,
        "features": r.extractor.name,
        "labeler": r.labeler.name,
        "method": "more",
        "method_kind": "edited weights (same inference path)",
        "base": {"checkpoint": r.base_entry.ref if r.base_entry else str(r.base_path),
                 "digest": r.base_entry.digest if r.base_entry else None},
        "editing_data": data.summary,
        "settings": {"edit": spec.edit.model_dump(), "classifier": spec.classifier.model_dump()},
        "eval": {"seeds": spec.eval.seeds, "seed_start": spec.eval.seed_start,
                 "training_seeds": list(spec.eval.training_seeds), "split": spec.eval.split},
        "targets": target_rows,
        "summary": summary,
        "classifier": classifier_info,
        "latency": latency,
        "timing": timing,
        "artifacts": artifacts,
        "code": code_fingerprint(),
        "spec": spec_dict,
    }
    jpath, mpath = out / "report.json", out / "report.md"
    artifacts.update(json=str(jpath), markdown=str(mpath))
    jpath.write_text(json.dumps(report, indent=2, default=float))
    write_markdown(report, mpath)
    return RunResult(report, jpath, mpath, out)
