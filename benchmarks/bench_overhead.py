"""Where an edit's time goes: one edit step alone vs the whole edit, simulator + policy alone vs the evaluation,
and how both grow (editing-data size, model size, rollouts, worker processes).

    python benchmarks/bench_overhead.py specs/push_t.yaml left overhead_push_t [--overwrite] [--quick]

Measured in one process on the spec's base policy and settings, for one target:

* **edit step alone**: the median of timed MoRE steps (retain + gated redirect forward, backward, AdamW) on batches
  drawn beforehand; **whole edit**: the method's own edit (``edit.steps``, held-out checks, checkpoint copies,
  progress); engine overhead ratio = whole edit wall / (steps run x step alone).
* **evaluation**: the closed-loop evaluation (``rollout_policy``) of the base policy; then the simulator alone (the
  same environments reset and stepped with the recorded actions, lock-step as in the evaluation) and the policy
  alone (``predict_action_chunk`` on the recorded observation batches, the same batch sizes); evaluation overhead
  ratio = evaluation wall / (simulator + policy).
* **scaling**: whole-edit time vs editing-data size (the spec's per-mode counts scaled), edit-step time vs model
  size (the backbone's config with narrower / wider layers, fresh weights), evaluation time vs rollouts and
  worker processes.

Writes ``benchmarks/results/<name>.json`` (the record: numbers, machine, load, the code fingerprint taken at the
start), ``<name>.md`` rendered from it (``scripts/bench_render.py``) and ``<name>.png`` (the scaling plots). An
existing result is refused before any work unless ``--overwrite``. Run it on an otherwise idle machine: wall times
include any concurrent work (the record keeps the load average at the start and at the end).
"""

from __future__ import annotations

import argparse
import copy
import dataclasses
import os
import platform
import statistics
import sys
import time
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "scripts"))

from bench_render import plot_overhead, render  # noqa: E402
from machine import cpu_name  # noqa: E402

from more_framework.atomic import write_text_atomic  # noqa: E402
from more_framework.engine import load_editing_data, loaded_checkpoints  # noqa: E402
from more_framework.eval.env_workers import EnvSet  # noqa: E402
from more_framework.eval.rollout import rollout_policy  # noqa: E402
from more_framework.method.edit import EditSettings, objective_on_batch  # noqa: E402
from more_framework.method.losses import target_mask  # noqa: E402
from more_framework.method.more import edit_policy, fit_mode_classifier  # noqa: E402
from more_framework.records import modules_used  # noqa: E402
from more_framework.resolve import resolve_spec  # noqa: E402
from more_framework.spec.loader import load_spec  # noqa: E402
from more_framework.zoo.provenance import code_fingerprint  # noqa: E402

RESULTS = ROOT / "benchmarks" / "results"


def _settings(edit) -> EditSettings:
    names = {f.name for f in dataclasses.fields(EditSettings)}
    return EditSettings(**{k: v for k, v in edit.model_dump().items() if k in names})


def step_alone(policy, extractor, classifier, data, target, s: EditSettings, repeats: int, warmup: int = 2) -> dict:
    """Median seconds of one edit step (forward of both terms, backward, AdamW) on batches drawn beforehand."""
    policy = copy.deepcopy(policy)
    policy.train()
    editable = {id(p) for p in policy.editable_parameters()}
    for p in policy.parameters():
        p.requires_grad_(id(p) in editable)
    for p in classifier.parameters():
        p.requires_grad_(False)
    params = [p for p in policy.parameters() if p.requires_grad]
    opt = torch.optim.AdamW(params, lr=s.lr, weight_decay=s.weight_decay)
    des, und = data.split_by_target(target, "train")
    in_target = target_mask([data.modes.index(m) for m in target], len(data.modes))
    gen = torch.Generator().manual_seed(0)
    batches = [(des.batch(torch.randint(0, len(des), (s.batch_size,), generator=gen)) if len(des) else None,
                und.batch(torch.randint(0, len(und), (s.batch_size,), generator=gen)) if len(und) else None)
               for _ in range(warmup + repeats)]
    times = []
    for i, (d, u) in enumerate(batches):
        t0 = time.perf_counter()
        loss = objective_on_batch(policy, extractor, classifier, d, u, in_target, s, generator=gen).total
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        if i >= warmup:
            times.append(time.perf_counter() - t0)
    return {"median_s": statistics.median(times), "min_s": min(times), "repeats": repeats,
            "parameters": int(sum(p.numel() for p in policy.parameters())),
            "trained_parameters": int(sum(p.numel() for p in params))}


