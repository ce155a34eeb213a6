"""The engine: spec -> resolved plugins -> labeled editing data -> method (MoRE by default) per target -> closed-loop
eval -> zoo + report. Each stage lives in its own module; this file only wires them, in one direction."""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from .data.editing import EditingData, build_editing_data
from .eval.latency import compare_latency, count_flops, latency_ratio
from .eval.metrics import avg_max, pooled_rates, rollout_summary, seed_std
from .eval.rollout import rollout_policy
from .plugin_api.interfaces import EditMethod, MethodContext
from .progress import console
from .report.frames import image_keys, save_frames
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


@dataclass
class Prepared:
    """Everything shared by all methods of a run: plugins, base policy, editing data, base-policy rollouts."""

    resolved: Resolved
    base: torch.nn.Module
    data: EditingData
    seeds: list[int]
    base_eps: list
    base_modes: list
    base_rows: dict
    spec_dict: dict
    out: Path
    timing: dict = field(default_factory=dict)
    code: dict = field(default_factory=dict)  # the code fingerprint taken when the run started
    environment: dict = field(default_factory=dict)
    started: str = ""


@dataclass
class MethodRun:
    name: str
    kind: str
    targets: list[dict]
    summary: dict
    edited_eps: dict
    latency: dict | None
    prepare_info: dict
    timing: dict


def prepare(spec: EditSpec, source: str = "<spec>", resolved: Resolved | None = None) -> Prepared:
    r = resolved or resolve_spec(spec, source=source)
    # the fingerprint of the code that computes this run's numbers, taken before any of it runs
    code = code_fingerprint([r.task, r.backbone, r.extractor, r.labeler, r.method])
    started = time.strftime("%Y-%m-%dT%H:%M:%S%z")
    torch.manual_seed(spec.seed)
    out = find_path(".") / spec.output_dir.format(name=spec.name)
    out.mkdir(parents=True, exist_ok=True)
    spec_dict = spec_to_dict(spec)
    (out / "spec.resolved.json").write_text(json.dumps(spec_dict, indent=2))
    console.print(f"[bold]more[/bold] {spec.name}: task {r.task.name}, backbone {r.backbone.name}, "
                  f"base {r.base_entry.ref if r.base_entry else r.base_path}")
    base = r.load_base()
    timing = {}
    data = load_editing_data(r, spec, base, timing)
    console.print(f"editing data: {data.summary['episodes']} episodes, {data.summary['train_windows']} train / "
                  f"{data.summary['val_windows']} held-out windows")
    seeds = list(range(spec.eval.seed_start, spec.eval.seed_start + spec.eval.seeds))
    # the base policy is evaluated once per training seed (that seed also drives the edited policies' sampling
    # noise), and its rows pool those rollouts
    t = time.time()
    all_eps, all_modes = [], []
    for ts in spec.eval.training_seeds:
        eps = rollout_policy(r.task, base, seeds, split=spec.eval.split, sample_seed=ts,
                             description=f"eval: base policy (sampling seed {ts})")
        all_eps += eps
        all_modes += [r.task.geometry_mode(e) for e in eps]
    timing["eval_base_s"] = time.time() - t
    base_eps, base_modes = all_eps[: len(seeds)], all_modes[: len(seeds)]
    base_rows = {t_: rollout_summary([e.success for e in all_eps], all_modes, t_) for t_ in spec.target_sets()}
    return Prepared(r, base, data, seeds, base_eps, base_modes, base_rows, spec_dict, out, timing, code,
                    environment_info(), started)


def loaded_checkpoints(r: Resolved) -> dict:
    """The zoo digests (sha256 of the manifest) of what a run loaded, by reference."""
    if r.base_entry is None:
        return {str(r.base_path): None}
    return {r.base_entry.ref: r.base_entry.digest}


def load_editing_data(r: Resolved, spec: EditSpec, base, timing: dict | None = None) -> EditingData:
    """The spec's labeled editing data: its demonstrations (made by the task's experts first if the dataset is
    missing) or closed-loop rollouts of ``base``; times go into ``timing``."""
    timing = {} if timing is None else timing
    t = time.time()
    if spec.data.source == "demos" and not find_path(spec.data.dataset).is_dir():
        _generate_dataset(r, spec.data)
        timing["generate_demos_s"] = time.time() - t
    data = build_editing_data(r.task, r.labeler, base, spec.data, list(spec.modes), seed=spec.seed,
                              dataset_path=find_path(spec.data.dataset) if spec.data.source == "demos" else None)
    timing["editing_data_s"] = time.time() - t
    return data


def _generate_dataset(r: Resolved, data_spec) -> None:
    from .data.demos import generate_demos
    from .data.episodes import save_episodes

    g = data_spec.generate
    console.print(f"generating the demonstrations {data_spec.dataset} with the {r.task.name} experts: {g.per_mode}")
    eps, stats = generate_demos(r.task, dict(g.per_mode), seed=g.seed, split=g.split)
    save_episodes(eps, data_spec.dataset, task=r.task.name, modes=list(r.task.modes),
                  info={"generator": "scripted expert", "seed": g.seed, "split": g.split, "stats": stats})


