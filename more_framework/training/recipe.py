"""The training recipe of ``more train``: a validated model of every key, its meaning and its default.

A recipe is resolved in three layers, each key taken from the first that names it:

1. the training spec's ``training:`` section (and ``training.KEY=VALUE`` overrides on the command line);
2. the backbone's ``default_training()`` (a dict of some of these keys);
3. the framework defaults below: Diffusion Policy's recipe (Chi et al., 2023; AdamW, cosine schedule with
   warm-up, an EMA of the weights with diffusers' warm-up). A backbone that does not name ``warmup_steps`` or the
   ``ema_*`` keys trains with these values; the run prints, and the report and the zoo's provenance record,
   where each value came from (:func:`resolve_recipe`). ``ema_max_decay: 0`` turns the EMA off.

An unknown or ill-typed key is a :class:`~more_framework.spec.loader.SpecError` (field, value, allowed keys),
from the spec when it is loaded, and from a backbone's ``default_training()`` when the run starts.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Annotated, Any

from pydantic import BaseModel, BeforeValidator, ConfigDict, Field, create_model, field_validator


def _not_bool(v: Any) -> Any:
    if isinstance(v, bool):
        raise ValueError(f"a number is expected, not {v!r}")
    return v


_Int = Annotated[int, BeforeValidator(_not_bool)]
_Float = Annotated[float, BeforeValidator(_not_bool)]

#: where a value of the resolved recipe came from
SOURCE_SPEC, SOURCE_BACKBONE, SOURCE_FRAMEWORK = "spec", "backbone", "framework default"


class TrainRecipe(BaseModel):
    """Behaviour-cloning hyper-parameters (see the module docstring for how a recipe is resolved).

    The field defaults are the framework defaults. ``checkpoint_every`` and ``log_every`` change when snapshots
    and loss-curve points are written, never the weights."""

    model_config = ConfigDict(extra="forbid")

    steps: Annotated[_Int, Field(ge=1, description="optimiser steps (one batch each)")] = 20000
    batch_size: Annotated[_Int, Field(
        ge=1, description="training windows per step, drawn uniformly with replacement")] = 128
    lr: Annotated[_Float, Field(
        gt=0, description="peak AdamW learning rate: reached after warmup_steps, then cosine decay to 0 at "
                          "steps")] = 5e-4
    weight_decay: Annotated[_Float, Field(ge=0, description="AdamW (decoupled) weight decay")] = 1e-6
    betas: Annotated[tuple[_Float, _Float], Field(description="AdamW betas (beta1, beta2)")] = (0.95, 0.999)
    warmup_steps: Annotated[_Int, Field(
        ge=0, description="linear learning-rate warm-up from 0 over this many steps")] = 500
    ema_power: Annotated[_Float, Field(
        gt=0, description="EMA warm-up: the decay at step t is min(ema_max_decay, 1 - (1 + t) ** -ema_power)")] \
        = 0.75
    ema_max_decay: Annotated[_Float, Field(
        ge=0, le=1, description="the EMA decay's ceiling; the trained weights are the EMA weights (0: no EMA, "
                                "the last weights)")] = 0.9999
    checkpoint_every: Annotated[_Int, Field(
        ge=1, description="steps between training-state snapshots (resuming); does not change the weights")] = 1000
    log_every: Annotated[_Int, Field(
        ge=1, description="steps between loss-curve points; does not change the weights")] = 500

    @field_validator("betas")
    @classmethod
    def _betas_in_range(cls, v):
        if not all(0 <= b < 1 for b in v):
            raise ValueError(f"each beta must be in [0, 1) (got {list(v)})")
        return v

    @classmethod
    def from_dict(cls, d: dict, source: str = "<training recipe>") -> TrainRecipe:
        """A recipe from a complete or partial dict (missing keys: framework defaults); an unknown or
        ill-typed key is a :class:`~more_framework.spec.loader.SpecError`."""
        from ..spec.loader import validate_model

        return validate_model(dict(d), cls, source)

    def to_dict(self) -> dict:
        """The recipe as JSON values, keys in the order above (how reports and provenance record it)."""
        return {k: list(v) if isinstance(v, tuple) else v for k, v in self.__dict__.items()}


def _overrides_model() -> type[BaseModel]:
    """``TrainingOverrides``: the ``training:`` section of a training spec, the keys of :class:`TrainRecipe`
    with the same types and bounds, each optional (a key left out is the backbone's or the framework's). An
    explicit ``null`` is refused rather than read as "default"."""
    fields = {}
    for name, f in TrainRecipe.model_fields.items():
        ann = Annotated[(f.annotation, *f.metadata)] if f.metadata else f.annotation
        fields[name] = (ann, Field(default=None, description=f.description))
    return create_model("TrainingOverrides", __config__=ConfigDict(extra="forbid"),
                        __validators__={"_betas_in_range": field_validator("betas")(
                            TrainRecipe._betas_in_range.__func__)}, **fields)


TrainingOverrides = _overrides_model()


@dataclass(frozen=True)
class ResolvedRecipe:
    """A recipe and, per key, where its value came from (:data:`SOURCE_SPEC`, :data:`SOURCE_BACKBONE`,
    :data:`SOURCE_FRAMEWORK`)."""

    recipe: TrainRecipe
    sources: dict[str, str]
    backbone: str

    def lines(self) -> list[str]:
        """The recipe as aligned lines ``key  value  (source)``: what ``more train`` prints."""
        width = max(len(k) for k in TrainRecipe.model_fields)
        out = []
        for k, v in self.recipe.to_dict().items():
            src = self.sources[k]
            src = f"backbone {self.backbone}" if src == SOURCE_BACKBONE else src
            out.append(f"  {k:<{width}}  {v!s:<14} ({src})")
        return out


def resolve_recipe(backbone_name: str, backbone_defaults: Any, overrides: dict, source: str = "<spec>",
                   ) -> ResolvedRecipe:
    """The recipe a training runs: ``overrides`` (the spec's keys) over ``backbone_defaults`` (the backbone's
    ``default_training()``) over the framework defaults. A backbone whose defaults are not a valid partial recipe
    is a :class:`~more_framework.spec.loader.SpecError` naming the backbone."""
    from ..spec.loader import SpecError, validate_model

    where = f"backbone {backbone_name!r}: default_training()"
    if not isinstance(backbone_defaults, dict):
        raise SpecError(source, [f"{where} must return a dict of recipe keys (got "
                                 f"{type(backbone_defaults).__name__})"])
    try:
        validate_model(backbone_defaults, TrainRecipe, source)
    except SpecError as e:
        raise SpecError(source, [f"{where} -> {p}" for p in e.problems]) from None
    recipe = validate_model({**backbone_defaults, **overrides}, TrainRecipe, source)
    sources = {k: SOURCE_SPEC if k in overrides else SOURCE_BACKBONE if k in backbone_defaults
               else SOURCE_FRAMEWORK for k in TrainRecipe.model_fields}
    return ResolvedRecipe(recipe, sources, backbone_name)
