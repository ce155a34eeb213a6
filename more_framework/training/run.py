"""``more train``: train a backbone on (optionally mode-filtered) demonstrations, evaluate it closed-loop, and
publish it to the zoo with provenance. With ``keep_modes`` this is the filtered-retrain reference."""

from __future__ import annotations

import hashlib
import json
import time

import torch

from ..data.episodes import load_episodes
from ..data.windows import make_windows
from ..eval.metrics import avg_max, rollout_summary
from ..eval.rollout import rollout_policy
from ..plugin_api.manager import PluginError, default_registry
from ..progress import console
from ..report.plots import plot_rollouts
from ..resolve import find_path
from ..spec.loader import SpecError
from ..spec.train_schema import TrainSpec
from ..zoo.provenance import code_fingerprint, dataset_fingerprint, environment_info
from ..zoo.store import ZooStore
from .trainer import TrainRecipe, check_state_dir, train_policy


def _state_key(spec: TrainSpec, recipe: TrainRecipe, data_fp: str, kept: list[int]) -> str:
    """What a training snapshot belongs to: everything that changes the weights (not the evaluation, the
    publishing or where outputs go)."""
    d = spec.model_dump(mode="json")
    for k in ("description", "eval", "publish", "state_dir", "output_dir", "targets", "zoo", "name"):
        d.pop(k, None)
    d["recipe"] = {k: list(v) if isinstance(v, tuple) else v for k, v in recipe.__dict__.items()
                   if k not in ("checkpoint_every", "log_every")}
    d["data_fingerprint"], d["episodes_kept"] = data_fp, kept
    return hashlib.sha256(json.dumps(d, sort_keys=True).encode()).hexdigest()


def run_training(spec: TrainSpec, source: str = "<spec>") -> dict:
    t0 = time.time()
    started = time.strftime("%Y-%m-%dT%H:%M:%S%z")
    reg = default_registry()
    try:
        task = reg.create("task", spec.task.name, spec.task.options)
        backbone = reg.create("backbone", spec.backbone.name)
        labeler = reg.create("labeler", spec.labeler.name, spec.labeler.options)
    except PluginError as e:
        raise SpecError(source, [str(e)]) from None
    # the code that computes this run's numbers, fingerprinted before any of it runs
    code = code_fingerprint([task, backbone, labeler])
    environment = environment_info()
    if spec.keep_modes:
        bad = [m for m in spec.keep_modes if m not in task.modes]
        if bad:
            raise SpecError(source, [f"keep_modes: {bad} are not modes of {task.name!r} ({list(task.modes)})"])
    # before any work: a state_dir that is not a training state, or that another training holds, is refused
    state_dir = check_state_dir(find_path(".") / spec.state_dir.format(name=spec.name))
    dataset = find_path(spec.dataset)
    if not dataset.is_dir():
        raise SpecError(source, [f"dataset: {spec.dataset!r} does not exist; make it with `more demos {task.name}`"])
    episodes, meta = load_episodes(dataset)
    labels = labeler.label(episodes, task)
    keep = [i for i, (e, m) in enumerate(zip(episodes, labels))
            if (e.success or not spec.only_successful) and (not spec.keep_modes or m in spec.keep_modes)]
    if not keep:
        raise SpecError(source, ["no episode is left after filtering (keep_modes / only_successful)"])
    episodes = [episodes[i] for i in keep]
    kept_labels = [labels[i] for i in keep]
    counts = {m: kept_labels.count(m) for m in task.modes}
    console.print(f"[bold]more train[/bold] {spec.name}: {len(episodes)} demonstrations {counts}")

    obs_shapes = {k: tuple(v.shape[1:]) for k, v in episodes[0].observations.items()}
    data_fp = dataset_fingerprint(dataset)
    # seeded before the model is built: the same spec and seed give the same initial and final weights
    torch.manual_seed(spec.seed)
    policy = backbone.build(spec.backbone.config, obs_shapes=obs_shapes, action_dim=episodes[0].actions.shape[1])
    windows = make_windows(episodes, policy.n_obs_steps, policy.horizon)
    recipe = TrainRecipe.from_dict({**backbone.default_training(), **spec.training})
    if not (state_dir / "state.json").exists():
        policy.fit_normalizers(windows.obs, windows.action)
    out = find_path(".") / spec.output_dir.format(name=spec.name)
    out.mkdir(parents=True, exist_ok=True)
    key = _state_key(spec, recipe, data_fp, [k for k in keep])
    summary = train_policy(policy, windows, recipe, seed=spec.seed, state_dir=state_dir,
                           description=f"train {spec.name}", state_key=key, code=code)

    seeds = list(range(spec.eval.seed_start, spec.eval.seed_start + spec.eval.seeds))
    eps = rollout_policy(task, policy, seeds, split=spec.eval.split, sample_seed=spec.seed,
                         description=f"eval: {spec.name}")
    modes = [task.geometry_mode(e) for e in eps]
    targets = [tuple(t) for t in spec.targets] if spec.targets else [(m,) for m in task.modes]
    rows = {"+".join(t): rollout_summary([e.success for e in eps], modes, t) for t in targets}
    metrics = {
        "targets": rows,
        "sr": avg_max([r["sr"] for r in rows.values()]),
        "tcr": rows[next(iter(rows))]["tcr"],
        "modes": rows[next(iter(rows))]["modes"],
        "eval_seeds": [seeds[0], seeds[-1]],
    }
    console.print(f"eval: TCR {metrics['tcr']:.1f}, modes {metrics['modes']}, SR per target "
                  + ", ".join(f"{k} {v['sr']:.1f}" for k, v in rows.items()))
    plot_rollouts(task, [(spec.name, eps, modes)], list(task.modes), out / "rollouts.png")

    entry_ref = None
    if spec.publish.enabled:
        zoo = ZooStore(find_path(spec.publish.zoo or spec.zoo))
        prov = {
            "kind": "filtered_retrain" if spec.keep_modes else "base",
            "backbone": backbone.name,
            "task": task.name,
            "parent": None,
            "spec": spec.model_dump(mode="json"),
            "training": {"recipe": recipe.__dict__, "seed": spec.seed, "steps": summary["steps"],
                         "wall_s": summary["wall_s"], "segments": summary["segments"], "final_loss": summary["log"][-1]["loss"] if summary["log"]
                         else None},
            "data": {"dataset": str(spec.dataset), "fingerprint": data_fp,
                     "episodes": counts, "keep_modes": spec.keep_modes},
            "code": code,
            "environment": environment,
            "metrics": metrics,
        }
        entry_ref = zoo.publish(spec.publish.name, lambda d: backbone.save(policy, d), prov).ref
        console.print(f"published {entry_ref}")
    report = {"name": spec.name, "kind": "filtered_retrain" if spec.keep_modes else "base",
              "task": task.name, "backbone": backbone.name, "metrics": metrics, "zoo_entry": entry_ref,
              "training": summary, "recipe": {k: list(v) if isinstance(v, tuple) else v
                                              for k, v in recipe.__dict__.items()},
              "data": {"dataset": str(spec.dataset), "fingerprint": data_fp, "episodes": counts,
                       "keep_modes": spec.keep_modes},
              "eval": {"seeds": spec.eval.seeds, "seed_start": spec.eval.seed_start, "split": spec.eval.split},
              "code": code, "environment": environment, "started": started, "spec": spec.model_dump(mode="json"),
              "wall_s": time.time() - t0}
    (out / "report.json").write_text(json.dumps(report, indent=2, default=float))
    return report