def _latency(base, policy, data: EditingData, repeats: int) -> dict:
    obs = data.val.batch(torch.arange(1))["obs"]
    lat = compare_latency({"base": base, "edited": policy}, obs, repeats=repeats)
    out = {"base_ms": 1e3 * lat["base"]["median_s"], "edited_ms": 1e3 * lat["edited"]["median_s"],
           "ratio": latency_ratio(lat), "cpu_ratio": latency_ratio(lat, clock="cpu"), "repeats": repeats}
    try:  # the exact count of one action chunk: the machine-independent evidence of (zero) added cost
        out["flops"] = {"base": count_flops(base, obs), "edited": count_flops(policy, obs)}
    except RuntimeError as err:  # an inference path the counter cannot trace
        out["flops"] = {"error": str(err)}
    out["architecture"] = compare_architecture(base, policy, out["flops"])
    return out


def compare_architecture(base, policy, flops: dict) -> dict:
    """Whether ``policy`` is the base policy's network with other weights: the same state-dict keys, the same
    shapes and dtypes, the same type, and the same FLOPs per action chunk. Only then may a report say that the
    edited checkpoint keeps the base's modules and inference path."""
    a, b = base.state_dict(), policy.state_dict()
    keys = list(a) == list(b)
    shapes = keys and all(a[k].shape == b[k].shape and a[k].dtype == b[k].dtype for k in a)
    same_flops = "base" in flops and flops["base"] == flops["edited"]
    out = {"same_type": type(base) is type(policy), "same_state_dict_keys": keys, "same_shapes_and_dtypes": shapes,
           "same_flops": bool(same_flops)}
    out["same_network"] = all(out.values())
    return out


def publish_policy(p: Prepared, method: EditMethod, policy, target, metrics: dict, training_seed: int) -> str:
    r, spec = p.resolved, p.resolved.spec
    zoo = r.zoo if spec.publish.zoo is None else type(r.zoo)(find_path(spec.publish.zoo))
    name = spec.publish.name.format(task=r.task.name, backbone=r.backbone.name, target=target_label(target),
                                    name=spec.name, method=method.name)
    prov = {
        "kind": getattr(method, "publish_kind", "edited"),
        "method": method.name,
        "backbone": r.backbone.name,
        "task": r.task.name,
        "target": list(target),
        "parent": {"ref": r.base_entry.ref if r.base_entry else str(r.base_path),
                   "digest": r.base_entry.digest if r.base_entry else None},
        "spec": p.spec_dict,
        "training_seed": training_seed,
        "data": {"fingerprint": p.data.fingerprint, **p.data.summary},
        "code": p.code,
        "environment": p.environment,
        "metrics": metrics,
    }
    return zoo.publish(name, lambda d: r.backbone.save(policy, d), prov).ref


def run_method(p: Prepared, method: EditMethod, publish: bool = True) -> MethodRun:
    """One method over every target and training seed, each result evaluated on the same held-out seeds."""
    r, spec = p.resolved, p.resolved.spec
    ctx = MethodContext(r, p.base, p.data, p.spec_dict)
    targets = spec.target_sets()
    per_target = {t_: [] for t_ in targets}
    edited_eps, prepare_info, published = {}, {}, {}
    edit_times, eval_times, latency = [], [], None
    for ts in spec.eval.training_seeds:
        t = time.time()
        info = method.prepare(ctx, ts) or {}
        prepare_info[str(ts)] = {**info, "wall_s": time.time() - t}
        if "classifier" in info:
            console.print(f"classifier (seed {ts}): held-out accuracy {100 * info['classifier']['val_accuracy']:.1f}%")
        for target in targets:
            out = method.apply(ctx, target, ts)
            edit_times.append(out.wall_s)
            t = time.time()
            eps = rollout_policy(r.task, out.policy, p.seeds, split=spec.eval.split, sample_seed=ts,
                                 description=f"eval: {method.name} -> {target_label(target)} (seed {ts})")
            eval_times.append(time.time() - t)
            modes = [r.task.geometry_mode(e) for e in eps]
            summ = rollout_summary([e.success for e in eps], modes, target)
            summ.update(training_seed=ts, edit={"wall_s": out.wall_s, **out.info})
            per_target[target].append(summ)
            console.print(f"  {method.name} -> {target_label(target)} (seed {ts}): SR {summ['sr']:.1f}  "
                          f"TCR {summ['tcr']:.1f}  modes {summ['modes']}")
            if ts == spec.eval.training_seeds[0]:
                edited_eps[target] = (eps, modes)
                if latency is None:
                    latency = _latency(p.base, out.policy, p.data, spec.eval.latency_repeats)
                if publish and spec.publish.enabled and method.kind == "edited":
                    published[target] = publish_policy(p, method, out.policy, target, {
                        "sr": summ["sr"], "tcr": summ["tcr"], "n": summ["n"],
                        "base_sr": p.base_rows[target]["sr"], "base_tcr": p.base_rows[target]["tcr"],
                        "eval_seeds": [p.seeds[0], p.seeds[-1]]}, ts)
    rows = []
    for target in targets:
        runs = per_target[target]
        n = sum(x["n"] for x in runs)
        edited = {**pooled_rates(sum(x["completed_in_target"] for x in runs), sum(x["completed"] for x in runs), n),
                  "sr_std_over_seeds": seed_std(runs, "sr"), "tcr_std_over_seeds": seed_std(runs, "tcr"),
                  "per_seed": runs}
        rows.append({"target": list(target), "label": target_label(target), "base": p.base_rows[target],
                     "edited": edited, "zoo_entry": published.get(target)})
    summary = {k: {"sr": avg_max([t[k]["sr"] for t in rows]), "tcr": avg_max([t[k]["tcr"] for t in rows]),
                   # every target's rollouts together, with 95 % Wilson intervals
                   "pooled": pooled_rates(sum(t[k]["completed_in_target"] for t in rows),
                                          sum(t[k]["completed"] for t in rows), sum(t[k]["n"] for t in rows))}
               for k in ("base", "edited")}
    timing = {"edit_s": float(np.sum(edit_times)), "edit_s_per_target": float(np.mean(edit_times)),
              "eval_s": float(np.sum(eval_times))}
    return MethodRun(method.name, method.kind, rows, summary, edited_eps, latency, prepare_info, timing)


