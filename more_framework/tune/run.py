"""`more tune`: run MoRE's edit for every point of a grid of ``edit.*`` settings and choose one by the rule of
:mod:`.select`, from held-out editing data only (no simulator, no evaluation).

Per training seed the classifier is fitted once (it does not depend on the edit's settings); each candidate then
edits toward every target of the spec and is scored on the held-out editing windows
(:func:`~more_framework.method.held_out.held_out_scores`). The result is a report (a ``tune`` record): every
candidate's scores, the rule, the threshold and the choice, with the code fingerprint taken at the start, the
resolved spec, the environment and the digest of the base checkpoint.
"""

from __future__ import annotations

import copy
import dataclasses
import time
from pathlib import Path
from typing import Any

import torch
import yaml

from ..data.editing import EditingData
from ..engine import load_editing_data, load_policies, loaded_checkpoints
from ..eval.offline import initial_share
from ..method.edit import interpolate_weights
from ..method.held_out import held_out_scores
from ..method.more import edit_policy, fit_mode_classifier
from ..progress import console
from ..resolve import resolve_spec
from ..spec.loader import SpecError, load_spec, spec_to_dict
from ..sweep.schema import grid_points
from ..zoo.provenance import code_fingerprint, environment_info
from .select import SHARE, choose, summarise_candidate

#: the seed offset of the held-out scoring noise (apart from the edit's own held-out checks)
SCORE_SEED = 20_000


def parse_grid(items: list[str], source: str = "--grid") -> dict[str, list[Any]]:
    """``["edit.gamma=0.005,0.01", "edit.anchor=[0, 1]"]`` -> ``{"edit.gamma": [0.005, 0.01], ...}``; each value is
    read as YAML. Only ``edit.*`` fields can be tuned (the classifier and the data stay those of the spec)."""
    grid: dict[str, list[Any]] = {}
    problems = []
    for item in items:
        key, sep, raw = item.partition("=")
        key, raw = key.strip(), raw.strip()
        if not sep or not key or not raw:
            problems.append(f"{item!r}: expected FIELD=V1,V2,... (e.g. edit.gamma=0.005,0.01)")
            continue
        if not key.startswith("edit.") or key.count(".") != 1:
            problems.append(f"{key}: only fields of the edit section can be tuned (edit.gamma, edit.anchor, ...)")
            continue
        if key in grid:
            problems.append(f"{key}: given twice")
            continue
        values = yaml.safe_load(raw) if raw.startswith("[") else [yaml.safe_load(v) for v in raw.split(",")]
        values = [_number(v) for v in values] if isinstance(values, list) else values
        if not isinstance(values, list) or not values:
            problems.append(f"{key}: no values in {raw!r}")
            continue
        grid[key] = values
    if not grid and not problems:
        problems.append("no grid: give at least one --grid edit.FIELD=V1,V2,...")
    if problems:
        raise SpecError(source, problems)
    return grid


def _number(value: Any) -> Any:
    """YAML 1.1 reads ``1e-3`` as a string: a value that is a number is one."""
    if isinstance(value, str):
        try:
            return float(value)
        except ValueError:
            return value
    return value


def _override(axis: str, value: Any) -> str:
    return f"{axis}={yaml.safe_dump(value, default_flow_style=True).strip().removesuffix('...').strip()}"


def candidate_specs(path: Path, overrides: list[str], grid: dict[str, list[Any]]) -> tuple[Any, list, list[dict]]:
    """The spec, each candidate's spec (validated: a bad value is a spec error naming the field) and the
    candidates; refused before any work unless the spec's method is MoRE."""
    spec = load_spec(path, overrides)
    if spec.method.name != "more":
        raise SpecError(str(path), [f"method.name: {spec.method.name!r}; `more tune` chooses MoRE's edit settings "
                                    "(method.name=more)"])
    points = grid_points(grid)
    specs = [load_spec(path, overrides + [_override(a, v) for a, v in c.items()]) for c in points]
    if any(getattr(s.edit, "anchor_rollouts", None) is not None for s in [spec, *specs]):
        raise SpecError(str(path), ["edit.anchor_rollouts: the anchor on the base's rollouts runs the simulator, "
                                    "and `more tune` chooses without a rollout; tune without it (the anchor on the "
                                    "demonstrations' windows can be in the grid)"])
    return spec, specs, points


