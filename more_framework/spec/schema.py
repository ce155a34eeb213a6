"""The edit spec: pydantic models of the YAML file that declares one edit run.

The core (:class:`EditSpec`) is what every run has: task, policy, features, labeler, method, data, targets,
evaluation, publishing, output. A method's own settings are sections it declares (``EditMethod.spec_sections``;
MoRE's ``edit`` and ``classifier``); :func:`edit_spec_model` adds the sections of the installed methods to the core,
and specs are validated with that model (:func:`more_framework.spec.loader.load_spec`). Every section is described
field by field in ``docs/spec.md``; the models here and the methods' own are the source of truth (``more spec
schema`` prints the JSON schema of the whole).
"""

from __future__ import annotations

import re
from collections.abc import Mapping
from functools import lru_cache
from itertools import combinations
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, create_model, field_validator, model_serializer, model_validator


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid")


class PluginRef(_Strict):
    """A plugin by name, with the keyword options its constructor takes."""

    name: str = Field(min_length=1)
    options: dict[str, Any] = Field(default_factory=dict)


class PolicySection(_Strict):
    backbone: str = Field(min_length=1, description="backbone plugin name")
    checkpoint: str = Field(min_length=1, description="'zoo:<namespace>/<name>[@<version>]' or a directory")
    options: dict[str, Any] = Field(default_factory=dict,
                                    description="backbone constructor options (e.g. pi05: tokenizer_path)")


#: what ``runtime.device`` may be
DEVICE_PATTERN = r"^(cpu|auto|cuda(:\d+)?)$"
#: the parameter sets every backbone has, besides the groups it declares (``Backbone.trainable_groups``)
TRAINABLE_BUILTIN = ("editable", "all")


class LoraSection(_Strict):
    """Low-rank adapters (LoRA, through ``peft``) on the ``nn.Linear`` layers of the trainable parts; merged into
    the weights when the edit ends, so the published checkpoint has exactly the base's tensors."""

    rank: int = Field(default=8, ge=1, le=4096, description="rank r of each adapter")
    alpha: float | None = Field(default=None, gt=0, description="scale numerator: the update is (alpha / r) B A; "
                                "default r (scale 1)")
    target_modules: list[str] | None = Field(
        default=None, min_length=1, description="module names (or name suffixes, as peft matches them: q_proj, "
        "self_attn.o_proj) of the nn.Linear layers to adapt; default every nn.Linear of the trainable parts")
    dropout: float = Field(default=0.0, ge=0, lt=1, description="dropout on the adapters' input")

    @property
    def scale(self) -> float:
        return (self.alpha if self.alpha is not None else self.rank) / self.rank


class RuntimeSection(_Strict):
    """Where and how an edit runs: device, dtype, gradient checkpointing, which parameters it may change, LoRA.
    The defaults are the CPU, float32, every editable parameter, no checkpointing and no LoRA."""

    device: str = Field(default="cpu", description="cpu, cuda, cuda:N, or auto (cuda when there is one)")
    dtype: Literal["float32", "bfloat16", "float16"] = Field(
        default="float32", description="dtype of the weights while the edit runs; the edited checkpoint is saved "
        "in the base checkpoint's own dtype")
    gradient_checkpointing: bool = Field(default=False, description="recompute activations in the backward pass "
                                         "(backbones that support it)")
    trainable: str | list[str] = Field(
        default="editable", description="what the edit may change: editable (the policy's editable_parameters()), "
        "all, or groups the backbone names (pi05: vision, projector, llm, action_expert; diffusion_policy: film, "
        "step_encoder, down, mid, up, final); a list is their union")
    lora: LoraSection | None = Field(default=None, description="train low-rank adapters instead of the weights")
    threads: int | None = Field(default=None, ge=1, description="torch's CPU threads for the run (none: torch's "
                                "default, one per core unless OMP_NUM_THREADS says otherwise); where other jobs "
                                "share the cores, give each run its share")

    @field_validator("device")
    @classmethod
    def _device(cls, v):
        if not re.match(DEVICE_PATTERN, v):
            raise ValueError("device must be cpu, cuda, cuda:N (N = 0, 1, ...) or auto")
        return v

    @field_validator("trainable")
    @classmethod
    def _trainable(cls, v):
        names = [v] if isinstance(v, str) else list(v)
        if not names or any(not n for n in names):
            raise ValueError("trainable names at least one group (editable, all, or a group of the backbone)")
        if len(set(names)) != len(names):
            raise ValueError(f"trainable lists a group twice: {names}")
        return v

    @property
    def trainable_groups(self) -> tuple[str, ...]:
        return (self.trainable,) if isinstance(self.trainable, str) else tuple(self.trainable)

    @property
    def is_default(self) -> bool:
        """The edit runs as it always did: on the CPU in float32, every editable parameter, no LoRA, no
        checkpointing (the thread count changes where it runs, not what the edit is)."""
        return self.model_copy(update={"threads": None}) == RuntimeSection()


