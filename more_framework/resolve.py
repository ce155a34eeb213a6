"""Resolve a validated spec into plugin instances and the base policy, checking that they fit together.

Everything that can be checked without doing work is checked here, so a spec that cannot run fails before any
demonstration is read or any model is trained: unknown plugin names (the error lists what is installed), a
feature extractor that does not support the backbone, modes that are not the task's, task options out of range, a
base checkpoint that is missing, corrupt (any directory with a MANIFEST.json is verified against it; one without is
loaded with a warning and fingerprinted), of another backbone, or one that does not fit the task (the backbone's
``check_against_task``: cameras, state and action sizes, tokenizer, statistics), a ``runtime`` this machine or
backbone cannot give (a CUDA device without one, a parameter group the backbone does not have, gradient
checkpointing it does not support, LoRA without peft), and, when the spec publishes, every entry name it will
publish (a name whose existing versions are of another kind would be shadowed) and a writable zoo.
:func:`check_outputs` checks the output directory (placeholders, collisions with an earlier run, a concurrent
run); the engine calls it when it claims the directory, ``more spec validate`` calls it too.
"""

from __future__ import annotations

import fcntl
import importlib.util
import os
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

import numpy as np

from .plugin_api.interfaces import Backbone, EditMethod, FeatureExtractor, Labeler, Policy, Task
from .plugin_api.manager import PluginError, Registry, default_registry
from .progress import console
from .runtime import runtime_problems
from .spec.loader import SpecError, validate_model
from .spec.schema import EditSpec, target_label
from .zoo.store import (
    MANIFEST,
    ZooEntry,
    ZooError,
    ZooStore,
    directory_digest,
    parse_ref,
    read_provenance,
    verify_directory,
)

#: the files of a run in its output directory; one of them there means an earlier run used the directory
RUN_FILES = ("report.json", "spec.resolved.json")
#: the lock file a run holds (fcntl.flock) in its output directory for as long as it runs
LOCK_FILE = ".more.lock"

PROJECT_ROOT = Path(__file__).resolve().parent.parent


def find_path(p: str | Path) -> Path:
    """A relative path is taken from the working directory, else from the project root (where specs/, zoo/
    and datasets/ live in a checkout)."""
    p = Path(p)
    if p.is_absolute() or p.exists():
        return p
    alt = PROJECT_ROOT / p
    return alt if alt.exists() else p


@dataclass
class Resolved:
    spec: EditSpec
    task: Task
    backbone: Backbone
    extractor: FeatureExtractor
    labeler: Labeler
    method: EditMethod
    zoo: ZooStore
    base_entry: ZooEntry | None
    base_path: Path
    #: the base checkpoint's fingerprint: its manifest's sha256 (zoo entry, or a directory with a manifest), or
    #: the digest computed over a directory's files when it has none (:func:`directory_digest`)
    base_digest: str | None = None
    #: the plugin registry the spec was resolved with (methods read it through ``MethodContext.registry``)
    registry: Registry | None = None

    @property
    def base_ref(self) -> str:
        """What provenance and reports name as the base: the zoo reference, or the directory's absolute path
        (never mistaken for a zoo reference)."""
        return self.base_entry.ref if self.base_entry else str(self.base_path.absolute())

    def load_base(self) -> Policy:
        return self.backbone.load(self.base_path)


class Checkpoint(NamedTuple):
    """A resolved checkpoint: the zoo entry (None for a directory), its directory and its digest."""

    entry: ZooEntry | None
    path: Path
    digest: str


def _plugin(registry: Registry, kind: str, name: str, options: dict, field: str, source: str):
    try:
        return registry.create(kind, name, options)
    except PluginError as e:
        raise SpecError(source, [f"{field}: {e}"]) from None


def resolve_checkpoint(zoo: ZooStore, ref: str, field: str, source: str) -> Checkpoint:
    """A zoo reference (verified) or a checkpoint directory (verified against its MANIFEST.json when it has one,
    else loaded with a warning and fingerprinted); SpecError naming ``field`` when it is missing or corrupt."""
    if ref.startswith("zoo:"):
        try:
            entry = zoo.resolve(ref)
            return Checkpoint(entry, entry.path, entry.digest)
        except ZooError as e:
            raise SpecError(source, [f"{field}: {e}"]) from None
    path = find_path(ref)
    if not path.is_dir():
        raise SpecError(source, [f"{field}: {ref!r} is neither a zoo reference ('zoo:ns/name') nor a directory"])
    return Checkpoint(None, path, _directory_digest(path, field, source))


