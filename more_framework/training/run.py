"""``more train``: train a backbone on (optionally mode-filtered) demonstrations, evaluate it closed-loop, and
publish it to the zoo with provenance. With ``keep_modes`` this is the filtered-retrain reference.

:func:`run_training` is the sequence of the steps below, each a function with one job: create the plugins,
resolve the recipe, load and filter the demonstrations, build the policy, train, evaluate, publish, report.
"""

from __future__ import annotations

import hashlib
import json
import time
from dataclasses import dataclass
from pathlib import Path

import torch

from ..data.episodes import Episode, load_episodes
from ..data.windows import Windows, make_windows
from ..eval.metrics import avg_max, rollout_summary
from ..eval.rollout import rollout_policy
from ..plugin_api.interfaces import Backbone, Labeler, Policy, Task
from ..plugin_api.manager import PluginError, default_registry
from ..progress import console
from ..report.plots import plot_rollouts
from ..resolve import find_path
from ..runtime import device_problems, resolve_device
from ..spec.loader import SpecError
from ..spec.train_schema import TrainSpec
from ..zoo.provenance import code_fingerprint, dataset_fingerprint, environment_info
from ..zoo.store import ZooStore
from .recipe import ResolvedRecipe, TrainRecipe, resolve_recipe
from .trainer import check_state_dir, train_policy


@dataclass
class TrainingData:
    """The demonstrations a training uses, after labeling and filtering."""

    dataset: Path
    episodes: list[Episode]
    kept: list[int]  # indices of the kept episodes in the dataset
    counts: dict[str, int]  # kept episodes per mode
    fingerprint: str


def _state_key(spec: TrainSpec, recipe: TrainRecipe, data_fp: str, kept: list[int]) -> str:
    """What a training snapshot belongs to: everything that changes the weights (not the evaluation, the
    publishing or where outputs go)."""
    d = spec.model_dump(mode="json")
    for k in ("description", "eval", "publish", "state_dir", "output_dir", "targets", "zoo", "name", "device"):
        d.pop(k, None)
    d["recipe"] = {k: v for k, v in recipe.to_dict().items() if k not in ("checkpoint_every", "log_every")}
    d["data_fingerprint"], d["episodes_kept"] = data_fp, kept
    return hashlib.sha256(json.dumps(d, sort_keys=True).encode()).hexdigest()


def _kind(spec: TrainSpec) -> str:
    return "filtered_retrain" if spec.keep_modes else "base"


def create_plugins(spec: TrainSpec, source: str) -> tuple[Task, Backbone, Labeler]:
    """The task, backbone and labeler the spec names; a missing plugin or a bad option is a SpecError."""
    reg = default_registry()
    try:
        task = reg.create("task", spec.task.name, spec.task.options)
        backbone = reg.create("backbone", spec.backbone.name)
        labeler = reg.create("labeler", spec.labeler.name, spec.labeler.options)
    except PluginError as e:
        raise SpecError(source, [str(e)]) from None
    if spec.keep_modes:
        bad = [m for m in spec.keep_modes if m not in task.modes]
        if bad:
            raise SpecError(source, [f"keep_modes: {bad} are not modes of {task.name!r} ({list(task.modes)})"])
    return task, backbone, labeler


def training_recipe(spec: TrainSpec, backbone: Backbone, source: str = "<spec>") -> ResolvedRecipe:
    """The recipe this spec trains with: the spec's ``training`` keys over the backbone's ``default_training()``
    over the framework defaults, with the source of each value (``more train --show-recipe`` prints it)."""
    overrides = spec.training.model_dump(exclude_unset=True)
    return resolve_recipe(backbone.name, backbone.default_training(), overrides, source)


