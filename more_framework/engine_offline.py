"""``more apply`` with ``eval.mode: offline``: classifier -> gated edit -> open-loop evaluation on the held-out
editing episodes (:mod:`more_framework.eval.offline`) -> a published checkpoint, with no simulator.

This is the path of a data-only task (a real robot's recordings, task ``recorded``), and it runs for a simulated
task too, so that the open-loop estimate can be set beside closed-loop results. What it shares with the closed-loop
engine (resolving, the output directory, loading and checking the policies, the editing data, the methods,
publishing) is the engine's own code; only the evaluation and the report differ. The plugin contract is checked on
recorded windows instead of environment resets.
"""

from __future__ import annotations

import json
import time

import torch

from .engine import (
    Prepared,
    RunResult,
    _latency,
    _prepare_seed,
    apply_method,
    claim_output_dir,
    console,
    load_editing_data,
    load_policies,
    loaded_checkpoints,
    publish_policy,
    report_settings,
    write_atomic,
)
from .eval.offline import offline_scores
from .method.more import fit_mode_classifier
from .plugin_api.contract import windows_batch
from .plugin_api.interfaces import MethodContext
from .report.model import BaseRef, Failure, Latency
from .report.offline import OPEN_LOOP, OfflineReport, OfflineTarget, write_offline
from .resolve import resolve_spec
from .spec.loader import spec_to_dict
from .spec.schema import EditSpec, target_label
from .zoo.provenance import code_fingerprint, environment_info


def _summary_line(method: str, target, seed: int, sc: dict) -> str:
    view = sc["views"][0]
    red = sc[view]["edited"]["redirected_windows"]
    keep = sc[view]["edited"]["kept_windows"]
    ratio = sc["retain"].get("ratio")
    ini = sc.get("initial") or {}
    fmt = lambda r: f"{r['rate']:.1f} %" if r.get("n") else "-"  # noqa: E731
    initial = (f"initial states in S {ini['edited']['share']:.1f} % (base {ini['base']['share']:.1f} %), "
               if ini.get("episodes") else "")
    return (f"  {method} -> {target_label(target)} (seed {seed}, open loop, {view}): undesired windows in S "
            f"{fmt(red)} (base {fmt(sc[view]['base']['redirected_windows'])}), desired kept {fmt(keep)}, "
            f"{initial}retain loss {'-' if ratio is None else f'x{ratio:.3f}'}")


def load_offline(r, spec: EditSpec, source: str = "<spec>", timing: dict | None = None):
    """The base policy, the editing data, and the policies loaded and checked on the contract's batch of recorded
    held-out windows (no environment is made): ``(loaded, data)``."""
    base = r.load_base()
    data = load_editing_data(r, spec, base, timing)
    batch = windows_batch(data.val, int(data.val.action.shape[-1]))
    return load_policies(r, spec, source, base=base, batch=batch), data


