"""The evidence rules: tables regenerate from the committed records, a record says when its code changed,
rates carry Wilson intervals, records are never overwritten silently."""

import copy
import math
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "scripts"))

import record_tables  # noqa: E402
import results_table  # noqa: E402
from doc_tables import readme_zoo, results_rows  # noqa: E402

from more_framework.eval.metrics import pooled_rates, wilson_interval  # noqa: E402
from more_framework.records import RecordError, check_writable, load_record, write_record  # noqa: E402
from more_framework.zoo.provenance import code_fingerprint  # noqa: E402


def test_every_generated_document_matches_the_committed_records():
    """`python scripts/results_table.py` would change nothing: every number in docs/results.md, docs/zoo.md,
    README.md and benchmarks/results/*.md is what the records in results/records (and the zoo's evaluations)
    give, with every stale record marked as such."""
    assert results_table.main(["--check"]) == 0, "run `python scripts/results_table.py` and commit the result"


def test_wilson_interval_known_values():
    assert wilson_interval(0, 10) == pytest.approx((0.0, 27.75), abs=0.01)
    assert wilson_interval(10, 10) == pytest.approx((72.25, 100.0), abs=0.01)
    assert wilson_interval(5, 10) == pytest.approx((23.66, 76.34), abs=0.01)
    assert all(wilson_interval(0, n)[0] == 0.0 and wilson_interval(n, n)[1] == 100.0 for n in (1, 3, 50, 150, 999))
    assert wilson_interval(48, 50) == pytest.approx((86.5, 98.9), abs=0.1)
    assert all(math.isnan(x) for x in wilson_interval(0, 0))
    r = pooled_rates(45, 49, 50)
    assert r["sr"] == 90.0 and r["tcr"] == 98.0 and r["sr_ci95"][0] < 90.0 < r["sr_ci95"][1]


def _report(**code_changes) -> dict:
    from more_framework.plugin_api.manager import default_registry

    reg = default_registry()
    code = code_fingerprint([reg.create("task", "push_t"), reg.create("backbone", "diffusion_policy")])
    code["files"].update(code_changes)
    return {"code": code}


def test_a_record_is_marked_when_code_it_depends_on_has_changed():
    fresh = _report()
    assert record_tables.changed_files(fresh) == []
    notes = []
    assert "†" not in record_tables.code_cell(fresh, notes, "row") and notes == []
    # a computational module of the framework and a plugin that took part: marked, with the file named
    stale = _report(**{"more_framework/method/edit.py": "0" * 16, "plugins/push_t/env.py": "1" * 16})
    assert record_tables.changed_files(stale) == ["more_framework/method/edit.py", "plugins/push_t/env.py"]
    cell = record_tables.code_cell(stale, notes, "MoRE row")
    assert cell.endswith("†") and "more_framework/method/edit.py" in notes[0] and "MoRE row" in notes[0]
    # presentation code, and a plugin that did not take part, do not make the numbers stale
    other = _report(**{"more_framework/cli.py": "2" * 16, "more_framework/report/markdown.py": "3" * 16,
                       "plugins/knife_handover/env.py": "4" * 16})
    assert record_tables.changed_files(other) == []
    # a file the run had that is gone now also counts
    gone = _report(**{"more_framework/method/old_module.py": "5" * 16})
    assert record_tables.changed_files(gone) == ["more_framework/method/old_module.py"]