def _directory_digest(path: Path, field: str, source: str) -> str:
    """The digest of a checkpoint directory: verified against its manifest if it has one (a mismatch is a
    SpecError), else computed over its files, with a warning that nothing vouches for them."""
    if (path / MANIFEST).exists():
        try:
            return verify_directory(path, str(path))
        except ZooError as e:
            raise SpecError(source, [f"{field}: {e}"]) from None
    digest = directory_digest(path)
    console.print(f"[yellow]warning:[/yellow] {field}: {path} has no {MANIFEST}, so its files are loaded "
                  f"unverified; their digest {digest[:16]}... is recorded as the base's", highlight=False)
    return digest


def _check_backbone_kind(ckpt: Checkpoint, backbone: Backbone, source: str) -> None:
    """A verified checkpoint whose provenance names another backbone is refused."""
    if ckpt.entry is None and not (ckpt.path / MANIFEST).exists():
        return  # nothing verified to go by
    try:
        kind = read_provenance(ckpt.path).get("backbone")
    except ZooError as e:
        raise SpecError(source, [f"policy.checkpoint: {e}"]) from None
    if kind and kind != backbone.name:
        name = ckpt.entry.ref if ckpt.entry else str(ckpt.path)
        raise SpecError(source, [f"policy.checkpoint: {name} is a {kind!r} checkpoint, but policy.backbone is "
                                 f"{backbone.name!r}"])


def _check_task_options(spec: EditSpec, task: Task, source: str) -> None:
    """Task options the task's constructor accepted but no episode could run with (``max_episode_steps``)."""
    raw = spec.task.options.get("max_episode_steps", 1)
    steps = getattr(task, "max_episode_steps", 1)
    for value in (raw, steps):
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise SpecError(source, [f"task.options.max_episode_steps: must be an integer >= 1 (got {value!r})"])
    _check_splits(spec, task, source)


def _check_splits(spec: EditSpec, task: Task, source: str) -> None:
    """Every reset split the spec names is one the task declares (a task that declares none is not checked), and
    the anchor's rollouts (``edit.anchor_rollouts``) start from none of the evaluation's splits."""
    anchor = getattr(getattr(spec, "edit", None), "anchor_rollouts", None)
    evaluated = [spec.eval.split] + ([spec.eval.robustness.split] if spec.eval.robustness is not None else [])
    if anchor is not None and anchor.split in evaluated:
        raise SpecError(source, [f"edit.anchor_rollouts.split: {anchor.split!r} is a split the evaluation uses "
                                 f"({', '.join(evaluated)}); the anchor's rollouts must start elsewhere (the "
                                 "demonstrations' split, 'demo', where the task has one)"])
    known = getattr(task, "splits", None)
    if not known:
        return
    named = [("eval.split", spec.eval.split)]
    if spec.eval.robustness is not None:
        named.append(("eval.robustness.split", spec.eval.robustness.split))
    if getattr(spec.data, "source", None) == "rollouts":
        named.append(("data.split", spec.data.split))
    if anchor is not None:
        named.append(("edit.anchor_rollouts.split", anchor.split))
    bad = [f"{field}: task {task.name!r} has no reset split {value!r}; its splits: {', '.join(known)}"
           for field, value in named if value not in known]
    if bad:
        raise SpecError(source, bad)


def simulated(task: Task) -> bool:
    """Whether the task has an environment to roll out in (a data-only task, such as ``recorded``, says False)."""
    return bool(getattr(task, "simulated", True))


