"""The engine: spec -> resolved plugins -> labeled editing data -> method (MoRE by default) per target -> closed-loop
eval -> zoo + report. Each stage lives in its own module; this file only wires them, in one direction. It knows no
method in particular: a method's settings and its part of the report come from the method
(``EditMethod.settings``, ``EditMethod.report_section``), and the report is a :class:`~.report.model.RunReport`.

A run claims its output directory before any work: it checks it (:func:`more_framework.resolve.check_outputs`:
writable, no earlier run's report or spec there unless ``overwrite``), takes an exclusive ``flock`` on
``output_dir/.more.lock`` that it holds until it ends (a concurrent run with the same ``output_dir`` fails at
once), moves an earlier run's report and spec to ``output_dir/superseded/<time>/`` (nothing is deleted, and no
old report is ever left beside a new spec), and writes ``spec.resolved.json``. A run that fails after that still
writes ``report.json``/``report.md`` with the work done (evaluated targets, published entries) and a ``failed``
field, then re-raises.
"""

from __future__ import annotations

import copy
import fcntl
import json
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO

import numpy as np
import torch

from .atomic import write_text_atomic
from .data.editing import EditingData, build_editing_data
from .eval.latency import compare_latency, count_flops, latency_ratio
from .eval.metrics import avg_max, pooled_rates, rollout_summary, seed_std
from .eval.rollout import rollout_policy
from .plugin_api.contract import ContractReport, check_contract, check_runtime_policy
from .plugin_api.interfaces import EditMethod, MethodContext
from .progress import console
from .report.frames import image_keys, save_frames
from .report.markdown import failure_markdown, write_markdown
from .report.model import (
    AvgMax,
    BaseRef,
    CompletedTarget,
    EditedRates,
    EvalInfo,
    Failure,
    Latency,
    Rates,
    RunReport,
    SeedResult,
    Summary,
    SummaryRow,
    TargetRow,
)
from .report.plots import plot_rollouts
from .report.rerun_log import record_rollouts
from .resolve import (
    LOCK_FILE,
    RUN_FILES,
    Resolved,
    check_outputs,
    find_path,
    in_use_message,
    output_path,
    publish_name,
    publish_zoo,
    resolve_spec,
)
from .runtime import (
    busy_cores_warning,
    finalize_policy,
    needs_finalize,
    prepare_policy,
    resolve_device,
    saved_dtypes,
    torch_dtypes,
)
from .spec.loader import SpecError, spec_to_dict
from .spec.schema import EditSpec, method_sections, target_label
from .zoo.provenance import code_fingerprint, environment_info


@dataclass
class RunResult:
    report: RunReport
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
    #: the base policy's rates per target (every training seed's rollouts pooled)
    base_rows: dict[tuple, Rates]
    spec_dict: dict
    out: Path
    timing: dict = field(default_factory=dict)
    code: dict = field(default_factory=dict)  # the code fingerprint taken when the run started
    environment: dict = field(default_factory=dict)
    started: str = ""
    #: the open lock file of ``out`` (flock held while it is open); :meth:`release` closes it
    lock: IO | None = None
    #: the policy the methods edit (``ctx.base``): ``base`` itself unless the spec's ``runtime`` changes more than
    #: the device (:mod:`more_framework.runtime`)
    runtime_base: torch.nn.Module | None = None
    #: the base checkpoint's dtype per tensor; edited policies are finalized into them when ``finalize`` is set
    file_dtypes: dict = field(default_factory=dict)
    finalize: bool = False
    #: per target, the base policy's rates on the wider starts of ``eval.robustness`` (empty when it is off)
    base_robust_rows: dict[tuple, Rates] = field(default_factory=dict)
    #: torch's thread count before the run set ``runtime.threads``; :meth:`release` restores it
    threads_before: int | None = None

    @property
    def edit_base(self) -> torch.nn.Module:
        return self.runtime_base if self.runtime_base is not None else self.base

    def release(self) -> None:
        """Release the output directory's lock (also released when this object is collected) and restore torch's
        thread count."""
        if self.lock is not None:
            self.lock.close()
            self.lock = None
        if self.threads_before is not None:
            torch.set_num_threads(self.threads_before)
            self.threads_before = None


