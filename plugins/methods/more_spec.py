"""The spec sections of the ``more`` method (MoRE): ``classifier`` and ``edit``, with the paper's defaults.

They are MoRE's own: the method declares them (``MoREMethod.spec_sections``) and the spec loader validates a
spec's ``classifier:`` and ``edit:`` with these models. ``docs/spec.md`` describes them field by field.
"""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid")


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


class AnchorRollouts(_Strict):
    """Closed-loop rollouts of the base policy whose desired-mode windows the anchor is computed on, instead of
    the editing demonstrations' (beyond the paper, docs/method.md): the states the base visits from the task's
    ``split`` starts, labeled by the spec's labeler. Never the evaluation's split or its reset seeds."""

    count: int = Field(default=100, ge=2, description="rollouts of the base policy")
    split: str = Field(default="demo", min_length=1, description="the task's reset split they start from (the "
                       "demonstrations' by default; the evaluation's splits are refused)")
    seed_start: int = Field(default=400_000, ge=0, description="their reset seeds (disjoint from the evaluation's "
                            "and from data.seed_start's)")
    only_successful: bool = Field(default=True, description="keep only the rollouts that succeeded")
    labeler: str | None = Field(default=None, min_length=1, description="the labeler plugin that gives the "
                                "rollouts their modes (none: the spec's; a labeler that reads recorded "
                                "annotations, such as annotation, labels no rollout: use geometry)")
    val_fraction: float = Field(default=0.2, gt=0, lt=1, description="held-out share (the anchor's part of the "
                                "held-out editing loss)")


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
    patience: int | None = Field(default=None, ge=1, description="stop after this many held-out checks (every "
                                 "val_every steps) without a new best; none by default (all steps, as in the "
                                 "paper); the best checkpoint so far is kept either way")
    anchor: float = Field(default=0.0, ge=0, description="weight of an anchor to the base policy on desired-mode "
                          "samples (the backbone's anchor_loss: for Diffusion Policy the squared difference of the "
                          "predicted noise, a bound on the KL between the reverse processes); 0: off, the paper's "
                          "objective. Beyond the paper (docs/method.md)")
    anchor_rollouts: AnchorRollouts | None = Field(
        default=None, description="compute the anchor on desired-mode windows of the base policy's own rollouts "
        "from wider starts instead of the demonstrations' (needs anchor > 0); none: the demonstrations'")
    redirect_until_step: int | None = Field(
        default=None, ge=1, description="redirect only the undesired-mode windows that start before this step of "
        "their episode (where the task's mode is decided; Push-T's geometry rule reads the first 50 steps); none: "
        "every window, the paper's objective. Beyond the paper (docs/method.md)")
    interpolate: float | list[float] | None = Field(
        default=None, description="return the weights base + interpolate x (edited - base), a point on the line "
        "between the base and the kept checkpoint in weight space (as WiSE-FT does for fine-tuned models; same "
        "modules, so no inference cost); a list of factors: the one with the lowest held-out editing loss, the "
        "criterion that keeps the edit's step; each in (0, 1]; none: the edited weights, the paper's. Beyond the "
        "paper (docs/method.md)")
    retain: bool = Field(default=True, description="ablation switch: the retain term")
    redirect: bool = Field(default=True, description="ablation switch: the redirect term")

    @field_validator("interpolate", mode="before")
    @classmethod
    def _numbers(cls, v):
        """Numbers (or a list of them) only: not a boolean, not a word (one message, not one per union branch)."""
        def number(f):
            if isinstance(f, bool):
                return False
            try:
                float(f)
                return True
            except (TypeError, ValueError):
                return False

        if v is not None and not (number(v) or (isinstance(v, list | tuple) and all(number(f) for f in v))):
            raise ValueError("a factor in (0, 1] or a list of factors (none: no interpolation)")
        return v

    @field_validator("interpolate")
    @classmethod
    def _factors(cls, v):
        factors = v if isinstance(v, list) else [] if v is None else [v]
        if isinstance(v, list) and not v:
            raise ValueError("an empty list of factors (none: no interpolation)")
        bad = [f for f in factors if not 0 < f <= 1]
        if bad:
            raise ValueError("each factor must lie in (0, 1] (1: the edit itself)")
        if len(set(factors)) != len(factors):
            raise ValueError("a factor repeats")
        return v

    @model_validator(mode="after")
    def _some_loss(self):
        if not (self.retain or self.redirect):
            raise ValueError("at least one of edit.retain and edit.redirect must be true")
        if self.anchor_rollouts is not None and not self.anchor:
            raise ValueError("edit.anchor_rollouts sets where the anchor is computed; it needs edit.anchor > 0 "
                             f"(got {self.anchor})")
        return self


class MoREOptions(_Strict):
    """MoRE takes no ``method.options``: its settings are the spec sections ``classifier`` and ``edit``."""