def run_spec(spec: EditSpec, source: str = "<spec>", resolved: Resolved | None = None) -> RunResult:
    """``more apply``: the spec's method (MoRE unless ``method.name`` says otherwise) on every target."""
    t_start = time.time()
    p = prepare(spec, source, resolved)
    r = p.resolved
    method = r.method
    mr = run_method(p, method)
    out = p.out
    artifacts: dict = {}
    targets = spec.target_sets()
    panels = [("original policy", p.base_eps, p.base_modes)]
    panels += [(f"{method.name} -> {target_label(t_)}", *mr.edited_eps[t_]) for t_ in targets]
    artifacts["plot"] = str(plot_rollouts(r.task, panels, list(spec.modes), out / "rollouts.png",
                                          title=f"{spec.name}: rollouts coloured by geometry mode"))
    frame_rows = [("original", p.base_eps[0], p.base_modes[0])]
    frame_rows += [(f"{method.name} -> {target_label(t_)}", mr.edited_eps[t_][0][0], mr.edited_eps[t_][1][0])
                   for t_ in targets]
    frames = save_frames(frame_rows, out / "frames.png")
    if frames:
        artifacts["frames"] = {"camera frames, first evaluation seed": str(frames)}
    if spec.eval.record_rerun:
        groups = {"base": (p.base_eps, p.base_modes)}
        groups.update({f"{method.name}/{target_label(t_)}": mr.edited_eps[t_] for t_ in targets})
        cams = {f"{g}/camera_first_seed/{k}": list(eps[0].observations[k])
                for g, (eps, _) in groups.items() for k in image_keys(eps[0])}
        artifacts["rerun"] = str(record_rollouts(r.task, groups, list(spec.modes), out / "rollouts.rrd",
                                                 frames=cams))
    timing = {**p.timing, **mr.timing, "total_s": time.time() - t_start}
    report = {
        "name": spec.name,
        "description": spec.description,
        "task": r.task.name,
        "modes": list(spec.modes),
        "backbone": r.backbone.name,
        "features": r.extractor.name,
        "labeler": r.labeler.name,
        "method": method.name,
        "method_kind": method.kind,
        "base": {"checkpoint": r.base_entry.ref if r.base_entry else str(r.base_path),
                 "digest": r.base_entry.digest if r.base_entry else None},
        "editing_data": p.data.summary,
        "settings": {"edit": spec.edit.model_dump(), "classifier": spec.classifier.model_dump(),
                     "method": spec.method.model_dump()},
        "eval": {"seeds": spec.eval.seeds, "seed_start": spec.eval.seed_start,
                 "training_seeds": list(spec.eval.training_seeds), "split": spec.eval.split},
        "targets": mr.targets,
        "summary": mr.summary,
        "prepare": mr.prepare_info,
        "latency": mr.latency,
        "timing": timing,
        "artifacts": artifacts,
        "code": p.code,
        "environment": p.environment,
        "started": p.started,
        "loaded": loaded_checkpoints(r),
        "spec": p.spec_dict,
    }
    jpath, mpath = out / "report.json", out / "report.md"
    artifacts.update(json=str(jpath), markdown=str(mpath))
    jpath.write_text(json.dumps(report, indent=2, default=float))
    write_markdown(report, mpath)
    return RunResult(report, jpath, mpath, out)