def evaluation_problems(spec: EditSpec, task: Task) -> list[str]:
    """What a spec asks of a task's simulator that it has not, and closed-loop settings in an offline run."""
    problems = []
    if not simulated(task):
        if spec.eval.mode != "offline":
            problems.append(f"eval.mode: task {task.name!r} has no simulator (a data-only task); set eval.mode: "
                            "offline for the open-loop evaluation on the held-out editing episodes")
        if spec.data.source == "rollouts":
            problems.append(f"data.source: task {task.name!r} has no simulator to roll out in; edit from recorded "
                            "data (source demos or lerobot)")
        if getattr(spec.data, "generate", None) is not None:
            problems.append(f"data.generate: task {task.name!r} has no scripted expert to make demonstrations; "
                            "remove data.generate")
    if spec.eval.mode == "offline":
        if spec.eval.robustness is not None:
            problems.append("eval.robustness: wider starts are rolled out in closed loop; remove it with "
                            "eval.mode: offline")
        if spec.eval.ray is not None:
            problems.append("eval.ray: distributed rollouts are closed loop; remove it with eval.mode: offline")
    return problems


def observation_shapes(spec: EditSpec, task: Task) -> tuple[dict[str, tuple], int]:
    """The per-frame observation shapes and action size the policy will be given: the environment's for a simulated
    task, else the recorded data's (:func:`recorded_shapes`)."""
    return task_shapes(task, spec.eval.split) if simulated(task) else recorded_shapes(spec)


def recorded_shapes(spec: EditSpec) -> tuple[dict[str, tuple], int]:
    """Observation shapes and action size of the editing data itself (a data-only task has no spaces to read)."""
    if spec.data.source == "lerobot":
        from .data.lerobot_episodes import feature_map
        from .data.lerobot_format import open_layout
        from .data.text import INSTRUCTION_BYTES

        layout = open_layout(find_path(spec.data.root))
        shapes = {k: layout.feature_shape(f) for k, f in feature_map(layout, spec.data).items() if f in layout.features}
        if spec.data.instruction:
            shapes[spec.data.instruction] = (INSTRUCTION_BYTES,)
        return shapes, int(np.prod(layout.feature_shape(spec.data.action))) if spec.data.action in layout.features \
            else 0
    from .data.episodes import load_episodes

    episodes, _ = load_episodes(find_path(spec.data.dataset))
    first = episodes[0]
    return {k: tuple(np.shape(v)[1:]) for k, v in first.observations.items()}, int(first.actions.shape[-1])


def task_shapes(task: Task, split: str = "eval") -> tuple[dict[str, tuple], int]:
    """The per-frame shape of every observation of the task and its action size, from the environment's spaces
    (one reset when its observation space is not a dict of shaped spaces)."""
    env = task.make_env(split=split)
    try:
        spaces = getattr(getattr(env, "observation_space", None), "spaces", None)
        if isinstance(spaces, dict) and spaces and all(getattr(x, "shape", None) is not None for x in spaces.values()):
            shapes = {k: tuple(int(n) for n in x.shape) for k, x in spaces.items()}
        else:
            obs, _ = env.reset(seed=0)
            shapes = {k: tuple(np.shape(v)) for k, v in obs.items()}
        action_dim = int(np.prod(env.action_space.shape))
    finally:
        env.close()
    return shapes, action_dim


def check_against_task(spec: EditSpec, task: Task, backbone: Backbone, path: Path, source: str) -> None:
    """The backbone's own check of the base checkpoint against the task (``Backbone.check_against_task``:
    cameras, state and action sizes, tokenizer, statistics), before any weight is read; a SpecError with one line
    per mismatch. Skipped (no environment is made) for a backbone that does not implement it."""
    hook = getattr(type(backbone), "check_against_task", None)
    if hook is None or hook is Backbone.check_against_task:
        return
    shapes, action_dim = observation_shapes(spec, task)
    problems = list(backbone.check_against_task(path, shapes, action_dim) or [])
    if problems:
        raise SpecError(source, [f"policy.checkpoint: {p}" for p in problems])


def check_lerobot_data(spec: EditSpec, task: Task, source: str) -> None:
    """A LeRobotDataset as editing data, checked from its metadata before any work: the features it names exist
    and have the task's observation and action shapes, its mode source reads, its task texts fit."""
    from .data.lerobot_episodes import check
    from .data.lerobot_format import LeRobotFormatError, open_layout

    root = find_path(spec.data.root)
    try:
        layout = open_layout(root)
    except LeRobotFormatError as e:
        raise SpecError(source, [f"data.root: {e}"]) from None
    shapes, action_dim = task_shapes(task, spec.eval.split) if simulated(task) else (None, None)
    problems = check(layout, spec.data, list(spec.modes), shapes, action_dim)
    if problems:
        raise SpecError(source, problems)