def test_with_the_modules_a_run_used_only_those_count():
    rep = _report(**{"more_framework/compare.py": "6" * 16, "more_framework/method/edit.py": "7" * 16})
    rep["modules_used"] = ["more_framework/engine.py", "more_framework/method/edit.py", "more_framework/cli.py"]
    assert record_tables.changed_files(rep) == ["more_framework/method/edit.py"]
    from more_framework.records import modules_used

    used = modules_used()
    assert "more_framework/records.py" in used and all(u.endswith(".py") for u in used)
    # a record that lists modules but no plugin ones (its plugins came from another checkout's editable install):
    # the folders of the plugins that took part count, and a plugin module of another one still does not
    rep = _report(**{"plugins/push_t/env.py": "8" * 16, "plugins/knife_handover/task.py": "9" * 16})
    rep["modules_used"] = ["more_framework/engine.py"]
    assert record_tables.changed_files(rep) == ["plugins/push_t/env.py"]
    rep["modules_used"] = ["more_framework/engine.py", "plugins/diffusion_policy/backbone.py"]
    assert record_tables.changed_files(rep) == []


def test_a_plugin_module_imported_by_the_registry_alone_does_not_make_a_row_stale():
    """The registry imports every installed plugin at start, so every run's modules_used lists the π0.5 plugin;
    a Push-T run depends on the plugins that took part and on what they import, across folders too."""
    rep = _report(**{"plugins/pi05/policy.py": "a" * 16, "plugins/diffusion_policy/unet.py": "b" * 16})
    closure = record_tables.plugin_closure(rep["code"])
    assert "plugins/diffusion_policy/unet.py" in closure and "plugins/push_t/env.py" in closure
    assert "plugins/pi05/policy.py" not in closure and "plugins/knife_handover/task.py" not in closure
    # the Diffusion Policy backbone exports LeRobot checkpoints: a module of another folder it imports counts
    assert "plugins/lerobot_diffusion/export.py" in closure
    rep["modules_used"] = ["more_framework/engine.py", "plugins/pi05/policy.py", "plugins/diffusion_policy/unet.py",
                           "plugins/push_t/env.py"]
    assert record_tables.changed_files(rep) == ["plugins/diffusion_policy/unet.py"]
    # the same change to π0.5 marks a run in which π0.5 took part
    from more_framework.plugin_api.manager import default_registry

    pi = code_fingerprint([default_registry().create("backbone", "pi05")])
    pi["files"]["plugins/pi05/policy.py"] = "a" * 16
    assert record_tables.changed_files({"code": pi, "modules_used": ["plugins/pi05/policy.py"]}) == \
        ["plugins/pi05/policy.py"]


def test_modules_used_names_files_by_package_wherever_they_were_imported_from(monkeypatch, tmp_path):
    """A run in a worktree whose editable install points at another checkout still lists its plugin modules, by
    their place in the layout (plugins/...), not by where the interpreter found them."""
    import more_plugins.push_t.task  # noqa: F401
    from more_framework import records
    from more_framework.zoo import provenance

    monkeypatch.setattr(provenance, "repo_root", lambda: tmp_path)  # this checkout holds neither package
    used = records.modules_used()
    assert "plugins/push_t/task.py" in used and "more_framework/records.py" in used


def test_a_record_is_marked_when_its_spec_now_names_another_base():
    rep = _report()
    rep.update(base={"checkpoint": "push_t/dp-base@0"}, _command="more apply specs/push_t.yaml name=x --record x")
    notes = []
    assert record_tables.code_cell(rep, notes, "MoRE row").endswith("‡")
    assert notes and "loaded the base push_t/dp-base@0; specs/push_t.yaml now names push_t/dp-base@" in notes[0]
    # the base it names now, or an override in the command that named the one it ran: not marked
    from omegaconf import OmegaConf

    now = str(OmegaConf.load(ROOT / "specs" / "push_t.yaml").policy.checkpoint).removeprefix("zoo:")
    rep["base"] = {"checkpoint": now}
    assert record_tables.base_now(rep) is None
    rep.update(base={"checkpoint": "push_t/dp-base@0"},
               _command="more apply specs/push_t.yaml policy.checkpoint=zoo:push_t/dp-base@0")
    assert record_tables.base_now(rep) is None