class GenerateDemos(_Strict):
    """How to create a missing demonstration dataset with the task's scripted experts (``more demos``)."""

    per_mode: dict[str, Annotated[int, Field(ge=1)]]
    seed: int = 0
    split: str = "demo"


class DemoData(_Strict):
    """Editing data from demonstrations: a dataset directory written by ``more demos``."""

    source: Literal["demos"]
    dataset: str = Field(min_length=1)
    generate: GenerateDemos | None = Field(
        default=None, description="if the dataset does not exist, generate it with the task's experts first")
    per_mode: dict[str, Annotated[int, Field(ge=1)]] | None = Field(
        default=None, description="use the first N episodes of each mode (after labeling); all if omitted")
    only_successful: bool = True
    val_fraction: float = Field(default=0.2, gt=0, lt=1, description="held-out share of episodes (per mode)")


class RolloutData(_Strict):
    """Editing data from closed-loop rollouts of the base policy, labeled by the labeler."""

    source: Literal["rollouts"]
    count: int = Field(default=100, ge=2)
    seed_start: int = Field(default=200_000, ge=0, description="reset seeds, disjoint from evaluation's")
    split: str = "eval"
    only_successful: bool = True
    val_fraction: float = Field(default=0.2, gt=0, lt=1, description="held-out share of episodes (per mode)")


class LeRobotModes(_Strict):
    """Where a LeRobotDataset's episodes get their modes (the annotation labeler reads them): one of ``column``
    and ``mapping``."""

    column: str | None = Field(default=None, min_length=1, description="an episode-level column of the episode "
                               "metadata, or a per-frame feature that is constant over each episode")
    values: dict[str, str] | None = Field(default=None, description="the column's values (as text: '0', '1', "
                                          "'left') -> mode; none: the values are mode names")
    mapping: str | None = Field(default=None, min_length=1, description="a JSON file {episode_index: mode} (a "
                                "relative path is looked for in the working directory, then in the dataset root)")

    @model_validator(mode="after")
    def _one_source(self):
        if (self.column is None) == (self.mapping is None):
            raise ValueError("give exactly one of column and mapping")
        if self.values is not None and self.column is None:
            raise ValueError("values maps a column's values; it needs column")
        return self


class LeRobotSource(_Strict):
    """A local LeRobotDataset (v2.x or v3.0 layout) as episodes: features mapped by name, camera frames decoded
    when a batch reads them (:mod:`more_framework.data.lerobot_episodes`). Training data of ``more train``."""

    source: Literal["lerobot"]
    root: str = Field(min_length=1, description="the dataset's root directory (it holds meta/info.json)")
    features: dict[str, str] | None = Field(
        default=None, description="observation key of the policy -> LeRobot feature (e.g. {state: "
        "observation.state, image: observation.images.front}); none: every observation.* feature, prefix cut")
    action: str = Field(default="action", min_length=1, description="the feature holding the actions")
    states: str | None = Field(default=None, description="a feature of privileged states for geometry labelers "
                               "(e.g. observation.environment_state); none: no states")
    instruction: str | None = Field(default="instruction", description="observation key the frame's task text "
                                    "goes to (UTF-8, at most 128 bytes); null: left out")
    tasks: dict[str, str] = Field(default_factory=dict, description="task text -> the instruction to use instead "
                                  "(shorter, or reworded)")
    success: str | None = Field(default=None, description="a per-frame boolean feature (an episode succeeded if "
                                "any frame says so); none: every recorded episode counts as successful")
    modes: LeRobotModes | None = Field(default=None, description="the episodes' modes; none: the labeler decides "
                                       "from the episodes alone")
    episodes: list[Annotated[int, Field(ge=0)]] | None = Field(default=None, min_length=2,
                                                               description="episode indices to use; all if omitted")