@dataclass
class MethodRun:
    """One method's results over every target: the report's rows, summary and latency, and the first training
    seed's episodes (for the pictures)."""

    name: str
    kind: str
    targets: list[TargetRow]
    summary: Summary
    edited_eps: dict
    latency: dict | None
    prepare_info: dict
    timing: dict


def prepare(spec: EditSpec, source: str = "<spec>", resolved: Resolved | None = None) -> Prepared:
    """Resolve, claim the output directory, load the base policy and the editing data, evaluate the base policy.
    A failure after the claim writes a failure report, releases the directory and re-raises."""
    r = resolved or resolve_spec(spec, source=source)
    threads_before = torch.get_num_threads()
    if spec.runtime.threads is not None:  # for this run: restored by Prepared.release()
        torch.set_num_threads(spec.runtime.threads)
    warn_if_cores_busy()
    # the fingerprint of the code that computes this run's numbers, taken before any of it runs
    code = code_fingerprint([r.task, r.backbone, r.extractor, r.labeler, r.method])
    started = time.strftime("%Y-%m-%dT%H:%M:%S%z")
    spec_dict = spec_to_dict(spec)
    out, lock = claim_output_dir(spec, source)
    timing: dict = {}
    try:
        write_atomic(out / "spec.resolved.json", json.dumps(spec_dict, indent=2))
        torch.manual_seed(spec.seed)
        console.print(f"[bold]more[/bold] {spec.name}: task {r.task.name}, backbone {r.backbone.name}, "
                      f"base {r.base_ref}")
        loaded = load_policies(r, spec, source)
        base = loaded.base
        data = load_editing_data(r, spec, base, timing)
        console.print(f"editing data: {data.summary['episodes']} episodes, {data.summary['train_windows']} train / "
                      f"{data.summary['val_windows']} held-out windows")
        seeds = list(range(spec.eval.seed_start, spec.eval.seed_start + spec.eval.seeds))
        t = time.time()
        base_eps, base_modes, base_rows = evaluate_base(r, spec, base, seeds)
        robust_rows = evaluate_base_robust(r, spec, base)
        timing["eval_base_s"] = time.time() - t
    except BaseException as err:
        write_failure_report(out, spec, r, err, "loading the base policy and editing data, evaluating the base",
                             code=code, started=started, spec_dict=spec_dict, timing=timing)
        lock.close()
        torch.set_num_threads(threads_before)
        raise
    return Prepared(r, base, data, seeds, base_eps, base_modes, base_rows, spec_dict, out, timing, code,
                    environment_info(), started, lock, loaded.runtime_base, loaded.file_dtypes, loaded.finalize,
                    robust_rows, threads_before)


@dataclass
class LoadedPolicies:
    """The base policy on the runtime's device, the policy the methods edit, the checkpoint's dtypes, what the
    contract checked and what the runtime check warned about."""

    base: torch.nn.Module
    runtime_base: torch.nn.Module
    file_dtypes: dict
    finalize: bool
    contract: ContractReport | None
    warnings: list[str]