def test_a_record_is_marked_when_its_command_now_resolves_to_another_spec():
    """§: the row's command, read with the CLI's parser and loaded now, gives another value of a field the run
    had (the spec file or a default changed), or a field added since at another value than its default (the
    behaviour the run had); output names, additive measurements and option values are not compared."""
    from more_framework.spec.loader import load_spec

    spec = load_spec(ROOT / "specs" / "push_t.yaml", ["edit.gamma=0.5"]).model_dump(mode="json")
    rep = _report()
    rep.update(spec=spec, base={"checkpoint": spec["policy"]["checkpoint"].removeprefix("zoo:")},
               _command="more apply specs/push_t.yaml name=other output_dir=elsewhere --record x")
    now = load_spec(ROOT / "specs" / "push_t.yaml").edit.gamma
    assert record_tables.spec_now(rep) == [f"edit.gamma: ran with 0.5, now {now!r}"]
    notes = []
    assert record_tables.code_cell(rep, notes, "row").endswith("§")
    assert notes == [f"§ row: its command now resolves to another spec (edit.gamma: ran with 0.5, now {now!r}); "
                     "a re-run gives that one."]
    # the override on its command line gives what it ran; a field the run did not have is compared with its default
    rep["_command"] = "more apply specs/push_t.yaml edit.gamma=0.5 --record x"
    del rep["spec"]["edit"]["tau"]
    assert record_tables.spec_now(rep) == []  # the spec leaves tau at its default
    rep["_command"] = "more apply specs/push_t.yaml edit.gamma=0.5 edit.tau=0.7 --record x"
    assert record_tables.spec_now(rep) == ["edit.tau: added since the run (its default 0.5 is the run's "
                                           "behaviour), now 0.7"]
    del rep["spec"]["eval"]["robustness"]  # an added measurement alone does not change what the run measured
    rep["_command"] = "more apply specs/push_t.yaml edit.gamma=0.5 --record x"
    assert record_tables.spec_now(rep) == []
    rep["spec"]["eval"]["seeds"] = 7
    assert record_tables.spec_now(rep) == ["eval.seeds: ran with 7, now 50"]
    rep["spec"]["eval"]["seeds"] = 50
    assert record_tables.spec_now(rep) == [] and "§" not in record_tables.code_cell(rep, [], "row")
    # a tune's grid is an option's value, not an override
    rep["_command"] = "more tune specs/push_t.yaml edit.gamma=0.5 --grid edit.gamma=0.005,0.02 --record x"
    assert record_tables.spec_now(rep) == []
    rep["_command"] = "more train specs/train/push_t_dp_base.yaml"  # not an edit spec: not checked
    assert record_tables.spec_now(rep) is None


def test_a_run_on_a_dirty_tree_says_so():
    rep = _report()
    rep["code"]["git_dirty"] = True
    assert "(dirty tree)" in record_tables.code_cell(rep, [], "row")


def test_table_rows_read_records_and_carry_intervals(tmp_path, monkeypatch):
    """A table row built from an apply record: Avg / Max, pooled rates with intervals, per-target intervals."""
    from more_framework.eval.metrics import rollout_summary

    code = _report()["code"]
    targets = []
    for label, k in (("left", 45), ("right", 40)):
        base = rollout_summary([True] * 50, ["left"] * 25 + ["right"] * 25, (label,))
        ed = rollout_summary([True] * 49 + [False], [label] * k + ["x"] * (50 - k), (label,))
        targets.append({"label": label, "base": base, "edited": ed})
    rep = {"targets": targets, "code": code, "timing": {"total_s": 600.0},
           "latency": {"ratio": 1.01, "flops": {"base": 10, "edited": 10},
                       "architecture": {"same_network": True}}}
    write_record(rep, "apply", "demo_run", root=tmp_path)
    monkeypatch.setattr(record_tables, "load_record", lambda name: load_record(name, root=tmp_path))
    monkeypatch.setattr(results_rows, "report", record_tables.report)
    rows = [results_rows.Row("Original policy", "demo_run", "base", "more apply x"),
            results_rows.Row("MoRE", "demo_run", "edited", "more apply x", "98.3 / 100.0 | 98.7 / 100.0"),
            results_rows.Row("missing", "no_such_run", "edited", "more apply y")]
    text = results_rows.table(rows)
    line = next(x for x in text.splitlines() if x.startswith("| MoRE |"))
    assert "| 85.0 / 90.0 |" in line  # SR Avg / Max over targets: 45/50 and 40/50
    assert rate_str(85, 100) in line and "left 90.0 (" in line
    assert "(same network and FLOPs)" in line and "| 10 min |" in line
    assert "| missing | not run |" in text and "--record no_such_run" in text
    # the generated sentences follow the numbers: 85 % vs the original's 50 %, the paper's 98.3 above our interval
    assert "SR 85.0 is higher than the original's 50.0" in text
    assert "the paper's SR Avg 98.3 lies above our pooled interval" in text