class LeRobotData(LeRobotSource):
    """Editing data from a local LeRobotDataset (:class:`LeRobotSource`), labeled, filtered and split."""

    per_mode: dict[str, Annotated[int, Field(ge=1)]] | None = Field(
        default=None, description="use the first N episodes of each mode (after labeling); all if omitted")
    only_successful: bool = True
    val_fraction: float = Field(default=0.2, gt=0, lt=1, description="held-out share of episodes (per mode)")


class RobustnessEval(_Strict):
    """A second evaluation of the base and every edited policy on a wider start distribution (the task's
    ``split``; still inside the demonstrations' range): the robustness column of the results tables."""

    split: str = Field(default="eval_wide", description="the task's reset split of the wider starts")
    seeds: int | None = Field(default=None, ge=1, description="starts per target and training seed (none: as "
                              "many as eval.seeds)")
    seed_start: int = Field(default=300_000, ge=0, description="reset seeds, disjoint from the evaluation's and "
                            "from the rollout editing data's")


class RaySection(_Strict):
    """Distributed evaluation on Ray actors (:mod:`more_framework.eval.distributed`; needs the ``ray`` extra)."""

    address: str | None = Field(default=None, description="Ray cluster address ('auto': a running cluster); null: "
                                "the cluster this process has joined, else a new local one")
    actors: int | None = Field(default=None, ge=1, description="actors, each with a share of the environments and a "
                               "policy copy; null: as many as the cluster's CPUs allow")
    cpus_per_actor: float = Field(default=1.0, gt=0, description="CPUs each actor reserves (its torch threads)")
    gpus_per_actor: float = Field(default=0.0, ge=0, description="GPUs each actor reserves (a policy on a GPU)")


class EvalSection(_Strict):
    mode: Literal["closed_loop", "offline"] = Field(
        default="closed_loop", description="closed_loop: rollouts in the task's simulator; offline: open-loop "
        "estimates on the held-out editing episodes, no simulator (a data-only task needs it)")
    seeds: int = Field(default=50, ge=1, description="held-out initial states per target")
    seed_start: int = Field(default=100_000, ge=0)
    split: str = "eval"
    training_seeds: list[int] = Field(default_factory=lambda: [0], min_length=1)
    latency_repeats: int = Field(default=30, ge=1)
    record_rerun: bool = True
    robustness: RobustnessEval | None = Field(default=None, description="also evaluate on wider starts (none: "
                                              "off)")
    ray: RaySection | None = Field(default=None, description="closed-loop rollouts spread over Ray actors, with the "
                                   "local evaluation's resets and sampling noise; null: the local evaluation (unless "
                                   "MORE_EVAL_ACTORS / MORE_RAY_ADDRESS are set)")


#: the placeholders an edit spec's ``publish.name`` may use
PUBLISH_KEYS = ("task", "backbone", "target", "name", "method")


class PublishSection(_Strict):
    enabled: bool = True
    zoo: str | None = Field(default=None, description="zoo root to publish to; the spec's zoo if omitted")
    name: str = Field(default="{task}/{backbone}-{method}-{target}",
                      description="entry name '<namespace>/<name>'; {task}, {backbone}, {target}, {name}, {method} "
                                  "are filled in")

    @field_validator("name")
    @classmethod
    def _name_fills(cls, v):
        check_entry_name(v, PUBLISH_KEYS)
        return v