def load_policies(r: Resolved, spec: EditSpec, source: str = "<spec>", contract: bool = True, base=None,
                  batch: dict | None = None) -> LoadedPolicies:
    """Load the base policy (unless given as ``base``), move it to ``runtime.device``, check the plugin contract on a
    tiny batch of real resets (or ``batch``: recorded windows, for a task without a simulator) before the expensive
    steps, then make the policy the methods edit (:func:`more_framework.runtime.prepare_policy`) and, when that is
    not the base itself, check it too. No random draw here touches the run's global random state."""
    base = r.load_base() if base is None else base
    device = resolve_device(spec.runtime.device)
    if device.type != "cpu":
        base = base.to(device)
    report = None
    if contract:
        with torch.random.fork_rng(devices=[]):
            report = check_contract(r.task, r.backbone, r.extractor, base, split=spec.eval.split, batch=batch)
    runtime_base = prepare_policy(base, spec.runtime, seed=spec.seed, source=source)
    warnings: list[str] = []
    if runtime_base is not base:
        with torch.random.fork_rng(devices=[]):
            warnings = check_runtime_policy(r.task, r.extractor, runtime_base, split=spec.eval.split, batch=batch)
        for w in warnings:
            console.print(f"[yellow]warning:[/yellow] runtime: {w}", highlight=False)
    try:
        file_dtypes = torch_dtypes(r.backbone.checkpoint_dtypes(r.base_path))
    except (OSError, ValueError, KeyError):  # no safetensors header to read: keep the dtypes it was loaded in
        file_dtypes = {}
    return LoadedPolicies(base, runtime_base, file_dtypes, needs_finalize(spec.runtime, base, file_dtypes), report,
                          warnings)


def evaluate_base(r: Resolved, spec: EditSpec, base, seeds: list[int]) -> tuple[list, list, dict[tuple, Rates]]:
    """The base policy on the held-out seeds, once per training seed (that seed also drives the edited policies'
    sampling noise): the first seed's episodes and modes (for the pictures) and, per target, the rates of all
    those rollouts pooled."""
    all_eps, all_modes = [], []
    for ts in spec.eval.training_seeds:
        eps = rollout_policy(r.task, base, seeds, split=spec.eval.split, sample_seed=ts,
                             description=f"eval: base policy (sampling seed {ts})", cluster=spec.eval.ray)
        all_eps += eps
        all_modes += [r.task.geometry_mode(e) for e in eps]
    rows = {t_: Rates(**rollout_summary([e.success for e in all_eps], all_modes, t_)) for t_ in spec.target_sets()}
    return all_eps[: len(seeds)], all_modes[: len(seeds)], rows


def robust_seeds(spec: EditSpec) -> list[int]:
    rb = spec.eval.robustness
    return list(range(rb.seed_start, rb.seed_start + (rb.seeds or spec.eval.seeds))) if rb is not None else []


def evaluate_robust(r: Resolved, spec: EditSpec, policy, sample_seed: int, label: str) -> tuple[list, list]:
    """``policy`` on the wider starts of ``eval.robustness``: the episodes and their modes."""
    rb = spec.eval.robustness
    eps = rollout_policy(r.task, policy, robust_seeds(spec), split=rb.split, sample_seed=sample_seed,
                         description=f"eval ({rb.split}): {label} (sampling seed {sample_seed})", cluster=spec.eval.ray)
    return eps, [r.task.geometry_mode(e) for e in eps]


def evaluate_base_robust(r: Resolved, spec: EditSpec, base) -> dict[tuple, Rates]:
    """The base policy on the wider starts, once per training seed, pooled per target ({} when it is off)."""
    if spec.eval.robustness is None:
        return {}
    success, modes = [], []
    for ts in spec.eval.training_seeds:
        eps, m = evaluate_robust(r, spec, base, ts, "base policy")
        success += [e.success for e in eps]
        modes += m
    return {t_: Rates(**rollout_summary(success, modes, t_)) for t_ in spec.target_sets()}


def warn_if_cores_busy() -> None:
    """Say so when torch's threads cannot all have a free core (:func:`~.runtime.busy_cores_warning`)."""
    try:
        cpus, load = len(os.sched_getaffinity(0)), os.getloadavg()[0]
    except (AttributeError, OSError):
        return
    w = busy_cores_warning(torch.get_num_threads(), cpus, load)
    if w:
        console.print(f"[yellow]warning:[/yellow] {w}", highlight=False)