def rate_str(k, n):
    return record_tables.rate(k, n)


def test_records_are_never_overwritten_unless_asked(tmp_path):
    write_record({"x": 1}, "apply", "r1", root=tmp_path)
    with pytest.raises(RecordError, match="exists"):
        check_writable("r1", root=tmp_path)
    with pytest.raises(RecordError, match="exists"):
        write_record({"x": 2}, "apply", "r1", root=tmp_path)
    assert load_record("r1", root=tmp_path)["report"]["x"] == 1
    write_record({"x": 3}, "apply", "r1", root=tmp_path, overwrite=True)
    assert load_record("r1", root=tmp_path)["report"]["x"] == 3
    for bad in ("../up", "a/b", ""):
        with pytest.raises(RecordError, match="bad record name"):
            check_writable(bad, root=tmp_path)
    (tmp_path / "broken.json").write_text("{not json")
    with pytest.raises(RecordError, match="not valid JSON"):
        load_record("broken", root=tmp_path)
    assert not list(tmp_path.glob(".*"))  # no temporary files left


def test_committed_records_are_small_and_carry_their_start_commit():
    """Records stay small: no per-step data beyond the edit's held-out checks, one line of compact JSON each. The
    bulk of a 3-seed record is its per-seed edit histories and per-episode offline scores (30-40 KB) and the
    per-file code fingerprint (about 10 KB), which is what lets a table mark a row whose code changed: the cap
    is per record, and the total is bounded for the repository's sake (a table's worth of 3-seed records is
    about 1 MB)."""
    records = sorted((ROOT / "results" / "records").glob("*.json"))
    assert sum(p.stat().st_size for p in records) < 4_000_000
    for p in records:
        assert p.stat().st_size < 200_000, f"{p.name} is {p.stat().st_size} bytes; records carry no bulk data"
        assert p.read_text().count("\n") == 1, f"{p.name} is not written compactly (records.dump_record)"
        rec = load_record(p.stem, root=p.parent)
        code = rec["report"].get("code") or {}
        assert code.get("git_commit") and "git_dirty" in code and code.get("files"), p.name


def test_benchmark_pages_are_rendered_from_their_records():
    import bench_render

    for md, text in bench_render.rendered().items():
        assert md.read_text() == text, f"{md} differs from its record; run python scripts/results_table.py"


def test_readme_block_is_conditional_on_the_architecture_comparison(monkeypatch):
    rep = {"targets": [{"label": "handle_first",
                        "base": pooled_rates(24, 50, 50), "edited": pooled_rates(48, 49, 50)}],
           "code": _report()["code"], "timing": {"total_s": 300}, "environment": {"cpus": 2},
           "latency": {"architecture": {"same_network": False}}}
    monkeypatch.setattr(readme_zoo, "report", lambda name: copy.deepcopy(rep))
    text = readme_zoo.readme_block()
    assert "differs from the base" in text and "same FLOPs" not in text
    rep["latency"]["architecture"]["same_network"] = True
    assert "the same FLOPs per action chunk" in readme_zoo.readme_block()


