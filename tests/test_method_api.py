"""The method-agnostic core: each method declares its options model and the spec sections it owns (validated like
the rest of the spec), contributes its own report section, and the report is a typed model; a method written
against the old API still works."""

import json
from pathlib import Path

import pytest
from pydantic import BaseModel, ConfigDict, Field

from more_framework import hookimpl
from more_framework.plugin_api import EditMethod, MethodOutput, Registry
from more_framework.records import load_record, records_dir
from more_framework.report.markdown import render_markdown
from more_framework.report.model import CompareReport, RunReport
from more_framework.spec.loader import SpecError, load_spec, spec_to_dict
from more_framework.spec.schema import EditSpec, edit_spec_model

ROOT = Path(__file__).resolve().parent.parent
SPEC = ROOT / "specs/push_t.yaml"


class _Methods:
    """A plugin object registering the given method classes."""

    def __init__(self, *methods):
        self.methods = list(methods)

    @hookimpl
    def more_register_methods(self):
        return self.methods


class OldStyleMethod(EditMethod):
    """A method written before options models, spec sections and report sections existed."""

    name = "old_style"

    def __init__(self, scale: float = 1.0):
        self.scale = scale

    def apply(self, ctx, target, seed):
        return MethodOutput(ctx.base, {"scale": self.scale})


class MySection(BaseModel):
    model_config = ConfigDict(extra="forbid")
    steps: int = Field(default=100, ge=1)


class SectionMethod(EditMethod):
    name = "with_section"
    spec_sections = {"my_edit": MySection}

    def apply(self, ctx, target, seed):
        return MethodOutput(ctx.base, {"steps": ctx.section("my_edit", MySection).steps})


def test_the_core_spec_knows_no_method_and_moRE_owns_its_sections():
    assert "edit" not in EditSpec.model_fields and "classifier" not in EditSpec.model_fields
    model = edit_spec_model()
    assert {"edit", "classifier"} <= set(model.model_fields)
    assert "owned by method 'more'" in model.model_fields["edit"].description
    # `more spec schema` prints the whole: the core and every installed method's sections
    props = model.model_json_schema()["properties"]
    assert {"edit", "classifier", "method", "eval", "targets"} <= set(props)


def test_existing_specs_and_overrides_load_as_before():
    s = load_spec(SPEC, ["edit.gamma=0.005", "classifier.max_epochs=3", "edit.retain=false"])
    assert (s.edit.gamma, s.classifier.max_epochs, s.edit.retain, s.edit.redirect) == (0.005, 3, False, True)
    d = spec_to_dict(s)
    # the dump is the one spec.resolved.json, reports and zoo provenance always held, in the same order, and the
    # runtime section (device, dtype, ...) at the end since it exists
    assert list(d) == ["name", "description", "zoo", "modes", "task", "policy", "features", "labeler", "method",
                       "data", "targets", "classifier", "edit", "eval", "publish", "output_dir", "overwrite", "seed",
                       "runtime"]
    assert d["edit"]["ema"] is None and d["classifier"]["feature_draws"] == 4
    for path in sorted((ROOT / "specs").glob("*.yaml")):
        load_spec(path)


@pytest.mark.parametrize("override, expected", [
    ("foo=1", "foo: unknown key; allowed keys here: classifier, data, description, edit, eval,"),
    ("edit.gama=1", "edit.gama: unknown key; allowed keys here: anchor, anchor_rollouts, batch_size, ema, gamma"),
    ("edit.retain=false", None),
    ("classifier.hidden=0", "classifier.hidden: Input should be greater than or equal to 1 (got 0)"),
])
def test_method_sections_are_validated_like_the_spec(override, expected):
    if expected is None:
        load_spec(SPEC, [override])
        return
    with pytest.raises(SpecError) as e:
        load_spec(SPEC, [override])
    assert expected in str(e.value) and len(str(e.value).splitlines()) <= 3


def _resolve(*overrides, registry=None):
    from more_framework.resolve import resolve_spec

    spec = load_spec(SPEC, list(overrides), registry=registry)
    return resolve_spec(spec, registry=registry, source="s.yaml")


@pytest.mark.parametrize("options, expected", [
    ("{alpha: abc}", "method.options.alpha: Input should be a valid number"),
    ("{alpa: 1}", "method.options.alpa: unknown key; allowed keys here: alpha, bc_coeff, bias, budget_from, lr"),
    ("{bias: 2}", "method.options.bias: Input should be less than or equal to 1 (got 2)"),
    ("{budget_from: edti}", "method.options.budget_from: Input should be 'edit'"),
])
def test_method_options_are_validated_by_the_methods_model(options, expected):
    with pytest.raises(SpecError) as e:
        _resolve("method.name=cpl", f"method.options={options}")
    assert expected in str(e.value) and len(str(e.value).splitlines()) <= 3


def test_more_takes_no_options_its_settings_are_its_sections():
    with pytest.raises(SpecError, match=r"method.options.gamma: unknown key; no keys are allowed here"):
        _resolve("method.name=more", "method.options={gamma: 1}")