def claim_output_dir(spec: EditSpec, source: str = "<spec>") -> tuple[Path, IO]:
    """Check the output directory, create it, take its lock and move an earlier run's files aside; returns the
    directory and the open lock file (the lock lasts while it is open). SpecError when another run holds the
    lock or an earlier run's files are there without ``overwrite``."""
    check_outputs(spec, source)
    out = output_path(spec)
    try:
        out.mkdir(parents=True, exist_ok=True)
        lock = open(out / LOCK_FILE, "a")
    except OSError as e:
        raise SpecError(source, [f"output_dir: cannot create {out} ({e.strerror or e})"]) from None
    try:
        fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        lock.close()
        raise SpecError(source, [f"output_dir: {in_use_message(out)}"]) from None
    try:
        check_outputs(spec, source, check_lock=False)  # again under the lock: another run may have ended there
        supersede(out)
    except BaseException:
        lock.close()
        raise
    return out, lock


def supersede(out: Path) -> Path | None:
    """Move an earlier run's report and spec into ``out/superseded/<time>/`` (renames: atomic, nothing deleted),
    the report first, so that no old report is ever beside the new run's spec. Returns the folder, if any."""
    names = [n for n in ("report.json", "report.md", *RUN_FILES) if (out / n).exists()]
    names = list(dict.fromkeys(names))
    if not names:
        return None
    dest = out / "superseded" / f"{time.strftime('%Y%m%dT%H%M%S')}-{os.getpid()}"
    dest.mkdir(parents=True, exist_ok=False)
    for n in names:
        os.replace(out / n, dest / n)
    console.print(f"output_dir: the earlier run's {', '.join(names)} moved to {dest}")
    return dest


def write_atomic(path: Path, text: str) -> Path:
    """Write ``text`` onto ``path`` (replacing it) through a temporary sibling: a reader sees the old file or the
    new one, never half of one."""
    return write_text_atomic(path, text, replace=True)


def write_failure_report(out: Path, spec: EditSpec, r: Resolved, err: BaseException, stage: str, *, code: dict,
                         started: str, spec_dict: dict, done: list | None = None, timing: dict | None = None,
                         method: EditMethod | None = None) -> Path:
    """``report.json``/``report.md`` of a run that failed: what it had done (each evaluated target, published
    entries) and the error under ``failed``. Never raises: the original error is what the caller re-raises."""
    jpath = out / "report.json"
    try:
        report = failure_report(spec, r, err, stage, code=code, started=started, spec_dict=spec_dict, done=done,
                                timing=timing, method=method)
        write_atomic(jpath, report.to_json())
        write_atomic(out / "report.md", failure_markdown(report))
        console.print(f"[bold red]run failed[/bold red] during {stage}; the report of the work done: {jpath}",
                      highlight=False)
    except Exception as e:  # the failure report must not hide the failure
        console.print(f"[bold red]run failed[/bold red] and its report could not be written ({e})", highlight=False)
    return jpath


def failure_report(spec: EditSpec, r: Resolved, err: BaseException, stage: str, *, code: dict, started: str,
                   spec_dict: dict, done: list | None = None, timing: dict | None = None,
                   method: EditMethod | None = None) -> RunReport:
    """The report of a failed run: the error, and each target evaluated (and entry published) before it."""
    done = [d if isinstance(d, CompletedTarget) else CompletedTarget.model_validate(d) for d in done or []]
    method = method or r.method
    return RunReport(
        name=spec.name, description=spec.description, task=r.task.name, modes=list(spec.modes),
        backbone=r.backbone.name, method=method.name, method_kind=method.kind,
        base=BaseRef(checkpoint=r.base_ref, digest=r.base_digest),
        failed=Failure(stage=stage, error=f"{type(err).__name__}: {err}"),
        completed=done, published=[d.zoo_entry for d in done if d.zoo_entry],
        timing=timing or {}, code=code, environment=environment_info(), started=started,
        loaded=loaded_checkpoints(r), spec=spec_dict)


