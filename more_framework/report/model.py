"""The typed reports: what ``more apply`` writes as ``report.json`` (:class:`RunReport`) and ``more compare`` as
``compare.json`` (:class:`CompareReport`), written and read only through these models.

The engine builds a :class:`RunReport`; ``report.json`` is :meth:`ReportModel.to_json`; ``report.md``
(:mod:`.markdown`), the command line's summary, ``more compare`` and ``scripts/results_table.py`` (over the committed
records in ``results/records/``) read it back with :meth:`ReportModel.model_validate` / :meth:`ReportModel.load`.

The JSON is the one reports have always had (the committed records hold it): the same field names and nesting, in
the same order. A field is written only when it was set, so a report without, say, a latency measurement or one of
an earlier version reads and writes back as it was; fields the models do not name are kept (``extra="allow"``).
Reports were plain dicts once: a report still reads like one (``report["targets"]``, ``report.get("latency")``,
``"completed" in row``) for code written then.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from pydantic import BaseModel, ConfigDict, Field


class ReportModel(BaseModel):
    """A part of a report: typed fields, unknown ones kept, written without the fields that were never set."""

    model_config = ConfigDict(extra="allow")

    # -- read access as a dict (reports were dicts before they were typed)
    def __getitem__(self, key: str):
        if key not in self:
            raise KeyError(key)
        return getattr(self, key)

    def __contains__(self, key: object) -> bool:
        return isinstance(key, str) and (key in self.model_fields_set or key in (self.__pydantic_extra__ or {}))

    def get(self, key: str, default=None):
        return getattr(self, key) if key in self else default

    def keys(self) -> list[str]:
        return list(self.to_dict())

    # -- writing
    def to_dict(self) -> dict:
        """The JSON-shaped dict (only the fields set; numpy scalars are left for :meth:`to_json`)."""
        return self.model_dump(exclude_unset=True)

    def to_json(self, indent: int = 2) -> str:
        return json.dumps(self.to_dict(), indent=indent, default=float)

    @classmethod
    def load(cls, path: str | Path):
        return cls.model_validate(json.loads(Path(path).read_text()))


# ------------------------------------------------------------------------------------------------ rates
class AvgMax(ReportModel):
    avg: float
    max: float


class Rates(ReportModel):
    """SR (completed and in the desired set) and TCR (completed) of ``n`` rollouts, with their counts and 95 %
    Wilson intervals (:func:`more_framework.eval.metrics.pooled_rates`, ``rollout_summary``)."""

    n: int
    completed: int | None = None
    completed_in_target: int | None = None
    sr: float
    tcr: float
    sr_ci95: list[float] | None = None
    tcr_ci95: list[float] | None = None
    #: rollouts per geometry mode (all, and the completed ones)
    modes: dict[str, int] | None = None
    modes_completed: dict[str, int] | None = None


class SeedResult(Rates):
    """One training seed's evaluation of one target, with what the method's ``apply`` reported (``edit``: its
    info and ``wall_s``)."""

    training_seed: int
    edit: dict[str, Any] = Field(default_factory=dict)
    #: the same policy on the wider starts of ``eval.robustness`` (absent when that is off)
    robustness: Rates | None = None


class EditedRates(Rates):
    """A target's edited-policy rates, every training seed's rollouts pooled."""

    sr_std_over_seeds: float | None = None
    tcr_std_over_seeds: float | None = None
    per_seed: list[SeedResult] = Field(default_factory=list)


class TargetRow(ReportModel):
    """One desired set S: the base policy's and the edited policy's rates, and the zoo entry published."""

    target: list[str] = Field(default_factory=list)
    label: str
    base: Rates
    edited: EditedRates
    zoo_entry: str | None = None
    #: the base and the edited policy on the wider starts of ``eval.robustness`` (every training seed pooled;
    #: absent when that is off)
    base_robust: Rates | None = None
    edited_robust: EditedRates | None = None


class SummaryRow(ReportModel):
    sr: AvgMax
    tcr: AvgMax
    #: every target's rollouts together
    pooled: Rates | None = None


class Summary(ReportModel):
    """Avg / Max over the targets, and the pooled rates, of the base and the edited policies."""

    base: SummaryRow
    edited: SummaryRow


# ------------------------------------------------------------------------------------------------ run report
class BaseRef(ReportModel):
    checkpoint: str
    digest: str | None = None


class EvalInfo(ReportModel):
    seeds: int
    seed_start: int | None = None
    training_seeds: list[int]
    split: str | None = None
    #: ``{"split", "seeds", "seed_start"}`` of the wider-start evaluation, when there is one
    robustness: dict[str, Any] | None = None


class Latency(ReportModel):
    """One ``predict_action_chunk`` call (batch 1) of the base and the edited policy, interleaved."""

    base_ms: float | None = None
    edited_ms: float | None = None
    ratio: float | None = None
    cpu_ratio: float | None = None
    repeats: int | None = None
    #: exact FLOPs of one chunk, ``{"base", "edited"}``, or ``{"error"}`` when the counter cannot trace it
    flops: dict[str, Any] | None = None
    #: :func:`more_framework.engine.compare_architecture`
    architecture: dict[str, bool] | None = None


class Failure(ReportModel):
    stage: str
    error: str


class CompletedTarget(ReportModel):
    """A target evaluated before a run failed (a failure report's ``completed``)."""

    target: list[str]
    label: str
    training_seed: int
    edited: SeedResult
    zoo_entry: str | None = None


class RunHeader(ReportModel):
    """What every ``more apply`` report starts with (closed-loop :class:`RunReport`, offline
    :class:`~more_framework.report.offline.OfflineReport`): the run, its plugins, base, editing data and settings."""

    name: str = ""
    description: str = ""
    task: str = ""
    modes: list[str] = Field(default_factory=list)
    backbone: str = ""
    features: str | None = None
    labeler: str | None = None
    method: str = ""
    method_kind: str = ""
    base: BaseRef | None = None
    #: :attr:`more_framework.data.editing.EditingData.summary`
    editing_data: dict[str, Any] | None = None
    #: every method section of the spec (``edit``, ``classifier``, ...) and ``method`` (name, options)
    settings: dict[str, Any] | None = None


class RunReport(RunHeader):
    """``report.json`` of ``more apply``. A run that failed after claiming its output directory has ``failed``,
    ``completed`` and ``published`` instead of the targets, summary and artifacts. The engine sets every field of
    its kind of report; a reader is given what a record holds (the tables read records of every version)."""

    eval: EvalInfo | None = None
    targets: list[TargetRow] | None = None
    summary: Summary | None = None
    #: what the method's ``prepare`` returned, per training seed (as a string), with its ``wall_s``
    prepare: dict[str, dict[str, Any]] | None = None
    latency: Latency | None = None
    timing: dict[str, float] = Field(default_factory=dict)
    artifacts: dict[str, Any] | None = None
    code: dict[str, Any] = Field(default_factory=dict)
    environment: dict[str, Any] = Field(default_factory=dict)
    started: str = ""
    loaded: dict[str, Any] = Field(default_factory=dict)
    spec: dict[str, Any] = Field(default_factory=dict)
    failed: Failure | None = None
    completed: list[CompletedTarget] | None = None
    published: list[str] | None = None
    #: what the method runs with (``EditMethod.settings``)
    method_settings: dict[str, Any] | None = None
    #: the method's own part of report.md (``EditMethod.report_section``)
    method_section: list[str] | None = None


# ------------------------------------------------------------------------------------------------ compare
class Counts(ReportModel):
    """A method's rates on one target in a comparison, with the rollout counts behind them."""

    sr: float
    tcr: float
    n: int
    completed: int | None = None
    completed_in_target: int | None = None


class SeedCounts(ReportModel):
    training_seed: int | None = None
    n: int
    completed: int | None = None
    completed_in_target: int | None = None
    sr: float
    tcr: float
    modes: dict[str, int] | None = None


class CompareRow(ReportModel):
    """One line of the comparison: the original policy, or one method."""

    method: str
    kind: str
    sr: AvgMax
    tcr: AvgMax
    latency_ratio: float | None = None
    latency_ms: float | None = None
    edit_s_per_target: float
    #: the options it was given (``method.options`` and ``-o``), as written
    options: dict[str, Any] | None = None
    per_target: dict[str, Counts]
    per_seed: dict[str, list[SeedCounts]] | None = None
    #: per target, the rollouts from the wider starts of ``eval.robustness`` (absent when that is off)
    per_target_robust: dict[str, Counts] | None = None
    #: what the method ran with (``EditMethod.settings``)
    settings: dict[str, Any] | None = None


class CompareReport(ReportModel):
    """``compare.json`` of ``more compare`` (``paths``, the files written, is added for the caller only)."""

    name: str
    task: str
    backbone: str
    targets: list[str]
    eval_seeds: int
    training_seeds: list[int]
    rows: list[CompareRow]
    base_sr: AvgMax | None = None
    base_latency_ms: float | None = None
    wall_s: float | None = None
    editing_data: dict[str, Any] | None = None
    base: BaseRef | None = None
    code: dict[str, Any] = Field(default_factory=dict)
    environment: dict[str, Any] = Field(default_factory=dict)
    started: str = ""
    loaded: dict[str, Any] = Field(default_factory=dict)
    spec: dict[str, Any] = Field(default_factory=dict)
    paths: dict[str, str] | None = None

    def row(self, method: str) -> CompareRow | None:
        return next((r for r in self.rows if r.method == method), None)
