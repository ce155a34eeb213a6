"""The edit spec: pydantic models of the YAML file that declares one MoRE run.

Every section is described field by field in ``docs/spec.md``; the models here are the source of truth
(``more spec schema`` prints their JSON schema).
"""

from __future__ import annotations

from itertools import combinations
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator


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


class ClassifierSection(_Strict):
    """The temporary mode classifier g_phi (paper appendix: 3 blocks of 256, AdamW, batch 256, lr 3e-4)."""

    hidden: int = Field(default=256, ge=1)
    blocks: int = Field(default=3, ge=1)
    lr: float = Field(default=3e-4, gt=0)
    weight_decay: float = Field(default=1e-2, ge=0)
    batch_size: int = Field(default=256, ge=1)
    max_epochs: int = Field(default=60, ge=1)
    patience: int = Field(default=8, ge=1, description="epochs without held-out improvement before stopping")
    feature_draws: int = Field(default=4, ge=1, description="cached (diffusion step, noise) draws per window")


class EditSection(_Strict):
    """The gated edit: retain on desired-mode samples + gamma x subset redirect on gated undesired ones."""

    gamma: float = Field(default=0.005, ge=0)
    tau: float = Field(default=0.5, gt=0, le=1, description="redirect only if q(source mode) < tau")
    steps: int = Field(default=300, ge=1, le=5000)
    lr: float = Field(default=1e-4, gt=0)
    weight_decay: float = Field(default=0.0, ge=0)
    batch_size: int = Field(default=128, ge=1, description="per loss term")
    val_every: int = Field(default=25, ge=1)
    ema: float | None = Field(default=None, gt=0, lt=1, description="EMA decay of the edited weights "
                              "(checkpoints are the EMA weights); none by default")
    retain: bool = Field(default=True, description="ablation switch: the retain term")
    redirect: bool = Field(default=True, description="ablation switch: the redirect term")

    @model_validator(mode="after")
    def _some_loss(self):
        if not (self.retain or self.redirect):
            raise ValueError("at least one of edit.retain and edit.redirect must be true")
        return self


class EvalSection(_Strict):
    seeds: int = Field(default=50, ge=1, description="held-out initial states per target")
    seed_start: int = Field(default=100_000, ge=0)
    split: str = "eval"
    training_seeds: list[int] = Field(default_factory=lambda: [0], min_length=1)
    latency_repeats: int = Field(default=30, ge=1)
    record_rerun: bool = True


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
    method: PluginRef = Field(default_factory=lambda: PluginRef(name="more"),
                              description="edit method plugin; MoRE by default")
    data: DemoData | RolloutData = Field(discriminator="source")
    targets: list[list[str] | str] | TargetCombos = Field(
        description="desired sets S: [[left], [right]], shorthand [left, right], or {size: k}")
    classifier: ClassifierSection = Field(default_factory=ClassifierSection)
    edit: EditSection = Field(default_factory=EditSection)
    eval: EvalSection = Field(default_factory=EvalSection)
    publish: PublishSection = Field(default_factory=PublishSection)
    output_dir: str = Field(default="runs/{name}", description="report, plot, recording; {name} is filled in")
    overwrite: bool = Field(default=False, description="run even if output_dir holds an earlier run's report or "
                            "spec (they are moved to output_dir/superseded/, nothing is deleted)")
    seed: int = 0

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
        if isinstance(v, DemoData) and v.per_mode and modes:
            bad = [m for m in v.per_mode if m not in modes]
            if bad:
                raise ValueError(f"per_mode names {bad}, which are not among modes {modes}")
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