def publish_zoo(spec: EditSpec, zoo: ZooStore) -> ZooStore:
    """The store a run publishes to: ``publish.zoo``, else the spec's zoo."""
    return zoo if spec.publish.zoo is None else type(zoo)(find_path(spec.publish.zoo))


def publish_name(spec: EditSpec, task: Task, backbone: Backbone, method: EditMethod, target: tuple[str, ...]) -> str:
    """The zoo entry name ``publish.name`` gives the policy of ``target``."""
    return spec.publish.name.format(task=task.name, backbone=backbone.name, target=target_label(target),
                                    name=spec.name, method=method.name)


def check_publishing(spec: EditSpec, task: Task, backbone: Backbone, method: EditMethod, zoo: ZooStore,
                     source: str) -> None:
    """If the run will publish: the zoo can be written and every name it will publish is an entry name whose
    existing versions (if any) are of the kind it publishes (no shadowing)."""
    if not spec.publish.enabled or method.kind != "edited":
        return
    store = publish_zoo(spec, zoo)
    problems = []
    try:
        store.check_writable()
    except ZooError as e:
        problems.append(f"{'publish.zoo' if spec.publish.zoo is not None else 'zoo'}: {e}")
    kind = getattr(method, "publish_kind", "edited")
    for target in spec.target_sets():
        name = publish_name(spec, task, backbone, method, target)
        try:
            parse_ref(name)
            store.check_kind(name, kind)
        except ZooError as e:
            problems.append(f"publish.name: {e}")
    if problems:
        raise SpecError(source, list(dict.fromkeys(problems)))


def output_path(spec: EditSpec) -> Path:
    """The run's output directory: ``output_dir`` with ``{name}`` filled in, from the working directory."""
    return find_path(".") / spec.output_dir.format(name=spec.name)


def check_outputs(spec: EditSpec, source: str = "<spec>", check_lock: bool = True) -> Path:
    """The output directory can take this run: it is (or can be made) a writable directory, no other run holds
    its lock (unless ``check_lock`` is false: the caller holds it), and it holds no earlier run's report or spec
    unless ``overwrite`` is set. Returns its path."""
    out = output_path(spec)
    problem = (_output_dir_problem(out) or (_lock_problem(out) if check_lock else None)
               or _collision_problem(out, spec.overwrite))
    if problem:
        raise SpecError(source, [f"output_dir: {problem}"])
    return out


def _output_dir_problem(out: Path) -> str | None:
    p = out
    while not p.exists() and p != p.parent:
        p = p.parent
    if not p.is_dir():
        return f"{out} cannot be a directory: {p} is not a directory"
    if not os.access(p, os.W_OK | os.X_OK):
        return f"{out} cannot be written ({p} does not allow writing)"
    return None


def _lock_problem(out: Path) -> str | None:
    lock = out / LOCK_FILE
    if not lock.is_file():
        return None
    with open(lock, "a") as f:
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            return in_use_message(out)
        fcntl.flock(f, fcntl.LOCK_UN)
    return None


def in_use_message(out: Path) -> str:
    return (f"{out} is in use by another run (it holds {out / LOCK_FILE}); wait for it to finish or choose another "
            "output_dir=...")


def _collision_problem(out: Path, overwrite: bool) -> str | None:
    found = [f for f in RUN_FILES if (out / f).exists()]
    if not found or overwrite:
        return None
    return (f"{out} already holds {' and '.join(found)} of an earlier run; choose another output_dir=..., or pass "
            "--overwrite (spec field overwrite=true) to run there anyway (the earlier run's report and spec are "
            "moved to superseded/ in it, nothing is deleted)")