def _check_anchor(base, data: EditingData, specs: list) -> None:
    """An anchored candidate needs the backbone's anchor_loss: tried on two windows before any work."""
    if not any(s.edit.anchor for s in specs):
        return
    batch = data.train.batch(torch.arange(min(2, len(data.train))))
    try:
        with torch.no_grad():
            base.anchor_loss(batch, base)
    except NotImplementedError as e:
        raise ValueError(f"edit.anchor > 0 in the grid: {e}") from None


#: the redirect scores R the rule can use: ``windows`` (the held-out undesired-mode windows' features under the edited
#: policy, :mod:`more_framework.method.held_out`) or ``initial`` (the share of sampled chunks at the held-out episodes'
#: initial states put in S, :func:`more_framework.eval.offline.initial_share`: the offline estimate that tracked
#: closed-loop SR on Push-T and Push-Wall, docs/evaluation.md)
SCORES = ("windows", "initial")


def _edit_key(cfg, target) -> tuple:
    return tuple(target), cfg.model_copy(update={"interpolate": None}).model_dump_json()


def _edit(cache: dict | None, base, extractor, classifier, data: EditingData, target, cfg, seed: int):
    """The candidate's edit. Candidates that differ only by ``edit.interpolate`` share one edit, run without the
    interpolation, and each gets its own interpolated copy: the same policies as separate runs would give (same
    seed, same steps), for the cost of one."""
    factor = getattr(cfg, "interpolate", None)
    if cache is None or isinstance(factor, list):  # a list is chosen inside the edit, from its held-out loss
        return edit_policy(base, extractor, classifier, data, target, cfg, seed=seed)
    key = _edit_key(cfg, target)
    if key not in cache:
        cache[key] = edit_policy(base, extractor, classifier, data, target,
                                 cfg.model_copy(update={"interpolate": None}), seed=seed)
    res = cache[key]
    if factor is None:
        return res
    policy = copy.deepcopy(res.policy)
    interpolate_weights(policy, base, list(policy.parameters()), factor)
    return dataclasses.replace(res, policy=policy)