def whole_edit(r, spec, base, data, target, seed: int = 0) -> dict:
    """MoRE's classifier fit and edit as the method runs them (timed apart)."""
    t0 = time.perf_counter()
    clf = fit_mode_classifier(r.extractor, base, data, spec.classifier, seed=seed)
    t_clf = time.perf_counter() - t0
    t0 = time.perf_counter()
    res = edit_policy(base, r.extractor, clf.classifier, data, tuple(target), spec.edit, seed=seed)
    t_edit = time.perf_counter() - t0
    return {"classifier_fit_s": t_clf, "edit_wall_s": t_edit, "steps_run": res.steps_run,
            "best_step": res.best_step, "classifier": clf.classifier}


def _batch(obs_windows: list[list[dict]], device) -> dict:
    keys = obs_windows[0][0].keys()
    return {k: torch.as_tensor(np.stack([np.stack([o[k] for o in w]) for w in obs_windows]), device=device)
            for k in keys}


def eval_alone(task, policy, episodes, seeds, split: str) -> dict:
    """The simulator alone (recorded actions replayed lock-step) and the policy alone (its calls on the recorded
    observations, batch sizes as in the evaluation)."""
    n_act, n_obs = policy.n_action_steps, policy.n_obs_steps
    lengths = [len(e) for e in episodes]
    envs = EnvSet(task, seeds, split)
    t0 = time.perf_counter()
    envs.reset()
    k, n_chunks = 0, 0
    while True:
        chunks = {i: np.asarray(episodes[i].actions[k:k + n_act]) for i in range(len(seeds)) if lengths[i] > k}
        if not chunks:
            break
        envs.step_chunks(chunks)
        n_chunks += 1
        k += n_act
    sim_s = time.perf_counter() - t0
    envs.close()

    device = next(policy.parameters()).device
    gen = torch.Generator(device=device).manual_seed(0)
    calls = []
    k = 0
    while any(n > k for n in lengths):
        active = [i for i in range(len(seeds)) if lengths[i] > k]
        wins = [[_obs_at(episodes[i], max(0, t)) for t in range(k - n_obs + 1, k + 1)] for i in active]
        calls.append(_batch(wins, device))
        k += n_act
    policy.eval()
    t0 = time.perf_counter()
    with torch.no_grad():
        for b in calls:
            policy.predict_action_chunk(b, generator=gen)
    policy_s = time.perf_counter() - t0
    return {"simulator_s": sim_s, "policy_s": policy_s, "policy_calls": len(calls), "chunks_stepped": n_chunks}


def _obs_at(episode, t: int) -> dict:
    """The observation at step ``t`` of a recorded episode (a dict of arrays)."""
    return {k: v[t] for k, v in episode.observations.items()}


def eval_scaling(task, policy, seed_start: int, split: str, counts: list[int], workers: list[int]) -> list[dict]:
    rows = []
    for w in workers:
        for n in counts:
            seeds = list(range(seed_start, seed_start + n))
            t0 = time.perf_counter()
            eps = rollout_policy(task, policy, seeds, split=split, sample_seed=0, workers=w)
            rows.append({"rollouts": n, "workers": w, "wall_s": time.perf_counter() - t0,
                         "env_steps": int(sum(len(e) for e in eps))})
    return rows


def model_scaling(r, spec, base, data, target, s: EditSettings, widths: list[float], repeats: int) -> list[dict]:
    """Edit-step time of the backbone's architecture at other widths (fresh weights, the base's normalisers)."""
    cfg = base.config
    dims = getattr(cfg, "down_dims", None)
    if dims is None:
        return []
    rows = []
    for f in widths:
        c = dataclasses.replace(cfg, down_dims=tuple(max(8, int(round(d * f / 8)) * 8) for d in dims))
        p = type(base)(c)
        p.load_state_dict({k: v for k, v in base.state_dict().items() if "normalizer" in k}, strict=False)
        st = step_alone(p, r.extractor, _fresh_classifier(spec, p, r, data), data, target, s, repeats)
        rows.append({"width_factor": f, "down_dims": list(c.down_dims), **st})
    return rows