def check_entry_name(template: str, keys: tuple[str, ...]) -> str:
    """Fill ``template`` with sample values and check that it is a zoo entry name; raise ValueError naming the
    unknown placeholder or the bad result (a spec error before any work, not a failure after the edit)."""
    import string

    from ..zoo.store import ZooError, parse_ref

    try:
        fields = [f for _, f, _, _ in string.Formatter().parse(template) if f is not None]
    except ValueError as e:
        raise ValueError(f"{template!r} is not a valid name template ({e})") from None
    bad = [f for f in fields if f not in keys]
    if bad:
        raise ValueError(f"unknown placeholder {{{bad[0]}}} in {template!r}; allowed: "
                         + ", ".join("{" + k + "}" for k in keys))
    sample = template.format(**{k: "x" for k in keys})
    try:
        _, _, ver = parse_ref(sample)
    except ZooError:
        raise ValueError(f"{template!r} does not make a zoo entry name '<namespace>/<name>' (letters, digits, "
                         "'_', '.', '-', '+'; no '..', no '/' beyond the one)") from None
    if ver is not None:
        raise ValueError(f"{template!r} names a version; versions are assigned by the zoo")
    return template


#: the placeholders ``output_dir`` may use
OUTPUT_KEYS = ("name",)


def check_output_template(template: str) -> str:
    """``output_dir`` may use only ``{name}`` (what the engine fills in); raise ValueError naming the unknown
    placeholder, so the spec fails at validation, not after the edit."""
    import string

    try:
        fields = [(f, spec, conv) for _, f, spec, conv in string.Formatter().parse(template) if f is not None]
    except ValueError as e:
        raise ValueError(f"{template!r} is not a valid template ({e}); only {{name}} is filled in, write '{{{{' "
                         "and '}}' for literal braces") from None
    for f, spec, conv in fields:
        if f not in OUTPUT_KEYS:
            raise ValueError(f"unknown placeholder {{{f}}} in {template!r}; only {{name}} is filled in")
        if spec or conv:
            raise ValueError(f"{template!r} formats {{{f}}}; write it plain, as {{{f}}}")
    return template


class TargetCombos(_Strict):
    """Every subset of the modes with ``size`` elements (e.g. all 6 pairs of 4 modes)."""

    size: int = Field(ge=1)