def resolve_spec(spec: EditSpec, registry: Registry | None = None, source: str = "<spec>",
                 method_checks: bool = True) -> Resolved:
    """Every plugin the spec names, created and checked against each other, and its base checkpoint found, before
    any work; a SpecError lists what is wrong. ``method_checks``: include the spec's own method's
    :meth:`~more_framework.plugin_api.interfaces.EditMethod.spec_problems` (``more compare`` checks those of the
    methods it runs instead)."""
    registry = registry or default_registry()
    task = _plugin(registry, "task", spec.task.name, spec.task.options, "task.name", source)
    _check_task_options(spec, task, source)
    backbone = _plugin(registry, "backbone", spec.policy.backbone, spec.policy.options, "policy.backbone", source)
    extractor = _plugin(registry, "feature_extractor", spec.features.name, spec.features.options,
                        "features.name", source)
    labeler = _plugin(registry, "labeler", spec.labeler.name, spec.labeler.options, "labeler.name", source)
    anchor = getattr(getattr(spec, "edit", None), "anchor_rollouts", None)
    if anchor is not None and anchor.labeler is not None:  # the MoRE method creates it; refused here, before work
        _plugin(registry, "labeler", anchor.labeler, {}, "edit.anchor_rollouts.labeler", source)
    method = create_method(registry, backbone.name, spec.method.name, spec.method.options, source)
    if backbone.name not in extractor.supported_backbones:
        raise SpecError(source, [
            f"features.name: feature extractor {extractor.name!r} does not support backbone {backbone.name!r} "
            f"(it supports: {', '.join(extractor.supported_backbones)}); extractors for {backbone.name!r}: "
            + (", ".join(n for n in registry.names("feature_extractor")
                         if backbone.name in registry.get("feature_extractor", n).cls.supported_backbones)
               or "none installed")])
    if set(spec.modes) != set(task.modes):
        raise SpecError(source, [f"modes: {spec.modes} must be the task's modes {list(task.modes)} "
                                 "(the classifier is K-way over all of them)"])
    problems = runtime_problems(spec.runtime, backbone) + evaluation_problems(spec, task)
    if method_checks:
        problems += method.spec_problems(spec) or []
    if spec.eval.ray is not None and importlib.util.find_spec("ray") is None:
        problems.append("eval.ray: distributed evaluation needs Ray, which is not installed (pip install -e "
                        "'.[ray]'); remove eval.ray for the local evaluation")
    if problems:
        raise SpecError(source, problems)
    zoo = ZooStore(find_path(spec.zoo))
    ckpt = resolve_checkpoint(zoo, spec.policy.checkpoint, "policy.checkpoint", source)
    _check_backbone_kind(ckpt, backbone, source)
    check_against_task(spec, task, backbone, ckpt.path, source)
    check_publishing(spec, task, backbone, method, zoo, source)
    if spec.data.source == "demos" and not find_path(spec.data.dataset).is_dir() and spec.data.generate is None:
        raise SpecError(source, [f"data.dataset: {spec.data.dataset!r} does not exist; make it with "
                                 f"`more demos {task.name} --out {spec.data.dataset}`"])
    if spec.data.source == "lerobot":
        check_lerobot_data(spec, task, source)
    return Resolved(spec, task, backbone, extractor, labeler, method, zoo, ckpt.entry, ckpt.path, ckpt.digest,
                    registry)


def create_method(registry: Registry, backbone: str, name: str, options: dict, source: str = "<spec>",
                  field: str = "method.name", options_field: str = "method.options") -> EditMethod:
    """An edit-method plugin, refused if it does not work with ``backbone`` (its ``backbone_problem``, given the
    installed plugins: ``supported_backbones`` by default). A method with an ``options_model``
    has its options validated by it first (a SpecError naming ``options_field.KEY``, the value and what is
    allowed); the options given are passed on as validated."""
    try:
        info = registry.get("method", name)
    except PluginError as e:
        raise SpecError(source, [f"{field}: {e}"]) from None
    model = getattr(info.cls, "options_model", None)
    if model is not None:
        valid = validate_model(dict(options or {}), model, source, prefix=options_field)
        options = valid.model_dump(include=set(valid.model_fields_set))
    method = _plugin(registry, "method", name, options, field, source)
    problem = method.backbone_problem(backbone, registry)
    if problem:
        raise SpecError(source, [f"{field}: method {name!r} does not support backbone {backbone!r} ({problem})"])
    return method