def loaded_checkpoints(r: Resolved) -> dict:
    """The digests of what a run loaded, by reference: a zoo entry's (sha256 of its manifest), or a checkpoint
    directory's (its manifest's, or computed over its files when it has none)."""
    return {r.base_ref: r.base_digest}


def load_editing_data(r: Resolved, spec: EditSpec, base, timing: dict | None = None) -> EditingData:
    """The spec's labeled editing data: its demonstrations (made by the task's experts first if the dataset is
    missing) or closed-loop rollouts of ``base``; times go into ``timing``."""
    timing = {} if timing is None else timing
    t = time.time()
    if spec.data.source == "demos" and not find_path(spec.data.dataset).is_dir():
        _generate_dataset(r, spec.data)
        timing["generate_demos_s"] = time.time() - t
    data = build_editing_data(r.task, r.labeler, base, spec.data, list(spec.modes), seed=spec.seed,
                              dataset_path=_dataset_path(spec.data))
    timing["editing_data_s"] = time.time() - t
    return data


def _dataset_path(data_spec) -> Path | None:
    """Where the editing data's dataset directory or LeRobotDataset root is (none: rollouts)."""
    path = getattr(data_spec, "dataset", None) or getattr(data_spec, "root", None)
    return find_path(path) if path is not None else None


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
    zoo = publish_zoo(spec, r.zoo)
    name = publish_name(spec, r.task, r.backbone, method, target)
    prov = {
        "kind": getattr(method, "publish_kind", "edited"),
        "method": method.name,
        "backbone": r.backbone.name,
        "task": r.task.name,
        "target": list(target),
        "parent": {"ref": r.base_ref, "digest": r.base_digest},
        "spec": p.spec_dict,
        "training_seed": training_seed,
        "data": {"fingerprint": p.data.fingerprint, **p.data.summary},
        "code": p.code,
        "environment": p.environment,
        "metrics": metrics,
    }

    def save(d: Path) -> list[str]:
        with saved_dtypes(policy, p.file_dtypes):  # the checkpoint's own dtypes
            return r.backbone.save(policy, d)

    return zoo.publish(name, save, prov).ref


def run_method(p: Prepared, method: EditMethod, publish: bool = True, done: list | None = None) -> MethodRun:
    """One method over every target and training seed, each result evaluated on the same held-out seeds. Each
    evaluated target is appended to ``done`` as it completes (with its zoo entry once published), so that a
    failure later in the run can still report it."""
    done = [] if done is None else done
    spec = p.resolved.spec
    ctx = MethodContext(p.resolved, p.edit_base, p.data, p.spec_dict)
    targets = spec.target_sets()
    per_target: dict[tuple, list[SeedResult]] = {t_: [] for t_ in targets}
    edited_eps, prepare_info, published = {}, {}, {}
    edit_times, eval_times, latency = [], [], None
    for ts in spec.eval.training_seeds:
        prepare_info[str(ts)] = _prepare_seed(method, ctx, ts)
        for target in targets:
            out, eps, modes, summ, eval_s = _edit_and_evaluate(p, method, ctx, target, ts)
            edit_times.append(out.wall_s)
            eval_times.append(eval_s)
            per_target[target].append(summ)
            record = CompletedTarget(target=list(target), label=target_label(target), training_seed=ts, edited=summ,
                                     zoo_entry=None)
            done.append(record)
            if ts != spec.eval.training_seeds[0]:
                continue
            edited_eps[target] = (eps, modes)
            if latency is None:
                latency = _latency(p.base, out.policy, p.data, spec.eval.latency_repeats)
            if publish and spec.publish.enabled and method.kind == "edited":
                published[target] = record.zoo_entry = publish_policy(
                    p, method, out.policy, target, _publish_metrics(p, target, summ), ts)
    rows = [_pool_target(p, target, per_target[target], published.get(target)) for target in targets]
    timing = {"edit_s": float(np.sum(edit_times)), "edit_s_per_target": float(np.mean(edit_times)),
              "eval_s": float(np.sum(eval_times))}
    return MethodRun(method.name, method.kind, rows, summarise(rows), edited_eps, latency, prepare_info, timing)