def load_training_data(spec: TrainSpec, task: Task, labeler: Labeler, source: str) -> TrainingData:
    """Load the dataset, label its episodes and keep those the spec asks for (successful ones, of
    ``keep_modes``); an absent dataset or an empty selection is a SpecError."""
    if not isinstance(spec.dataset, str):
        return _lerobot_training_data(spec, task, labeler, source)
    dataset = find_path(spec.dataset)
    if not dataset.is_dir():
        raise SpecError(source, [f"dataset: {spec.dataset!r} does not exist; make it with `more demos {task.name}`"])
    episodes, _ = load_episodes(dataset)
    return _select_training_data(spec, task, labeler, source, dataset, episodes, dataset_fingerprint(dataset))


def _lerobot_training_data(spec: TrainSpec, task: Task, labeler: Labeler, source: str) -> TrainingData:
    from ..data.lerobot_episodes import load_lerobot_episodes
    from ..data.lerobot_format import LeRobotFormatError

    root = find_path(spec.dataset.root)
    try:
        episodes, _ = load_lerobot_episodes(spec.dataset, list(task.modes), root=root)
    except (LeRobotFormatError, ValueError) as e:
        raise SpecError(source, [f"dataset: {e}"]) from None
    return _select_training_data(spec, task, labeler, source, root, episodes, dataset_fingerprint(root))


def _select_training_data(spec: TrainSpec, task: Task, labeler: Labeler, source: str, dataset: Path,
                          episodes: list[Episode], fingerprint: str) -> TrainingData:
    labels = labeler.label(episodes, task)
    keep = [i for i, (e, m) in enumerate(zip(episodes, labels))
            if (e.success or not spec.only_successful) and (not spec.keep_modes or m in spec.keep_modes)]
    if not keep:
        raise SpecError(source, ["no episode is left after filtering (keep_modes / only_successful)"])
    kept_labels = [labels[i] for i in keep]
    counts = {m: kept_labels.count(m) for m in task.modes}
    return TrainingData(dataset, [episodes[i] for i in keep], keep, counts, fingerprint)


def build_policy(spec: TrainSpec, backbone: Backbone, data: TrainingData) -> tuple[Policy, Windows]:
    """A freshly initialised policy (seeded: the same spec and seed give the same initial weights) and the
    training windows cut with its observation and action horizons."""
    ep = data.episodes[0]
    obs_shapes = {k: tuple(v.shape[1:]) for k, v in ep.observations.items()}
    torch.manual_seed(spec.seed)
    policy = backbone.build(spec.backbone.config, obs_shapes=obs_shapes, action_dim=ep.actions.shape[1])
    return policy, make_windows(data.episodes, policy.n_obs_steps, policy.horizon)


def train(spec: TrainSpec, policy: Policy, windows: Windows, recipe: TrainRecipe, data: TrainingData,
          state_dir: Path, code: dict, device: torch.device | None = None) -> dict:
    """Fit the normalisers (unless resuming), move ``policy`` to ``device`` and train it there in place,
    snapshotting into ``state_dir``; returns the training summary of
    :func:`~more_framework.training.trainer.train_policy`."""
    if not (state_dir / "state.json").exists():
        policy.fit_normalizers(windows.obs, windows.action)
    if device is not None:
        policy.to(device)
    key = _state_key(spec, recipe, data.fingerprint, list(data.kept))
    return train_policy(policy, windows, recipe, seed=spec.seed, state_dir=state_dir,
                        description=f"train {spec.name}", state_key=key, code=code)


def evaluate(spec: TrainSpec, task: Task, policy: Policy, out: Path) -> dict:
    """Closed-loop rollouts of the trained policy: SR per target, TCR and modes; the rollouts' plot in ``out``."""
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
    return metrics


def _data_section(spec: TrainSpec, data: TrainingData) -> dict:
    dataset = spec.dataset if isinstance(spec.dataset, str) else spec.dataset.model_dump()
    return {"dataset": dataset, "fingerprint": data.fingerprint, "episodes": data.counts, "keep_modes": spec.keep_modes}