def _fresh_classifier(spec, policy, r, data):
    """The spec's classifier architecture for this policy's feature size (fresh weights: only its cost matters)."""
    from more_framework.method.classifier import ModeClassifier

    with torch.no_grad():
        feat = r.extractor.features(policy, data.train.batch(torch.arange(2))).shape[-1]
    return ModeClassifier(feat, len(data.modes), hidden=spec.classifier.hidden, blocks=spec.classifier.blocks)


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("spec")
    ap.add_argument("target")
    ap.add_argument("name")
    ap.add_argument("--overwrite", action="store_true", help="replace an existing result of that name")
    ap.add_argument("--quick", action="store_true", help="a few steps and rollouts: checks the script, not a result")
    a = ap.parse_args(argv)
    os.environ.setdefault("MORE_PROGRESS", "0")
    path = RESULTS / f"{a.name}.json"
    if path.exists() and not a.overwrite:
        print(f"{path} exists; pass --overwrite to replace it")
        return 2
    load_start = os.getloadavg()[0]
    over = [f"targets=[[{a.target}]]", "method.name=more"] + (["edit.steps=4", "edit.val_every=2",
                                                               "classifier.max_epochs=2", "eval.seeds=4"]
                                                              if a.quick else [])
    spec = load_spec(ROOT / a.spec, over)
    r = resolve_spec(spec)
    code = code_fingerprint([r.task, r.backbone, r.extractor, r.labeler, r.method])  # before any work
    started = time.strftime("%Y-%m-%dT%H:%M:%S%z")
    base = r.load_base()
    target = (a.target,)
    data = load_editing_data(r, spec, base)
    s = _settings(spec.edit)
    repeats = 3 if a.quick else 12

    w = whole_edit(r, spec, base, data, target)
    clf = w.pop("classifier")
    st = step_alone(base, r.extractor, clf, data, target, s, repeats)
    threads = torch.get_num_threads()
    by_threads = {}
    for n in sorted({1, threads}):  # the same step at one thread and at the default
        torch.set_num_threads(n)
        by_threads[str(n)] = step_alone(base, r.extractor, clf, data, target, s, repeats)["median_s"]
    torch.set_num_threads(threads)
    st["median_s_by_threads"] = by_threads
    edit = {**w, "steps": s.steps, "batch_size": s.batch_size, "val_every": s.val_every, "patience": s.patience,
            "step_alone": st, "overhead_ratio": w["edit_wall_s"] / ((w["steps_run"] or s.steps) * st["median_s"])}

    seeds = list(range(spec.eval.seed_start, spec.eval.seed_start + spec.eval.seeds))
    split = spec.eval.split
    t0 = time.perf_counter()
    eps = rollout_policy(r.task, base, seeds, split=split, sample_seed=0, workers=0)
    eval_wall = time.perf_counter() - t0
    alone = eval_alone(r.task, base, eps, seeds, split)
    ev = {"rollouts": len(eps), "env_steps": int(sum(len(e) for e in eps)), "wall_s": eval_wall, "workers": 0,
          **alone, "overhead_ratio": eval_wall / (alone["simulator_s"] + alone["policy_s"])}

    fracs = [0.5, 1.0] if a.quick else [0.25, 0.5, 1.0]
    data_rows = []
    per_mode = dict(spec.data.per_mode or {})
    for f in fracs:
        pm = {m: max(2, int(round(n * f))) for m, n in per_mode.items()}
        sp = load_spec(ROOT / a.spec, over + [f"data.per_mode.{m}={n}" for m, n in pm.items()]
                       + [f"edit.steps={4 if a.quick else 50}"])
        rr = resolve_spec(sp)
        d = load_editing_data(rr, sp, base)
        ww = whole_edit(rr, sp, base, d, target)
        ww.pop("classifier")
        data_rows.append({"per_mode": pm, "fraction": f, "train_windows": len(d.train), "val_windows": len(d.val),
                          **ww})
    model_rows = model_scaling(r, spec, base, data, target, s, [0.5, 1.0, 2.0], 3 if a.quick else 6)
    counts = [4, 8] if a.quick else [10, 25, 50, 100]
    eval_rows = eval_scaling(r.task, base, spec.eval.seed_start, split, counts, [0, 2])

    out = {
        "benchmark": "overhead", "spec": a.spec, "target": a.target, "quick": a.quick,
        "command": "python benchmarks/bench_overhead.py " + " ".join(argv),
        "machine": {"cpu": cpu_name(), "cpus": os.cpu_count(), "torch_threads": torch.get_num_threads(),
                    "torch": torch.__version__, "python": platform.python_version(),
                    "load_average_1min_at_start": load_start, "load_average_1min_at_end": os.getloadavg()[0]},
        "base": r.base_entry.ref if r.base_entry else str(r.base_path),
        "parameters": int(sum(p.numel() for p in base.parameters())),
        "edit": edit, "eval": ev, "scaling": {"edit_vs_data": data_rows, "step_vs_model": model_rows,
                                              "eval_vs_rollouts": eval_rows},
        "date": time.strftime("%Y-%m-%d"), "code": code, "started": started, "loaded": loaded_checkpoints(r),
        "modules_used": modules_used(),
    }
    RESULTS.mkdir(parents=True, exist_ok=True)
    import json

    write_text_atomic(path, json.dumps(out, indent=1) + "\n", replace=a.overwrite)
    plot_overhead(out, path.with_suffix(".png"))
    md = render(out, a.name)
    write_text_atomic(path.with_suffix(".md"), md, replace=True)
    print(md)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