def test_only_changed_code_makes_a_record_dirty():
    code = {"git_dirty": True, "git_dirty_files": ["enchmarks/results/knife_handover.json", "docs/results.md"]}
    assert record_tables.dirty_code_files(code) == []
    code["git_dirty_files"].append("more_framework/engine.py")
    assert record_tables.dirty_code_files(code) == ["more_framework/engine.py"]
    assert record_tables.dirty_code_files({"git_dirty": False}) == []


def test_the_settings_note_says_which_overrides_were_set_by_hand(monkeypatch):
    """A row is `more tune`'s choice only when it takes every setting for which that tune is the latest recorded before
    the row started, on its base, and nothing else of the method's was overridden on its command line;
    where-it-runs and how-much-it-evaluates overrides do not count."""
    from doc_tables import tune_notes

    cmd = ("more apply specs/push_t.yaml name=x edit.lr=3e-5 'eval.training_seeds=[0,1,2]' eval.robustness.seeds=200 "
           "publish.enabled=false runtime.threads=1 runtime.trainable=film --record x")
    assert tune_notes.setting_overrides(cmd) == ["edit.lr=3e-5", "runtime.trainable=film"]
    tune = {"task": "t", "backbone": "b", "base": "zoo:b@1", "chosen": {"settings": {"edit.gamma": 0.02}},
            "_recorded": "2026-12-01T10:00:00+0000"}
    rows = {"tune_x": tune}

    def rep(overrides, gamma, when="2026-12-02T10:00:00+0000"):
        return {"task": "t", "backbone": "b", "base": {"checkpoint": "zoo:b@1"}, "spec": {"edit": {"gamma": gamma}},
                "_command": "more apply s.yaml name=r " + " ".join(overrides) + " publish.enabled=false",
                "_recorded": when}

    rows.update(plain=rep([], 0.02), lr=rep(["edit.lr=3e-5"], 0.02), paper=rep(["edit.gamma=0.005"], 0.005),
                early=rep([], 0.02, "2026-11-30T10:00:00+0000"))
    monkeypatch.setattr(tune_notes, "TUNE_RECORDS", ["tune_x"])
    monkeypatch.setattr(tune_notes, "report", rows.get)

    class Row:
        def __init__(self, name):
            self.name, self.src, self.kind = name, name, "edited"

    rows["mid"] = {**rep([], 0.02, "2026-12-01T11:00:00+0000"), "started": "2026-12-01T09:00:00+0000"}
    names = [Row("plain"), Row("lr"), Row("paper"), Row("early"), Row("mid")]
    note = "\n".join(tune_notes.settings_note(names))
    assert "by `more tune`: plain (`tune_x`)." in note
    # a row that started before the tune was recorded was not chosen by it, even where its settings agree
    assert ("set by hand: lr (by hand: edit.lr=3e-5; the rest `tune_x`'s choice); paper (by hand: edit.gamma=0.005 "
            "against `tune_x`'s 0.02); early; mid.") in note
    # a later tune over another setting speaks for it: a row that leaves it at its default did not take its choice
    rows["tune_y"] = {**tune, "chosen": {"settings": {"edit.ema": 0.999}}, "_recorded": "2026-12-01T12:00:00+0000"}
    monkeypatch.setattr(tune_notes, "TUNE_RECORDS", ["tune_x", "tune_y"])
    note = "\n".join(tune_notes.settings_note(names))
    assert "plain (by hand: edit.ema=None against `tune_y`'s 0.999; the rest `tune_x`'s choice)" in note
    # and a later tune over the same setting replaces the earlier's choice
    rows["tune_y"]["chosen"]["settings"] = {"edit.gamma": 0.005}
    note = "\n".join(tune_notes.settings_note(names))
    assert "by `more tune`: paper (`tune_y`)." in note
    assert "plain (by hand: edit.gamma=0.02 against `tune_y`'s 0.005)" in note