def _prepare_seed(method: EditMethod, ctx: MethodContext, seed: int) -> dict:
    """The method's target-independent work for one training seed, with its wall time."""
    t = time.time()
    info = method.prepare(ctx, seed) or {}
    return {**info, "wall_s": time.time() - t}


def apply_method(p: Prepared, method: EditMethod, ctx: MethodContext, target: tuple[str, ...], seed: int):
    """The method's output for ``target``, its policy finalized when the runtime changed the network (adapters
    merged, the checkpoint's dtypes): the base's network again."""
    out = method.apply(ctx, target, seed)
    if p.finalize and method.kind == "edited":
        if out.policy is ctx.base:  # finalizing works in place: never on the runtime base the next targets edit
            out.policy = copy.deepcopy(out.policy)
        out.policy = finalize_policy(out.policy, p.base, p.file_dtypes)
    return out


def _edit_and_evaluate(p: Prepared, method: EditMethod, ctx: MethodContext, target: tuple[str, ...], seed: int):
    """The method's policy for ``target`` and its closed-loop evaluation on the held-out seeds: the method's
    output, the episodes, their modes, the rates (with the method's info) and the evaluation's wall time."""
    r, spec = p.resolved, p.resolved.spec
    out = apply_method(p, method, ctx, target, seed)
    t = time.time()
    eps = rollout_policy(r.task, out.policy, p.seeds, split=spec.eval.split, sample_seed=seed,
                         description=f"eval: {method.name} -> {target_label(target)} (seed {seed})",
                         cluster=spec.eval.ray)
    eval_s = time.time() - t
    modes = [r.task.geometry_mode(e) for e in eps]
    summ = SeedResult(**rollout_summary([e.success for e in eps], modes, target), training_seed=seed,
                      edit={"wall_s": out.wall_s, **out.info})
    console.print(f"  {method.name} -> {target_label(target)} (seed {seed}): SR {summ.sr:.1f}  "
                  f"TCR {summ.tcr:.1f}  modes {summ.modes}")
    if spec.eval.robustness is not None:
        t = time.time()
        weps, wmodes = evaluate_robust(r, spec, out.policy, seed, f"{method.name} -> {target_label(target)}")
        eval_s += time.time() - t
        summ.robustness = Rates(**rollout_summary([e.success for e in weps], wmodes, target))
        console.print(f"    on {spec.eval.robustness.split}: SR {summ.robustness.sr:.1f}  "
                      f"TCR {summ.robustness.tcr:.1f}")
    return out, eps, modes, summ, eval_s


def _publish_metrics(p: Prepared, target: tuple[str, ...], summ: SeedResult) -> dict:
    """The metrics a published entry's provenance carries: its evaluation beside the base policy's."""
    base = p.base_rows[target]
    return {"sr": summ.sr, "tcr": summ.tcr, "n": summ.n, "base_sr": base.sr, "base_tcr": base.tcr,
            "eval_seeds": [p.seeds[0], p.seeds[-1]]}