def test_compare_options_are_checked_before_any_work():
    from more_framework.compare import create_methods

    s = load_spec(SPEC)
    with pytest.raises(SpecError, match=r"-o cpl.alpa: unknown key; allowed keys here: alpha"):
        create_methods(s, ["more", "cpl"], method_options={"cpl": {"alpa": 1}})
    ((cpl, opts),) = create_methods(s, ["cpl"], method_options={"cpl": {"alpha": 1, "val_every": 2}})
    assert opts == {"alpha": 1, "val_every": 2} and cpl.alpha == 1.0 and cpl.val_every == 2 and cpl.pairs == 16
    # a method's own cross-section check (EditMethod.spec_problems) runs for the methods compared, and only theirs
    s = load_spec(SPEC, ["runtime.dtype=bfloat16", "edit.interpolate=0.5"])
    with pytest.raises(SpecError, match=r"edit.interpolate: the interpolated weights would be rounded"):
        create_methods(s, ["cpl", "more"])
    assert [m.name for m, _ in create_methods(s, ["cpl"])] == ["cpl"]


def test_cpl_takes_its_budget_from_the_edit_section_only_through_its_own_option():
    from more_plugins.methods.cpl import CPLMethod

    s = load_spec(SPEC, ["edit.steps=7", "edit.lr=3e-5"])
    assert CPLMethod().budget(s) == (7, 3e-5)
    assert CPLMethod(steps=5).budget(s) == (5, 3e-5)
    assert CPLMethod(budget_from=None).budget(s) == (300, 1e-4)
    assert CPLMethod().settings(s)["steps"] == 7 and CPLMethod().settings(s)["budget_from"] == "edit"


def test_a_method_written_against_the_old_api_still_works():
    reg = Registry(extra_plugins=[_Methods(OldStyleMethod)])
    assert "old_style" in reg.names("method") and not reg.broken
    r = _resolve("method.name=old_style", "method.options={scale: 2}", registry=reg)
    assert r.method.scale == 2 and r.method.settings(r.spec) == {}
    with pytest.raises(SpecError, match="bad options for method plugin 'old_style'.*unexpected keyword"):
        _resolve("method.name=old_style", "method.options={nope: 2}", registry=reg)


def test_a_third_party_method_owns_its_section():
    reg = Registry(extra_plugins=[_Methods(SectionMethod)])
    s = load_spec(SPEC, ["my_edit.steps=5"], registry=reg)
    assert s.my_edit.steps == 5 and spec_to_dict(s)["my_edit"] == {"steps": 5}
    keys = list(spec_to_dict(s))
    assert keys.index("targets") < keys.index("edit") < keys.index("my_edit") < keys.index("eval")
    with pytest.raises(SpecError, match=r"my_edit.stepz: unknown key; allowed keys here: steps"):
        load_spec(SPEC, ["my_edit.stepz=5"], registry=reg)
    # without the plugin the section is an unknown key
    with pytest.raises(SpecError, match=r"my_edit: unknown key"):
        load_spec(SPEC, ["my_edit.steps=5"])


class ClashingMethod(EditMethod):
    name = "clashing"
    spec_sections = {"edit": MySection}

    def apply(self, ctx, target, seed):
        raise NotImplementedError


class CoreFieldMethod(EditMethod):
    name = "core_field"
    spec_sections = {"eval": MySection}

    def apply(self, ctx, target, seed):
        raise NotImplementedError


def test_a_method_whose_sections_clash_is_contained():
    reg = Registry(extra_plugins=[_Methods(ClashingMethod, CoreFieldMethod)])
    reasons = " | ".join(b.reason for b in reg.broken)
    assert "section 'edit' is already owned by method 'more'" in reasons
    assert "'eval' is a field of the spec itself" in reasons
    assert "clashing" not in reg.names("method") and "more" in reg.names("method")
    assert load_spec(SPEC, registry=reg).edit.gamma == 0.02  # MoRE's section is untouched


def _committed(kind: str) -> list[dict]:
    out = []
    for f in sorted(records_dir().glob("*.json")):
        rec = load_record(f.stem)
        if rec["kind"] == kind:
            out.append(rec["report"])
    return out


def test_committed_records_read_and_write_back_through_the_report_model():
    """report.json is the model's serialisation: a committed run record reads as a RunReport and writes back
    as exactly the JSON it was (field names, nesting and order)."""
    reports = _committed("apply")
    assert reports
    for rep in reports:
        model = RunReport.model_validate(rep)
        assert json.dumps(model.to_dict()) == json.dumps(rep)
        assert model.targets[0].edited.per_seed[0].edit["best_step"] >= 0
        # read access as the dict it used to be
        assert model["targets"][0]["label"] == rep["targets"][0]["label"] and "latency" in model
        assert "| original |" in render_markdown(model)
    for rep in _committed("compare"):
        assert json.dumps(CompareReport.model_validate(rep).to_dict()) == json.dumps(rep)


def test_old_style_report_section_is_the_default_line():
    rep = RunReport.model_validate(_committed("apply")[0])
    assert OldStyleMethod().report_section(rep) == [f"Method `{rep.method}` ({rep.method_kind}).", ""]
    from more_plugins.methods.more_method import MoREMethod

    lines = MoREMethod().report_section(rep)
    assert lines[0] == "## Classifier and edit" and any("| best edit step |" in x for x in lines)