def test_every_rate_of_the_markdown_report_carries_its_interval():
    """Per-seed SR in the results table and the failure report's rates: with their 95 % Wilson intervals."""
    from more_framework.report.markdown import _ci, _seed_sr
    from more_framework.report.model import Rates

    seed = Rates(n=50, completed=50, completed_in_target=46, sr=92.0, tcr=100.0)
    lo, hi = wilson_interval(46, 50)
    assert _seed_sr(seed) == f"92 [{lo:.0f}-{hi:.0f}]"
    assert _seed_sr(Rates(n=50, sr=92.0, tcr=100.0)) == "92"  # no counts kept (an old report): the point alone
    with_ci = Rates(n=50, completed=50, completed_in_target=46, sr=92.0, tcr=100.0, sr_ci95=[lo, hi])
    assert _ci(with_ci, "sr") == f"92.0 [{lo:.1f}, {hi:.1f}]"


def test_numbers_quoted_in_prose_are_rewritten_from_their_records(monkeypatch):
    """A number marked in a sentence (doc_tables.inline) is whatever its record gives, however it was typed; a
    marker that names a missing record, an unknown role or an unknown metric is an error, not a silent blank."""
    from doc_tables import inline

    rep = {"targets": [{"label": "left", "base": pooled_rates(20, 45, 50), "edited": pooled_rates(48, 49, 50),
                        "base_robust": pooled_rates(10, 40, 50), "edited_robust": pooled_rates(35, 36, 50)},
                       {"label": "right", "base": pooled_rates(25, 45, 50), "edited": pooled_rates(46, 47, 50),
                        "base_robust": pooled_rates(12, 40, 50), "edited_robust": pooled_rates(37, 38, 50)}],
           "code": _report()["code"], "timing": {"total_s": 300}}
    monkeypatch.setattr(results_rows, "report", lambda name: copy.deepcopy(rep) if name == "rec" else None)
    monkeypatch.setattr(inline, "report", lambda name: copy.deepcopy(rep) if name == "rec" else None)
    text = ("SR <!-- n rec edited sr -->12.0<!-- /n --> (<!-- n rec edited sr_ci -->x<!-- /n -->), wider TCR "
            "<!-- n rec edited wide_tcr -->1<!-- /n --> against <!-- n rec base wide_tcr -->2<!-- /n --> "
            "(<!-- n rec edited wide_tcr_vs_base -->0<!-- /n -->), <!-- n rec base completed -->0<!-- /n --> of "
            "<!-- n rec base n -->0<!-- /n -->.")
    out = inline.fill(text)
    lo, hi = wilson_interval(94, 100)
    assert out == ("SR <!-- n rec edited sr -->94.0<!-- /n --> (<!-- n rec edited sr_ci -->94.0 "
                   f"({lo:.1f}-{hi:.1f})<!-- /n -->), wider TCR <!-- n rec edited wide_tcr -->74.0<!-- /n --> "
                   "against <!-- n rec base wide_tcr -->80.0<!-- /n --> (<!-- n rec edited wide_tcr_vs_base -->-6.0"
                   "<!-- /n -->), <!-- n rec base completed -->45<!-- /n --> of <!-- n rec base n -->50<!-- /n -->.")
    assert inline.fill(out) == out
    for bad, msg in (("<!-- n gone edited sr -->1<!-- /n -->", "missing"),
                     ("<!-- n rec teacher sr -->1<!-- /n -->", "role"),
                     ("<!-- n rec edited speed -->1<!-- /n -->", "unknown metric"),
                     ("<!-- n rec edited completed -->1<!-- /n -->", "differs between targets")):
        with pytest.raises(inline.InlineError, match=msg):
            inline.fill(bad)
