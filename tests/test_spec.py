"""Spec loading: omegaconf overrides and interpolation, pydantic validation, one-screen errors."""

import re
import subprocess
import sys
from pathlib import Path

import pytest

from more_framework.spec.loader import SpecError, load_spec

SPEC = "specs/push_t.yaml"


@pytest.fixture(autouse=True)
def _cwd(project_root, monkeypatch):
    monkeypatch.chdir(project_root)


def test_default_spec_loads():
    s = load_spec(SPEC)
    assert s.task.name == "push_t"
    assert s.target_sets() == [("left",), ("right",)]
    assert s.edit.tau == 0.5
    assert s.output_dir == "runs/push_t"  # ${name} interpolation


def test_overrides_apply_and_interpolate():
    s = load_spec(SPEC, ["edit.gamma=0.002", "name=other", "eval.training_seeds=[0,1,2]"])
    assert s.edit.gamma == 0.002
    assert s.output_dir == "runs/other"
    assert s.eval.training_seeds == [0, 1, 2]


def test_target_combinations(tmp_path):
    y = tmp_path / "s.yaml"
    y.write_text(open(SPEC).read().replace("modes: [left, right]", "modes: [a, b, c, d]")
                 .replace("targets: [[left], [right]]", "targets: {size: 2}")
                 .replace("per_mode: {left: 40, right: 56}", ""))
    s = load_spec(y)
    assert len(s.target_sets()) == 6
    assert ("a", "b") in s.target_sets()


@pytest.mark.parametrize("override, expected", [
    ("edit.gamma=-1", "edit.gamma: Input should be greater than or equal to 0 (got -1)"),
    ("edit.gama=1", "edit.gama: unknown key; allowed keys here: anchor, anchor_rollouts, batch_size, ema, gamma"),
    ("data.source=foo", "data.source: 'foo' is not allowed; expected one of 'demos', 'rollouts'"),
    ("targets=[[up]]", "targets: ['up'] not among modes ['left', 'right']"),
    ("targets=[[left,right]]", "keeps every mode"),
    ("eval.seeds=abc", "eval.seeds: Input should be a valid integer"),
    ("edit.tau=1.5", "edit.tau: Input should be less than or equal to 1 (got 1.5)"),
    ("data.per_mode.up=3", "per_mode names ['up']"),
    ("edit.interpolate=1.5", "edit.interpolate: each factor must lie in (0, 1] (1: the edit itself) (got 1.5)"),
    ("edit.interpolate=[0.5,0]", "edit.interpolate: each factor must lie in (0, 1] (1: the edit itself) (got [0.5, 0"),
    ("edit.interpolate=[]", "edit.interpolate: an empty list of factors (none: no interpolation) (got [])"),
    ("edit.interpolate=[0.5,0.5]", "edit.interpolate: a factor repeats (got [0.5, 0.5])"),
    ("edit.interpolate=true", "edit.interpolate: a factor in (0, 1] or a list of factors (none: no interpolation) "
                              "(got True)"),
    ("edit.interpolate=half", "edit.interpolate: a factor in (0, 1] or a list of factors (none: no interpolation) "
                              "(got 'half')"),
])
def test_errors_name_field_value_and_allowed(override, expected):
    with pytest.raises(SpecError) as e:
        load_spec(SPEC, [override])
    assert expected in str(e.value)
    assert len(str(e.value).splitlines()) <= 4


def test_missing_required_field(tmp_path):
    y = tmp_path / "s.yaml"
    y.write_text("name: x\nmodes: [a, b]\n")
    with pytest.raises(SpecError) as e:
        load_spec(y)
    msg = str(e.value)
    for f in ("task: required", "policy: required", "features: required", "labeler: required",
              "data: required", "targets: required"):
        assert f in msg


def test_bad_yaml_and_missing_file(tmp_path):
    y = tmp_path / "s.yaml"
    y.write_text("name: [unclosed\n")
    with pytest.raises(SpecError, match="cannot read the YAML"):
        load_spec(y)
    with pytest.raises(SpecError, match="file not found"):
        load_spec(tmp_path / "nope.yaml")


def test_cli_prints_error_without_traceback(project_root):
    r = subprocess.run([sys.executable, "-m", "more_framework.cli", "spec", "validate", SPEC, "edit.tau=0"],
                       capture_output=True, text=True, cwd=project_root)
    assert r.returncode == 2
    assert "edit.tau: Input should be greater than 0 (got 0)" in r.stderr
    assert "Traceback" not in r.stderr + r.stdout


def test_every_shipped_spec_resolves_against_the_shipped_zoo():
    """Each edit spec in specs/ validates and resolves: its plugins exist, its modes match the task's and its
    base checkpoint is in the shipped zoo, and `more apply` without a spec runs the knife-handover spec."""
    from more_framework.cli import DEFAULT_SPEC
    from more_framework.resolve import resolve_spec

    assert DEFAULT_SPEC == "specs/knife_handover.yaml"
    root = Path(__file__).resolve().parent.parent
    specs = sorted((root / "specs").glob("*.yaml"))
    assert root / DEFAULT_SPEC in specs
    for path in specs:
        r = resolve_spec(load_spec(path), source=str(path))
        assert r.base_entry is not None and r.base_path.is_dir(), path
        assert set(load_spec(path).modes) <= set(r.task.modes), path


@pytest.mark.parametrize("name, expected", [
    ("../x", "does not make a zoo entry name"),
    ("push_t/{nokey}", "unknown placeholder {nokey}"),
    ("push_t/a@2", "names a version"),
    ("noslash", "does not make a zoo entry name"),
])
def test_publish_name_is_checked_before_any_work(name, expected):
    with pytest.raises(SpecError, match=re.escape(expected)):
        load_spec(SPEC, [f"publish.name={name}"])


def test_compare_publish_needs_method_in_the_name():
    from more_framework.compare import compare_methods

    s = load_spec(SPEC, ["publish.name=push_t/dp-{target}"])
    with pytest.raises(ValueError, match="has no {method}"):
        compare_methods(s, ["more", "cpl"], publish=True)
