"""The sweep file: a list of cells, each one serial command (``more apply``, ``more compare``, ``more train``,
``more tune`` or ``more zoo evaluate``) with its overrides and record name, optionally expanded over a ``grid`` of
spec fields."""

from __future__ import annotations

import re
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

#: a placeholder of a record name or an override: ``{edit.tau}`` (a grid axis)
PLACEHOLDER = re.compile(r"\{([A-Za-z_][\w.]*)\}")
_FIELD = re.compile(r"^[A-Za-z_][\w]*(\.[A-Za-z_][\w]*)*$")


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid")


class SweepCell(_Strict):
    """One serial command, or (with ``grid``) one per point of the grid."""

    kind: Literal["apply", "compare", "train", "tune", "zoo_evaluate"] = Field(
        description="the `more` command this cell runs (zoo_evaluate: `more zoo evaluate`)")
    spec: str | None = Field(default=None, min_length=1, description="the edit spec (apply, compare, tune) or "
                             "training spec (train); not for zoo_evaluate")
    record: str = Field(min_length=1, description="record name, results/records/NAME.json; may use {AXIS} of "
                        "the grid, e.g. push_t_tau{edit.tau}")
    overrides: list[str] = Field(default_factory=list, description="key.path=value overrides, as on the command "
                                 "line; may use {AXIS}; name=RECORD is added unless one sets name")
    grid: dict[str, list[Any]] = Field(default_factory=dict, description="spec field -> values; the cell runs "
                                       "once per combination, with FIELD=VALUE added to its overrides")
    methods: list[str] | None = Field(default=None, description="compare only: the methods (--methods)")
    options: list[str] = Field(default_factory=list, description="compare only: METHOD.KEY=VALUE (-o)")
    publish: bool = Field(default=False, description="compare only: --publish")
    candidates: list[str] = Field(default_factory=list, description="tune only: the candidates, "
                                  "edit.FIELD=V1,V2,... (each a --grid; every combination is one)")
    score: Literal["windows", "initial"] | None = Field(default=None, description="tune only: --score")
    seeds: list[int] = Field(default_factory=list, description="tune only: the training seeds to tune on (--seed)")
    ref: str | None = Field(default=None, min_length=1, description="zoo_evaluate only: the entry, TASK/NAME@VERSION")
    split: str | None = Field(default=None, min_length=1, description="zoo_evaluate only: the task's reset "
                              "distribution (--split; default eval)")

    @field_validator("overrides")
    @classmethod
    def _overrides_are_assignments(cls, v):
        bad = [o for o in v if "=" not in o or not o.partition("=")[0].strip()]
        if bad:
            raise ValueError(f"{bad[0]!r} is not of the form key.path=value")
        return v

    @field_validator("grid")
    @classmethod
    def _axes_are_fields(cls, v):
        for axis, values in v.items():
            if not _FIELD.match(axis):
                raise ValueError(f"grid axis {axis!r} is not a spec field path (key.path)")
            if not values:
                raise ValueError(f"grid axis {axis!r} has no values")
        return v

    @field_validator("options")
    @classmethod
    def _options_are_method_keys(cls, v):
        bad = [o for o in v if not re.match(r"^[^.=]+\.[^=]+=", o)]
        if bad:
            raise ValueError(f"{bad[0]!r} is not of the form METHOD.KEY=VALUE")
        return v

    @model_validator(mode="after")
    def _compare_fields_only_for_compare(self):
        for kind, fields in (("compare", ("methods", "options", "publish")), ("tune", ("candidates", "score", "seeds")),
                             ("zoo_evaluate", ("ref", "split"))):
            given = [k for k in fields if k in self.model_fields_set]
            if self.kind != kind and given:
                raise ValueError(f"{', '.join(given)}: only for kind {kind} (this cell is {self.kind})")
        if self.kind == "zoo_evaluate":
            given = [k for k in ("spec", "overrides", "grid") if getattr(self, k)]
            if given:
                raise ValueError(f"{', '.join(given)}: not for kind zoo_evaluate (it evaluates the entry {self.ref!r} "
                                 "as its provenance describes it)")
            if not self.ref:
                raise ValueError("ref: a zoo_evaluate cell needs the entry to evaluate (TASK/NAME@VERSION)")
        elif not self.spec:
            raise ValueError(f"spec: a {self.kind} cell needs its spec")
        if self.kind == "tune" and not self.candidates:
            raise ValueError("candidates: a tune cell needs at least one edit.FIELD=V1,V2,... (its --grid)")
        unknown = [p for p in PLACEHOLDER.findall(self.record) if p not in self.grid]
        if unknown:
            raise ValueError(f"record {self.record!r}: {{{unknown[0]}}} is not a grid axis (axes: "
                             f"{', '.join(self.grid) or 'none'})")
        if len(self.grid_points()) > 1 and not PLACEHOLDER.search(self.record):
            raise ValueError(f"record {self.record!r}: a grid cell's record name needs a {{AXIS}} placeholder, "
                             f"e.g. {self.record}_{{{next(iter(self.grid))}}}")
        return self

    def grid_points(self) -> list[dict[str, Any]]:
        """Every combination of the grid's values, in the file's order (one empty point without a grid)."""
        return grid_points(self.grid)


def grid_points(grid: dict[str, list[Any]]) -> list[dict[str, Any]]:
    """Every combination of a grid's values (``{axis: [values]}``), in the order of the axes, the last axis varying
    fastest (one empty point for an empty grid). ``more sweep`` and ``more tune`` expand their grids with it."""
    points: list[dict[str, Any]] = [{}]
    for axis, values in grid.items():
        points = [{**p, axis: v} for p in points for v in values]
    return points


class SweepFile(_Strict):
    description: str = ""
    cells: list[SweepCell] = Field(min_length=1)