def run_offline(spec: EditSpec, source: str = "<spec>", resolved=None) -> RunResult:
    t_start = time.time()
    r = resolved or resolve_spec(spec, source=source)
    threads_before = torch.get_num_threads()
    if spec.runtime.threads is not None:
        torch.set_num_threads(spec.runtime.threads)
    code = code_fingerprint([r.task, r.backbone, r.extractor, r.labeler, r.method])
    started = time.strftime("%Y-%m-%dT%H:%M:%S%z")
    spec_dict = spec_to_dict(spec)
    out, lock = claim_output_dir(spec, source)
    timing: dict = {}
    report = OfflineReport(kind="offline", note=OPEN_LOOP, classifier={}, prepare={}, targets=[], name=spec.name, description=spec.description, task=r.task.name, modes=list(spec.modes),
                           backbone=r.backbone.name, features=r.extractor.name, labeler=r.labeler.name,
                           method=r.method.name, method_kind=r.method.kind,
                           base=BaseRef(checkpoint=r.base_ref, digest=r.base_digest), settings=report_settings(spec),
                           eval={"mode": "offline", "training_seeds": list(spec.eval.training_seeds)}, code=code,
                           environment=environment_info(), started=started, loaded=loaded_checkpoints(r),
                           spec=spec_dict)
    stage = "loading the base policy and the editing data, checking the policy on recorded windows"
    try:
        write_atomic(out / "spec.resolved.json", json.dumps(spec_dict, indent=2))
        torch.manual_seed(spec.seed)
        console.print(f"[bold]more[/bold] {spec.name} (offline, open loop): task {r.task.name}, backbone "
                      f"{r.backbone.name}, base {r.base_ref}")
        loaded, data = load_offline(r, spec, source, timing)
        report.editing_data = data.summary
        console.print(f"editing data: {data.summary['episodes']} episodes, {data.summary['train_windows']} train / "
                      f"{data.summary['val_windows']} held-out windows")
        p = Prepared(r, loaded.base, data, [], [], [], {}, spec_dict, out, timing, code, report.environment, started,
                     lock, loaded.runtime_base, loaded.file_dtypes, loaded.finalize, {}, threads_before)
        ctx = MethodContext(r, p.edit_base, data, spec_dict)
        method = r.method
        # every field given explicitly: a report writes the fields that were set, and filling a default list later
        # does not count as setting it
        rows = {t_: OfflineTarget(target=list(t_), label=target_label(t_), per_seed=[]) for t_ in spec.target_sets()}
        report.targets = list(rows.values())
        latency = None
        for ts in spec.eval.training_seeds:
            stage = f"the method's preparation (training seed {ts})"
            report.prepare[str(ts)] = _prepare_seed(method, ctx, ts)
            stage = f"the evaluation classifier (training seed {ts})"
            clf = fit_mode_classifier(r.extractor, p.base, data, spec.classifier, seed=ts)
            report.classifier[str(ts)] = {"val_accuracy": clf.val_accuracy, "best_epoch": clf.best_epoch}
            for target in spec.target_sets():
                stage = f"the edit and open-loop evaluation of {target_label(target)} (training seed {ts})"
                res = apply_method(p, method, ctx, target, ts)
                t = time.time()
                sc = offline_scores(res.policy, p.base, r.extractor, clf.classifier, data, target, seed=ts)
                timing["eval_s"] = timing.get("eval_s", 0.0) + time.time() - t
                rows[target].per_seed.append({"training_seed": ts, "scores": sc,
                                              "edit": {"wall_s": res.wall_s, **res.info}})
                console.print(_summary_line(method.name, target, ts, sc), highlight=False)
                if ts != spec.eval.training_seeds[0]:
                    continue
                if latency is None:
                    latency = _latency(p.base, res.policy, data, spec.eval.latency_repeats)
                if spec.publish.enabled and method.kind == "edited":
                    metrics = {"eval_mode": "offline", "open_loop": True, "training_seed": ts,
                               "redirected_windows": sc[sc["views"][0]]["edited"]["redirected_windows"],
                               "kept_windows": sc[sc["views"][0]]["edited"]["kept_windows"],
                               "initial_share": sc["initial"]["edited"]["share"],
                               "retain_ratio": sc["retain"].get("ratio")}
                    rows[target].zoo_entry = publish_policy(p, method, res.policy, target, metrics, ts)
        report.latency = Latency(**latency) if latency is not None else None
        report.timing = {**timing, "total_s": time.time() - t_start}
        jpath, mpath = write_offline(out, report, write_atomic)
        return RunResult(report, jpath, mpath, out)
    except BaseException as err:
        report.failed = Failure(stage=stage, error=f"{type(err).__name__}: {err}")
        report.timing = {**timing, "total_s": time.time() - t_start}
        try:
            write_offline(out, report, write_atomic)
            console.print(f"[bold red]run failed[/bold red] during {stage}; the report of the work done: "
                          f"{out / 'report.json'}", highlight=False)
        except Exception as e:  # the failure report must not hide the failure
            console.print(f"[bold red]run failed[/bold red] and its report could not be written ({e})")
        raise
    finally:
        lock.close()
        torch.set_num_threads(threads_before)