def _pool_target(p: Prepared, target: tuple[str, ...], runs: list[SeedResult], zoo_entry: str | None) -> TargetRow:
    """A target's row: the base policy's rates and the edited policy's over every training seed, pooled."""
    n = sum(x.n for x in runs)
    pooled = pooled_rates(sum(x.completed_in_target for x in runs), sum(x.completed for x in runs), n)
    edited = EditedRates(**pooled, sr_std_over_seeds=seed_std([x.to_dict() for x in runs], "sr"),
                         tcr_std_over_seeds=seed_std([x.to_dict() for x in runs], "tcr"), per_seed=runs)
    row = TargetRow(target=list(target), label=target_label(target), base=p.base_rows[target], edited=edited,
                    zoo_entry=zoo_entry)
    if p.base_robust_rows and all(x.robustness is not None for x in runs):
        wide = [x.robustness for x in runs]
        row.base_robust = p.base_robust_rows[target]
        row.edited_robust = EditedRates(
            **pooled_rates(sum(x.completed_in_target for x in wide), sum(x.completed for x in wide),
                           sum(x.n for x in wide)),
            sr_std_over_seeds=seed_std([x.to_dict() for x in wide], "sr"),
            tcr_std_over_seeds=seed_std([x.to_dict() for x in wide], "tcr"))
    return row


def summarise(rows: list[TargetRow]) -> Summary:
    """Avg / Max over the targets and, with 95 % Wilson intervals, every target's rollouts pooled."""
    def row(side: str) -> SummaryRow:
        rates = [getattr(t, side) for t in rows]
        return SummaryRow(sr=AvgMax(**avg_max([x.sr for x in rates])), tcr=AvgMax(**avg_max([x.tcr for x in rates])),
                          pooled=Rates(**pooled_rates(sum(x.completed_in_target for x in rates),
                                                      sum(x.completed for x in rates), sum(x.n for x in rates))))

    return Summary(base=row("base"), edited=row("edited"))


def run_spec(spec: EditSpec, source: str = "<spec>", resolved: Resolved | None = None) -> RunResult:
    """``more apply``: the spec's method (MoRE unless ``method.name`` says otherwise) on every target. A failure
    after the output directory is claimed still writes the report of the work done (``failed``), then
    re-raises; the directory's lock is released either way. With ``eval.mode: offline`` the evaluation is the
    open-loop one of :mod:`more_framework.engine_offline` (no simulator)."""
    if spec.eval.mode == "offline":
        from .engine_offline import run_offline

        return run_offline(spec, source, resolved)
    t_start = time.time()
    p = prepare(spec, source, resolved)
    done: list = []
    stage = "the edit and evaluation of the targets"
    try:
        mr = run_method(p, p.resolved.method, done=done)
        stage = "the report (plots, frames, recording)"
        artifacts = write_artifacts(p, mr)
        report = build_report(p, p.resolved.method, mr, artifacts, time.time() - t_start)
        return write_report(p.out, report)
    except BaseException as err:
        write_failure_report(p.out, spec, p.resolved, err, stage, code=p.code, started=p.started,
                             spec_dict=p.spec_dict, done=done, timing={**p.timing, "total_s": time.time() - t_start})
        raise
    finally:
        p.release()


def write_artifacts(p: Prepared, mr: MethodRun) -> dict:
    """The run's pictures and recording (rollouts plot, camera frames, rerun recording); their paths."""
    artifacts = {"plot": str(_plot(p, mr))}
    frames = _frames(p, mr)
    if frames:
        artifacts["frames"] = {"camera frames, first evaluation seed": str(frames)}
    if p.resolved.spec.eval.record_rerun:
        artifacts["rerun"] = str(_recording(p, mr))
    return artifacts


def _plot(p: Prepared, mr: MethodRun) -> Path:
    spec = p.resolved.spec
    panels = [("original policy", p.base_eps, p.base_modes)]
    panels += [(f"{mr.name} -> {target_label(t_)}", *mr.edited_eps[t_]) for t_ in spec.target_sets()]
    return plot_rollouts(p.resolved.task, panels, list(spec.modes), p.out / "rollouts.png",
                         title=f"{spec.name}: rollouts coloured by geometry mode")