class EditSpec(_Strict):
    name: str = Field(min_length=1, pattern=r"^[A-Za-z0-9_.\-]+$")
    description: str = ""
    zoo: str = "zoo"
    modes: list[str] = Field(min_length=2)
    task: PluginRef
    policy: PolicySection
    features: PluginRef
    labeler: PluginRef
    method: PluginRef = Field(default_factory=lambda: PluginRef(name=DEFAULT_METHOD),
                              description="edit method plugin and its options; MoRE by default")
    data: DemoData | RolloutData | LeRobotData = Field(discriminator="source")
    targets: list[list[str] | str] | TargetCombos = Field(
        description="desired sets S: [[left], [right]], shorthand [left, right], or {size: k}")
    # the installed methods' sections (MoRE: classifier, edit) come here: see edit_spec_model
    eval: EvalSection = Field(default_factory=EvalSection)
    publish: PublishSection = Field(default_factory=PublishSection)
    output_dir: str = Field(default="runs/{name}", description="report, plot, recording; {name} is filled in")
    overwrite: bool = Field(default=False, description="run even if output_dir holds an earlier run's report or "
                            "spec (they are moved to output_dir/superseded/, nothing is deleted)")
    seed: int = 0
    # last, so that the dump of a spec written before it existed keeps its order, with the runtime at the end
    runtime: RuntimeSection = Field(default_factory=RuntimeSection,
                                    description="device, dtype, gradient checkpointing, trainable parts, LoRA")

    @field_validator("modes")
    @classmethod
    def _unique_modes(cls, v):
        if len(set(v)) != len(v):
            raise ValueError(f"modes must be distinct, got {v}")
        return v

    @field_validator("output_dir")
    @classmethod
    def _output_dir_fills(cls, v):
        return check_output_template(v)

    @field_validator("data")
    @classmethod
    def _per_mode_known(cls, v, info):
        modes = info.data.get("modes") or []
        if isinstance(v, (DemoData, LeRobotData)) and v.per_mode and modes:
            bad = [m for m in v.per_mode if m not in modes]
            if bad:
                raise ValueError(f"per_mode names {bad}, which are not among modes {modes}")
        lr_modes = v.modes if isinstance(v, LeRobotData) else None
        if lr_modes is not None and lr_modes.values and modes:
            bad = sorted({m for m in lr_modes.values.values() if m not in modes})
            if bad:
                raise ValueError(f"modes.values maps to {bad}, which are not among modes {modes}")
        return v

    @field_validator("targets")
    @classmethod
    def _targets_known(cls, v, info):
        if "modes" not in info.data:  # modes itself is invalid; that error is reported
            return v
        modes = info.data["modes"]
        if not isinstance(v, TargetCombos):
            empty = [i + 1 for i, t in enumerate(v) if not t]
            if empty:
                raise ValueError(f"desired set #{empty[0]} is empty; each S names at least one of the modes {modes}")
        sets = _expand_targets(v, modes)
        if not sets:
            raise ValueError("at least one desired set S is needed")
        for s in sets:
            bad = [m for m in s if m not in modes]
            if bad:
                raise ValueError(f"{bad} not among modes {modes}")
            if modes and set(s) == set(modes):
                raise ValueError(f"S = {list(s)} keeps every mode, there is nothing to unclone")
        return v

    def target_sets(self) -> list[tuple[str, ...]]:
        """The desired sets, each in the order of ``modes``."""
        return _expand_targets(self.targets, self.modes)

    @model_serializer(mode="wrap")
    def _sections_after_targets(self, handler):
        """Dump the methods' sections where they are written in a spec: after ``targets``, before ``eval``."""
        out = handler(self)
        if not isinstance(out, dict):
            return out
        core = list(EditSpec.model_fields)
        cut = core.index("targets") + 1
        order = core[:cut] + [k for k in out if k not in EditSpec.model_fields] + core[cut:]
        return {k: out[k] for k in order if k in out}


#: the edit method a spec runs when it names none
DEFAULT_METHOD = "more"


def method_sections(spec: BaseModel) -> dict[str, BaseModel]:
    """The sections of ``spec`` that belong to methods (not to the core :class:`EditSpec`), by name."""
    return {k: getattr(spec, k) for k in type(spec).model_fields if k not in EditSpec.model_fields}


def edit_spec_model(registry=None) -> type[EditSpec]:
    """The model specs are validated with: the core :class:`EditSpec` plus every spec section an installed method
    owns (``EditMethod.spec_sections``), each defaulting to its owner's defaults."""
    if registry is None:
        from ..plugin_api.manager import default_registry

        registry = default_registry()
    return spec_model_with(tuple((name, owner, model) for name, (owner, model) in registry.spec_sections().items()))


@lru_cache(maxsize=32)
def spec_model_with(sections: tuple[tuple[str, str, type[BaseModel]], ...]) -> type[EditSpec]:
    """:class:`EditSpec` with the given ``(section, owning method, model)`` sections (one class per set)."""
    if not sections:
        return EditSpec
    fields: Mapping[str, Any] = {
        name: (model, Field(default_factory=model, description=f"owned by method {owner!r}"
                            + (f": {model.__doc__.strip().splitlines()[0]}" if model.__doc__ else "")))
        for name, owner, model in sections}
    return create_model("EditSpec", __base__=EditSpec, __module__=__name__, **fields)


def _expand_targets(targets, modes: list[str]) -> list[tuple[str, ...]]:
    if isinstance(targets, TargetCombos):
        return [tuple(c) for c in combinations(modes, targets.size)]
    out = []
    for t in targets:
        s = [t] if isinstance(t, str) else list(t)
        out.append(tuple(m for m in modes if m in s) + tuple(m for m in s if m not in modes))
    return out


def target_label(target: tuple[str, ...]) -> str:
    """``("L", "LG")`` -> ``"L+LG"`` (used in file and zoo names)."""
    return "+".join(target)
