"""The training spec of ``more train``: a base policy (or a filtered-retrain reference) from demonstrations."""

from __future__ import annotations

import re
from typing import Any

from pydantic import Field, field_serializer, field_validator

from ..training.recipe import TrainingOverrides
from .schema import DEVICE_PATTERN, EvalSection, LeRobotSource, PluginRef, _Strict, check_entry_name


class BackboneSection(_Strict):
    name: str = Field(min_length=1)
    config: dict[str, Any] = Field(default_factory=dict, description="architecture overrides")


class TrainPublish(_Strict):
    enabled: bool = True
    zoo: str | None = None
    name: str = Field(min_length=1, description="zoo entry name, e.g. push_t/dp-base")

    @field_validator("name")
    @classmethod
    def _entry_name(cls, v):
        check_entry_name(v, ())
        return v


class TrainSpec(_Strict):
    name: str = Field(min_length=1, pattern=r"^[A-Za-z0-9_.\-]+$")
    description: str = ""
    zoo: str = "zoo"
    task: PluginRef
    backbone: BackboneSection
    dataset: str | LeRobotSource = Field(description="a dataset directory of ours (more demos), or a LeRobotDataset: "
                                         "{source: lerobot, root: ..., features: ...}")
    labeler: PluginRef = Field(default_factory=lambda: PluginRef(name="annotation"))
    keep_modes: list[str] | None = Field(
        default=None, description="train only on episodes of these modes (the filtered-retrain reference)")
    only_successful: bool = True
    training: TrainingOverrides = Field(
        default_factory=TrainingOverrides,
        description="recipe keys (more_framework.training.recipe.TrainRecipe) over the backbone's default_training()")
    seed: int = 0
    device: str = Field(default="cpu", description="where the policy trains and is evaluated: cpu, cuda, cuda:N or "
                        "auto (cuda when there is one); not part of a snapshot's key, so a training resumes on "
                        "another device (its numbers then differ in float detail)")
    eval: EvalSection = Field(default_factory=EvalSection)
    targets: list[list[str]] | None = Field(
        default=None, description="desired sets to report SR for; default: every single mode")
    publish: TrainPublish
    state_dir: str = Field(default="runs/train/{name}/state", description="resumable training snapshots")
    output_dir: str = "runs/train/{name}"

    @field_validator("device")
    @classmethod
    def _device(cls, v):
        if not re.match(DEVICE_PATTERN, v):
            raise ValueError("device must be cpu, cuda, cuda:N (N = 0, 1, ...) or auto")
        return v

    @field_serializer("training")
    def _only_keys_given(self, v, info):
        """The keys the spec names, as written (a key left out is the backbone's or the framework's)."""
        return v.model_dump(mode=info.mode, exclude_unset=True)