def publish(spec: TrainSpec, task: Task, backbone: Backbone, policy: Policy, resolved: ResolvedRecipe,
            data: TrainingData, summary: dict, metrics: dict, code: dict, environment: dict) -> str | None:
    """Publish the trained policy to the zoo with its provenance (unless ``publish.enabled`` is false);
    returns the entry's reference."""
    if not spec.publish.enabled:
        return None
    zoo = ZooStore(find_path(spec.publish.zoo or spec.zoo))
    prov = {
        "kind": _kind(spec),
        "backbone": backbone.name,
        "task": task.name,
        "parent": None,
        "spec": spec.model_dump(mode="json"),
        "training": {"recipe": resolved.recipe.to_dict(), "recipe_sources": resolved.sources, "seed": spec.seed,
                     "steps": summary["steps"], "wall_s": summary["wall_s"], "segments": summary["segments"],
                     "final_loss": summary["log"][-1]["loss"] if summary["log"] else None},
        "data": _data_section(spec, data),
        "code": code,
        "environment": environment,
        "metrics": metrics,
    }
    policy.to("cpu")  # the checkpoint holds CPU tensors, wherever it trained
    ref = zoo.publish(spec.publish.name, lambda d: backbone.save(policy, d), prov).ref
    console.print(f"published {ref}")
    return ref


def write_report(out: Path, spec: TrainSpec, task: Task, backbone: Backbone, resolved: ResolvedRecipe,
                 data: TrainingData, summary: dict, metrics: dict, entry_ref: str | None, code: dict,
                 environment: dict, started: str, t0: float) -> dict:
    """The run's report, written to ``out/report.json`` and returned."""
    report = {"name": spec.name, "kind": _kind(spec), "task": task.name, "backbone": backbone.name,
              "metrics": metrics, "zoo_entry": entry_ref, "training": summary, "recipe": resolved.recipe.to_dict(),
              "recipe_sources": resolved.sources, "data": _data_section(spec, data),
              "eval": {"seeds": spec.eval.seeds, "seed_start": spec.eval.seed_start, "split": spec.eval.split},
              "code": code, "environment": environment, "started": started, "spec": spec.model_dump(mode="json"),
              "wall_s": time.time() - t0}
    (out / "report.json").write_text(json.dumps(report, indent=2, default=float))
    return report


def run_training(spec: TrainSpec, source: str = "<spec>") -> dict:
    t0 = time.time()
    started = time.strftime("%Y-%m-%dT%H:%M:%S%z")
    task, backbone, labeler = create_plugins(spec, source)
    # the code that computes this run's numbers, fingerprinted before any of it runs
    code = code_fingerprint([task, backbone, labeler])
    environment = environment_info()
    resolved = training_recipe(spec, backbone, source)
    problems = device_problems("device", spec.device)
    if problems:
        raise SpecError(source, problems)
    device = resolve_device(spec.device)
    # before any work: a state_dir that is not a training state, or that another training holds, is refused
    state_dir = check_state_dir(find_path(".") / spec.state_dir.format(name=spec.name))
    data = load_training_data(spec, task, labeler, source)
    console.print(f"[bold]more train[/bold] {spec.name}: {len(data.episodes)} demonstrations {data.counts}")
    console.print("recipe (from the spec, the backbone's default_training(), or the framework default):\n"
                  + "\n".join(resolved.lines()), highlight=False, markup=False)
    policy, windows = build_policy(spec, backbone, data)
    out = find_path(".") / spec.output_dir.format(name=spec.name)
    out.mkdir(parents=True, exist_ok=True)
    summary = train(spec, policy, windows, resolved.recipe, data, state_dir, code, device)
    final = f", final loss {summary['log'][-1]['loss']:.4g}" if summary["log"] else ""
    console.print(f"trained {summary['steps']} steps in {summary['wall_s']:.0f} s on {device}{final}")
    metrics = evaluate(spec, task, policy, out)
    entry_ref = publish(spec, task, backbone, policy, resolved, data, summary, metrics, code, environment)
    return write_report(out, spec, task, backbone, resolved, data, summary, metrics, entry_ref, code,
                        environment, started, t0)