def run_tune(path: Path, overrides: list[str], grid: dict[str, list[Any]], seeds: list[int] | None = None,
             share: float = SHARE, draws: int = 4, score: str = "windows") -> dict:
    """Run every candidate and choose; returns the tune report (see the module docstring)."""
    if score not in SCORES:
        raise ValueError(f"unknown redirect score {score!r}; scores: {', '.join(SCORES)}")
    spec, specs, points = candidate_specs(path, overrides, grid)
    seeds = list(spec.eval.training_seeds[:1]) if seeds is None else list(seeds)
    if not seeds:
        raise ValueError("no training seeds to tune on")
    r = resolve_spec(spec, source=str(path))
    problems = list(dict.fromkeys(p for cs in specs for p in r.method.spec_problems(cs) or []))
    if problems:  # a candidate's own combination the method cannot run (e.g. a factor in a bfloat16 runtime)
        raise SpecError(str(path), problems)
    threads_before = torch.get_num_threads()
    if spec.runtime.threads is not None:
        torch.set_num_threads(spec.runtime.threads)
    code = code_fingerprint([r.task, r.backbone, r.extractor, r.labeler, r.method])  # before any work
    started = time.strftime("%Y-%m-%dT%H:%M:%S%z")
    t_start = time.time()
    try:
        loaded = load_policies(r, spec, str(path))
        base = loaded.runtime_base
        data = load_editing_data(r, spec, loaded.base)
        _check_anchor(base, data, specs)
        console.print(f"[bold]more tune[/bold] {spec.name}: {len(points)} candidates x {len(spec.target_sets())} "
                      f"targets x {len(seeds)} training seed(s), on {data.summary['val_windows']} held-out windows")
        rows: list[list[dict]] = [[] for _ in points]
        classifiers = {}
        for seed in seeds:
            t = time.time()
            clf = fit_mode_classifier(r.extractor, base, data, spec.classifier, seed=seed)
            classifiers[str(seed)] = {"val_accuracy": clf.val_accuracy, "best_epoch": clf.best_epoch,
                                      "wall_s": time.time() - t}
            # with edit.interpolate in the grid: one edit per setting that candidates differ from only by it
            # (run grouped by that setting, so that each edit is dropped once its last factor is scored)
            edits: dict | None = {} if "edit.interpolate" in grid else None
            order = list(range(len(specs)))
            if edits is not None:
                group = {}
                for i, cs in enumerate(specs):
                    group.setdefault(_edit_key(cs.edit, ()), i)
                order.sort(key=lambda i: (group[_edit_key(specs[i].edit, ())], i))
            last_use = {_edit_key(specs[i].edit, t): i for i in order for t in specs[i].target_sets()}
            for i in order:
                point, cs = points[i], specs[i]
                for target in cs.target_sets():
                    res = _edit(edits, base, r.extractor, clf.classifier, data, target, cs.edit, seed)
                    sc = held_out_scores(res.policy, base, r.extractor, clf.classifier, data, target,
                                         seed=SCORE_SEED + seed, draws=draws)
                    if score == "initial":  # R from the initial states; the windows' view is kept beside it
                        sc["redirected_windows"], sc["redirected_windows_base"] = sc["redirected"], \
                            sc["redirected_base"]
                        sc["redirected"], sc["redirected_base"] = (
                            initial_share(p, r.extractor, clf.classifier, data, target, seed=SCORE_SEED + seed)
                            for p in (res.policy, base))
                    rows[i].append({"target": list(target), "training_seed": seed, "best_step": res.best_step,
                                    "steps_run": res.steps_run, "edit_wall_s": res.wall_s, **sc})
                    console.print(f"  {_label(point)} -> {'+'.join(target)} (seed {seed}): redirected "
                                  f"{sc['redirected']:.3f} (base {sc['redirected_base']:.3f}), retain loss x"
                                  f"{sc['retain_ratio']:.3f}")
                if edits is not None:  # an edit no later candidate shares is not kept
                    for k in [k for k, last in last_use.items() if last == i]:
                        edits.pop(k, None)
        summaries = [summarise_candidate(x) for x in rows]
        choice = choose(summaries, share)
        environment = environment_info()  # under the run's thread count, before it is restored
    finally:
        torch.set_num_threads(threads_before)
    chosen = points[choice.index]
    return {
        "name": spec.name, "task": r.task.name, "backbone": r.backbone.name, "base": r.base_ref,
        "grid": grid, "training_seeds": seeds, "draws": draws,
        "rule": {"score": score, "share": share, "redirect_threshold": choice.threshold,
                 "redirected_base": choice.redirect_base,
                 "eligible": list(choice.eligible)},
        "candidates": [{"settings": p, **s, "per_target": x} for p, s, x in zip(points, summaries, rows)],
        "chosen": {"index": choice.index, "settings": chosen,
                   "overrides": [_override(a, v) for a, v in chosen.items()]},
        "classifier": classifiers, "editing_data": data.summary,
        "timing": {"total_s": time.time() - t_start},
        "code": code, "environment": environment, "started": started, "loaded": loaded_checkpoints(r),
        "spec": spec_to_dict(spec),
    }


def _label(point: dict[str, Any]) -> str:
    return ", ".join(f"{k.removeprefix('edit.')} {v}" for k, v in point.items())