def _frames(p: Prepared, mr: MethodRun) -> Path | None:
    rows = [("original", p.base_eps[0], p.base_modes[0])]
    rows += [(f"{mr.name} -> {target_label(t_)}", mr.edited_eps[t_][0][0], mr.edited_eps[t_][1][0])
             for t_ in p.resolved.spec.target_sets()]
    return save_frames(rows, p.out / "frames.png")


def _recording(p: Prepared, mr: MethodRun) -> Path:
    spec = p.resolved.spec
    groups = {"base": (p.base_eps, p.base_modes)}
    groups.update({f"{mr.name}/{target_label(t_)}": mr.edited_eps[t_] for t_ in spec.target_sets()})
    cams = {f"{g}/camera_first_seed/{k}": list(eps[0].observations[k])
            for g, (eps, _) in groups.items() for k in image_keys(eps[0])}
    return record_rollouts(p.resolved.task, groups, list(spec.modes), p.out / "rollouts.rrd", frames=cams)


def report_settings(spec: EditSpec) -> dict:
    """The report's ``settings``: every method section of the spec, dumped, and ``method`` (name, options)."""
    return {**{k: v.model_dump() for k, v in method_sections(spec).items()}, "method": spec.method.model_dump()}


def build_report(p: Prepared, method: EditMethod, mr: MethodRun, artifacts: dict, total_s: float) -> RunReport:
    """The run's report, the method's settings and its own section included."""
    r, spec = p.resolved, p.resolved.spec
    report = RunReport(
        name=spec.name, description=spec.description, task=r.task.name, modes=list(spec.modes),
        backbone=r.backbone.name, features=r.extractor.name, labeler=r.labeler.name, method=method.name,
        method_kind=method.kind, base=BaseRef(checkpoint=r.base_ref, digest=r.base_digest),
        editing_data=p.data.summary, settings=report_settings(spec),
        eval=_eval_info(spec),
        targets=mr.targets, summary=mr.summary, prepare=mr.prepare_info,
        latency=Latency(**mr.latency) if mr.latency is not None else None,
        timing={**p.timing, **mr.timing, "total_s": total_s}, artifacts=artifacts, code=p.code,
        environment=p.environment, started=p.started, loaded=loaded_checkpoints(r), spec=p.spec_dict, failed=None,
        method_settings=method_settings(method, spec))
    report.method_section = method_section(method, report)
    return report


def _eval_info(spec: EditSpec) -> EvalInfo:
    info = EvalInfo(seeds=spec.eval.seeds, seed_start=spec.eval.seed_start,
                    training_seeds=list(spec.eval.training_seeds), split=spec.eval.split)
    if spec.eval.robustness is not None:
        info.robustness = {**spec.eval.robustness.model_dump(), "seeds": len(robust_seeds(spec))}
    return info


def method_settings(method: EditMethod, spec: EditSpec) -> dict:
    """What the method says it runs with (``EditMethod.settings``); a failing hook is recorded, not raised."""
    try:
        return dict(method.settings(spec))
    except Exception as e:  # a method's report hook must not lose the run's report
        return {"error": f"{type(e).__name__}: {e}"}


def method_section(method: EditMethod, report: RunReport) -> list[str]:
    """The method's own part of report.md; a method whose hook fails gets the default, with the reason."""
    try:
        return [str(line) for line in method.report_section(report)]
    except Exception as e:
        return [f"Method `{method.name}` ({method.kind}); its report section could not be written "
                f"({type(e).__name__}: {e}).", ""]


def write_report(out: Path, report: RunReport) -> RunResult:
    """``report.md`` and ``report.json`` in ``out`` (each written atomically; the artifacts name both)."""
    jpath, mpath = out / "report.json", out / "report.md"
    report.artifacts = {**(report.artifacts or {}), "json": str(jpath), "markdown": str(mpath)}
    tmp_md = out / ".report.md.tmp"
    write_markdown(report, tmp_md)
    os.replace(tmp_md, mpath)
    write_atomic(jpath, report.to_json())
    return RunResult(report, jpath, mpath, out)
