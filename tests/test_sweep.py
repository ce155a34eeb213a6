"""`more sweep`: sweep files (cells, grids over spec fields, record-name templates) are validated and checked before
any work; a tiny Push-T sweep on a local Ray cluster of 2 workers (loopback) writes each cell's record as its
serial command would, with the same numbers; a failing cell is reported without losing the others; the sweeps of
the results scripts expand to the records the results tables read, with the specs of the tables' commands."""

import json
import shlex
import sys
from pathlib import Path

import pytest
import torch
import yaml
from conftest import TINY_DP

from more_framework.records import load_record, write_record
from more_framework.spec.loader import SpecError, load_yaml_model
from more_framework.sweep.plan import check_cells, expand, format_value, load_cell_spec, load_sweep, same_command
from more_framework.sweep.schema import SweepFile

ROOT = Path(__file__).resolve().parent.parent
TINY_EDIT = ["policy.checkpoint=zoo:push_t/dp-base@1", "targets=[[left]]", "data.per_mode={left: 5, right: 5}",
             "eval.seeds=2", "eval.latency_repeats=1", "eval.record_rerun=false", "task.options.max_episode_steps=16",
             "publish.enabled=false", "classifier.max_epochs=2", "classifier.feature_draws=1", "edit.steps=4",
             "edit.val_every=2"]


def _cli(*args):
    from typer.testing import CliRunner

    from more_framework.cli import app

    r = CliRunner().invoke(app, [str(a) for a in args], env={"MORE_PROGRESS": "0", "COLUMNS": "250"})
    if r.exception is not None and not isinstance(r.exception, SystemExit):
        raise r.exception
    return r.exit_code, r.stdout + r.stderr


def _sweep_file(path: Path, cells: list[dict]) -> Path:
    path.write_text(yaml.safe_dump({"cells": cells}, sort_keys=False))
    return path


# ------------------------------------------------------------------------------------------- sweep files, no Ray
def test_a_grid_expands_into_named_cells_with_their_serial_commands():
    sweep = SweepFile.model_validate({"cells": [
        {"kind": "apply", "spec": "specs/push_t.yaml", "record": "pt_tau{edit.tau}_s{eval.training_seeds}",
         "overrides": ["publish.enabled=false"], "grid": {"edit.tau": [0.2, 1.0], "eval.training_seeds": [[0], [1, 2]]}},
        {"kind": "train", "spec": "specs/train/push_t_dp_base.yaml", "record": "f_{keep_modes}",
         "grid": {"keep_modes": [["left"], ["right"]]}, "overrides": ["targets=[[{keep_modes}]]"]},
        {"kind": "compare", "spec": "specs/push_t.yaml", "record": "c", "overrides": ["name=other"],
         "methods": ["cpl", "dynaguide"], "options": ["cpl.alpha=1"]},
    ]})
    cells = expand(sweep)
    assert [c.name for c in cells] == ["pt_tau0.2_s0", "pt_tau0.2_s1-2", "pt_tau1.0_s0", "pt_tau1.0_s1-2",
                                       "f_left", "f_right", "c"]
    assert cells[1].overrides == ["name=pt_tau0.2_s1-2", "publish.enabled=false", "edit.tau=0.2",
                                  "eval.training_seeds=[1,2]"]
    assert cells[5].command == ("more train specs/train/push_t_dp_base.yaml name=f_right 'targets=[[right]]' "
                                "'keep_modes=[right]' --record f_right")
    # a cell that names itself keeps its name; compare's methods and options are its serial command's
    assert cells[6].command == ("more compare specs/push_t.yaml name=other --methods cpl,dynaguide -o cpl.alpha=1 "
                                "--record c")
    assert [format_value(v) for v in (True, None, [[0, 1]], {"size": 2}, 0.005)] == \
        ["true", "null", "[[0,1]]", "{size: 2}", "0.005"]
    # the grid's overrides reach the spec as the command line's would
    assert load_cell_spec(cells[1]).eval.training_seeds == [1, 2] and load_cell_spec(cells[1]).edit.tau == 0.2


def test_a_tune_cell_is_the_serial_more_tune_and_matches_its_record():
    """A tune cell's command is `more tune` with its --grid / --score / --seed (no name: a tune writes only its
    record); the committed tune record made by that command counts as this cell's."""
    from more_framework.records import load_record

    (cell,) = expand(SweepFile.model_validate({"cells": [
        {"kind": "tune", "spec": "specs/push_wall.yaml", "record": "tune_push_wall_gamma_initial",
         "candidates": ["edit.gamma=0.002,0.005,0.01,0.02"], "score": "initial", "overrides": ["runtime.threads=1"]},
    ]}))
    assert cell.command == ("more tune specs/push_wall.yaml runtime.threads=1 --grid edit.gamma=0.002,0.005,0.01,0.02 "
                            "--score initial --record tune_push_wall_gamma_initial")
    assert same_command(load_record("tune_push_wall_gamma_initial")["command"], cell.command)
    assert check_cells([cell]) == [] and cell.done  # its record exists: skipped
    with pytest.raises(ValueError, match="candidates: a tune cell needs"):
        SweepFile.model_validate({"cells": [{"kind": "tune", "spec": "s.yaml", "record": "r"}]})
    with pytest.raises(ValueError, match="score: only for kind tune"):
        SweepFile.model_validate({"cells": [{"kind": "apply", "spec": "s.yaml", "record": "r", "score": "initial"}]})
    bad = expand(SweepFile.model_validate({"cells": [
        {"kind": "tune", "spec": "specs/push_t.yaml", "record": "t", "candidates": ["classifier.lr=1e-3"]}]}))
    assert any("only fields of the edit section" in p for p in check_cells(bad))
    # the merged table's line for a tune: its choice and how many candidates it scored
    from more_framework.sweep.ray_runner import Outcome
    from more_framework.sweep.table import rows

    rep = load_record("tune_push_wall_gamma_initial")["report"]
    (line,) = rows(Outcome(cell, "skipped", report=rep, wall_s=60.0))
    assert line[0] == "tune_push_wall_gamma_initial" and line[2] == "tune: edit.gamma=0.01"
    assert line[7] == "4 candidates" and line[8] == "skipped"


@pytest.mark.parametrize("cell, expected", [
    ({"kind": "aply"}, "cells.0.kind: Input should be 'apply', 'compare', 'train', 'tune' or 'zoo_evaluate' "
                       "(got 'aply')"),
    ({"recrd": "x"}, "cells.0.recrd: unknown key; allowed keys here: candidates, grid, kind, methods, options, "
                     "overrides, publish, record, ref, score, seeds, spec, split"),
    ({"ref": "push_t/dp-base@2"}, "ref: only for kind zoo_evaluate (this cell is apply)"),
    ({"kind": "zoo_evaluate", "ref": "push_t/dp-base@2"}, "spec: not for kind zoo_evaluate"),
    ({"kind": "zoo_evaluate", "spec": None}, "ref: a zoo_evaluate cell needs the entry"),
    ({"spec": None}, "spec: a apply cell needs its spec"),
    ({"methods": ["cpl"]}, "methods: only for kind compare (this cell is apply)"),
    ({"overrides": ["edit.gamma"]}, "cells.0.overrides: 'edit.gamma' is not of the form key.path=value"),
    ({"grid": {"edit.tau": [0.2, 0.7]}}, "a grid cell's record name needs a {AXIS} placeholder"),
    ({"record": "r_{edit.gamma}"}, "{edit.gamma} is not a grid axis (axes: none)"),
    ({"grid": {"edit tau": [1]}}, "grid axis 'edit tau' is not a spec field path"),
])
def test_a_bad_sweep_file_names_the_field_the_value_and_what_is_allowed(tmp_path, cell, expected):
    base = {"kind": "apply", "spec": "specs/push_t.yaml", "record": "r"}
    with pytest.raises(SpecError) as e:
        load_yaml_model(_sweep_file(tmp_path / "s.yaml", [{**base, **cell}]), SweepFile)
    assert expected in str(e.value)


def test_every_cell_is_checked_before_any_work(tmp_path, monkeypatch):
    """Like the serial commands: a record of the name made by another command is refused, names are unique, no two
    cells write one output directory, every spec loads with its overrides; nothing is started."""
    monkeypatch.chdir(tmp_path)
    rec = tmp_path / "rec"
    write_record({"x": 1}, "apply", "taken", root=rec, command="more apply specs/push_t.yaml name=taken edit.tau=0.1")
    f = _sweep_file(tmp_path / "s.yaml", [
        {"kind": "apply", "spec": "specs/push_t.yaml", "record": "taken"},
        {"kind": "apply", "spec": "specs/push_t.yaml", "record": "a", "overrides": ["name=same"]},
        {"kind": "apply", "spec": "specs/push_t.yaml", "record": "b", "overrides": ["name=same"]},
        {"kind": "apply", "spec": "specs/push_t.yaml", "record": "bad", "overrides": ["edit.gamma=-1"]},
        {"kind": "apply", "spec": "specs/push_t.yaml", "record": "a"},
    ])
    code, out = _cli("sweep", f, "--records", rec)
    assert code == 2 and "4 cell(s) cannot run; nothing was started" in out, out
    assert "taken: record 'taken' exists" in out and "made by another command" in out
    assert "b: writes " in out and "as cell a does" in out
    assert "bad: invalid spec" in out and "edit.gamma" in out
    assert "a: the record name is used by two cells" in out
    assert not (tmp_path / "runs").exists() and sorted(p.name for p in rec.iterdir()) == ["taken.json"]
    # the record the cell's own command made means the cell is done: skipped, nothing to run
    (rec / "taken.json").unlink()
    write_record({"x": 1}, "apply", "taken", root=rec, command="more apply specs/push_t.yaml name=taken --record taken")
    code, out = _cli("sweep", f, "--records", rec, "--only", "taken", "--dry-run")
    assert code == 0 and "taken (record exists: skipped): more apply specs/push_t.yaml name=taken --record taken" in out
    # as is one run as `python -m more_framework.cli` (older records name the module's path), with --overwrite-record
    (rec / "taken.json").unlink()
    write_record({"x": 1}, "apply", "taken", root=rec, command="/work/rt/abc/more_framework/cli.py apply "
                 "specs/push_t.yaml name=taken --record taken --overwrite-record")
    code, out = _cli("sweep", f, "--records", rec, "--only", "taken", "--dry-run")
    assert code == 0 and "taken (record exists: skipped)" in out, out
    assert _cli("sweep", f, "--only", "nope")[1].count("no such cell") == 1
    code, out = _cli("sweep", f, "--workers", "1", "--cpus-per-cell", "2")
    assert code != 0 and "--cpus-per-cell 2 is more than the local Ray instance's 1 CPUs" in out


def _table_rows():
    sys.path.insert(0, str(ROOT / "scripts"))
    from doc_tables import results_rows as rt

    return [*rt.PUSH_T_ROWS, *rt.ABLATION_ROWS, *rt.TAU_ROWS, *rt.GAMMA_ROWS, *rt.WALL_ROWS, *rt.PILLARS_ROWS,
            *rt.PILLARS_MULTI, *rt.KNIFE_ROWS, *rt.WIDE200_ROWS]


def _serial_args(cmd: str) -> tuple[str, str, list[str], list[str], list[str]]:
    """kind, spec, overrides, methods, -o options of a `more apply|compare|train` command."""
    words = shlex.split(cmd)
    kind, spec, rest = words[1], words[2], words[3:]
    overrides, methods, options = [], [], []
    it = iter(rest)
    for w in it:
        if w == "--methods":
            methods = next(it).split(",")
        elif w in ("-o", "--option"):
            options.append(next(it))
        elif w == "--record":
            next(it)
        elif "=" in w:
            overrides.append(w)
    return kind, spec, overrides, methods, options


def test_the_sweeps_of_the_results_scripts_run_the_commands_of_the_results_tables(tmp_path, monkeypatch):
    """Every sweep file validates and passes the checks (from an empty folder: no records, no runs); together they
    make every record the results tables of docs/results.md read, each with the spec, methods and options of the
    command the table gives for it."""
    monkeypatch.chdir(tmp_path)
    files = sorted(f for f in (ROOT / "sweeps").glob("*.yaml") if f.stem != "small")
    cells = {}
    for f in files:
        expanded = load_sweep(f)
        assert check_cells(expanded, records=tmp_path / "rec") == [], f
        cells.update({c.name: c for c in expanded})
        assert f"sweeps/{f.name}" in (ROOT / "scripts" / f"results_{f.stem}.sh").read_text()
    rows = _table_rows()
    from doc_tables.tune_notes import TUNE_RECORDS

    wanted = {n for r in rows for n in ([r.src] if isinstance(r.src, str) else r.src)} | set(TUNE_RECORDS)
    assert set(cells) == wanted
    for r in rows:
        if not isinstance(r.src, str):
            continue
        c = cells[r.src]
        kind, spec, overrides, methods, options = _serial_args(r.cmd)
        assert (c.kind, c.spec, c.methods or [], c.options) == (kind, spec, methods, options), r.src
        assert load_cell_spec(c) == load_yaml_model(ROOT / spec, type(load_cell_spec(c)), overrides), r.src


def test_the_small_sweep_evaluates_every_shipped_entry_and_its_records_are_its_cells(monkeypatch, tmp_path):
    """sweeps/small.yaml (scripts/results_small.sh) holds the README's edit and one `more zoo evaluate` cell per
    evaluation the zoo table shows; against the committed records every cell is done (its record was made by the
    cell's serial command), and from an empty records folder every zoo cell is refused before any work, because
    its entry already holds that evaluation and one is never replaced."""
    from more_framework.zoo.store import default_store

    monkeypatch.chdir(ROOT)
    cells = load_sweep(ROOT / "sweeps" / "small.yaml")
    assert "sweeps/small.yaml" in (ROOT / "scripts" / "results_small.sh").read_text()
    store = default_store()
    shown = {(e.ref, x["id"]) for e in store.list() for x in store.evaluations(e)}
    evals = {(store.resolve(c.ref).ref, f"{c.split or 'eval'}-n50-from100000-sample0") for c in cells
             if c.kind == "zoo_evaluate"}
    assert evals == shown
    assert check_cells(cells, records=ROOT / "results" / "records") == []
    assert all(c.done for c in cells)
    zoo_cells = [c for c in load_sweep(ROOT / "sweeps" / "small.yaml") if c.kind == "zoo_evaluate"]
    problems = check_cells(zoo_cells, records=tmp_path / "rec")
    assert len(problems) == len(zoo_cells) and all("never replaced" in p for p in problems)
    c = zoo_cells[-1]
    assert c.command == f"more zoo evaluate {c.ref} --split eval_wide --record {c.name}"
    # a record made with another checkout's --zoo matches when it evaluated the same entry (its digest)
    recorded = f"more zoo evaluate {c.ref} --zoo /elsewhere/zoo --split eval_wide --record {c.name}"
    assert same_command(recorded, c.command, ignore_zoo=True) and not same_command(recorded, c.command)
    from more_framework.sweep.plan import _same_entry

    rec = load_record(c.name, root=ROOT / "results" / "records")
    assert _same_entry(c, rec)
    assert not _same_entry(c, {"report": {**rec["report"], "entry_digest": "0" * 64}})


def test_a_zoo_evaluate_cell_runs_the_serial_evaluation(tmp_path, monkeypatch):
    """A zoo_evaluate cell runs `more zoo evaluate`'s own code: the evaluation is added beside the entry, and the
    report equals the one of evaluate_entry on a copy of the same entry, with the modules the cell used."""
    import shutil

    from more_framework.eval.zoo_evaluate import evaluate_entry
    from more_framework.sweep.cell import run_cell_here
    from more_framework.zoo.store import ZooStore

    for name in ("a", "b"):
        shutil.copytree(ROOT / "zoo" / "push_t" / "dp-base" / "v2", tmp_path / name / "push_t" / "dp-base" / "v2",
                        ignore=shutil.ignore_patterns("evaluations"))
    monkeypatch.setenv("MORE_ZOO", str(tmp_path / "a"))
    [cell] = expand(SweepFile.model_validate({"cells": [{"kind": "zoo_evaluate", "ref": "push_t/dp-base@2",
                                                          "record": "z"}]}))
    assert check_cells([cell], records=tmp_path / "rec") == []
    import more_framework.eval.zoo_evaluate as ze

    monkeypatch.setattr(ze, "evaluate_entry", lambda store, ref, **kw: evaluate_entry(store, ref, seeds=2, **kw))
    rep = run_cell_here(cell)
    again = evaluate_entry(ZooStore(tmp_path / "b"), "push_t/dp-base@2", seeds=2)
    assert rep["targets"] == again["targets"] and rep["n"] == 2 and "modules_used" in rep
    assert [e["id"] for e in ZooStore(tmp_path / "a").evaluations(ZooStore(tmp_path / "a").resolve("push_t/dp-base@2"))] \
        == ["eval-n2-from100000-sample0"]


# --------------------------------------------------------------------------------------- a tiny sweep on Ray
@pytest.fixture(scope="module")
def ray_cluster():
    ray = pytest.importorskip("ray")
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, _node_ip_address="127.0.0.1")
    yield ray
    ray.shutdown()


def _numbers(report: dict) -> list:
    """What a run computed: per target the base and edited counts, per training seed the counts, the selected
    edit step and the held-out losses (everything but times)."""
    out = []
    for t in report["targets"]:
        seeds = [{k: s[k] for k in ("training_seed", "n", "completed", "completed_in_target", "modes")}
                 | {k: s["edit"][k] for k in ("best_step", "best_val_loss", "steps_run")}
                 | {"val_losses": [h["val_loss"] for h in s["edit"]["history"]]} for s in t["edited"]["per_seed"]]
        out.append((t["label"], t["base"], {k: v for k, v in t["edited"].items() if k != "per_seed"}, seeds))
    return out


def test_a_tiny_sweep_on_two_workers_records_the_serial_numbers_and_reports_a_failed_cell(ray_cluster, tiny_push_t_ws,
                                                                                            tmp_path):
    ws = tiny_push_t_ws
    common = [f"zoo={ws / 'zoo'}", f"data.dataset={ws / 'demos'}", *TINY_EDIT, f"output_dir={tmp_path / 'runs'}/{{name}}"]
    f = _sweep_file(tmp_path / "tiny.yaml", [
        {"kind": "apply", "spec": str(ROOT / "specs/push_t.yaml"), "record": "tiny_g{edit.gamma}",
         "grid": {"edit.gamma": [1.0, 0.5]}, "overrides": common},
        # discovered only when the cell runs: the tiny zoo has no version 9
        {"kind": "apply", "spec": str(ROOT / "specs/push_t.yaml"), "record": "tiny_missing",
         "overrides": [*common, "policy.checkpoint=zoo:push_t/dp-base@9"]},
        {"kind": "tune", "spec": str(ROOT / "specs/push_t.yaml"), "record": "tiny_tune",
         "candidates": ["edit.gamma=0,0.5"], "overrides": [*common[:2], *TINY_EDIT, "targets=[[left]]"]},
        {"kind": "train", "spec": str(ROOT / "specs/train/push_t_dp_base.yaml"), "record": "tiny_train",
         "overrides": [f"zoo={ws / 'zoo'}", f"dataset={ws / 'demos'}", f"backbone.config={TINY_DP}",
                       "training.steps=10", "training.warmup_steps=2", "eval.seeds=1", "task.options.max_episode_steps=8",
                       "publish.enabled=false", f"state_dir={tmp_path / 'train'}/state", f"output_dir={tmp_path / 'train'}"]},
    ])
    rec, logs = tmp_path / "rec", tmp_path / "logs"
    code, out = _cli("sweep", f, "--records", rec, "--logs", logs, "--retries", "1")
    assert code == 1, out
    assert "tiny_missing: failed after 1 attempt(s): SpecError" in out and "has no version 9" in out, out
    assert sorted(p.name for p in rec.iterdir()) == ["tiny_g0.5.json", "tiny_g1.0.json", "tiny_train.json",
                                                      "tiny_tune.json"]
    tuned = json.loads((rec / "tiny_tune.json").read_text())
    assert tuned["kind"] == "tune" and len(tuned["report"]["candidates"]) == 2 and "tiny_tune" in out
    tcell = next(c for c in load_sweep(f) if c.name == "tiny_tune")
    assert tuned["command"] == tcell.command
    code, serial_out = _cli(*shlex.split(tcell.command)[1:-2])  # the serial command: the same choice and scores
    assert code == 0, serial_out
    assert f"CHOSEN={' '.join(tuned['report']['chosen']['overrides'])}" in serial_out
    assert json.loads((rec / "tiny_train.json").read_text())["report"]["training"]["steps"] == 10
    assert "tiny_g1.0" in out and "ok" in out and (logs / "tiny_g1.0.log").read_text()

    cell = next(c for c in load_sweep(f) if c.name == "tiny_g1.0")
    recorded = json.loads((rec / "tiny_g1.0.json").read_text())
    assert recorded["command"] == cell.command and recorded["kind"] == "apply"
    assert "more_framework/engine.py" in recorded["report"]["modules_used"]
    # the cell's serial command (one torch thread, as the cell had), into another output directory
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        words = shlex.split(cell.command)
        code, out = _cli(*words[1:-2], f"output_dir={tmp_path / 'serial'}")
    finally:
        torch.set_num_threads(threads)
    assert code == 0, out
    serial = json.loads((tmp_path / "serial" / "report.json").read_text())
    assert _numbers(serial) == _numbers(recorded["report"])
    assert serial["summary"] == recorded["report"]["summary"]

    # run again: the finished cells are skipped (their records are there), nothing else is started
    code, out = _cli("sweep", f, "--records", rec, "--only", "tiny_g1.0", "--only", "tiny_g0.5")
    assert code == 0 and out.count("skipped, its record exists") == 2, out


def test_without_ray_a_sweep_says_how_to_install_it(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray fails
    f = _sweep_file(tmp_path / "s.yaml", [{"kind": "apply", "spec": "specs/push_t.yaml", "record": "r"}])
    code, out = _cli("sweep", f, "--records", tmp_path / "rec")
    assert code == 2 and "pip install 'more-framework[ray]'" in out, out
    assert _cli("sweep", f, "--records", tmp_path / "rec", "--dry-run")[0] == 0  # a dry run needs no Ray


class _InlineRay:
    """Just enough of Ray to run the driver's loop in this process: each task runs when it is submitted."""

    def __init__(self):
        self.submitted = []

    def remote(self, **options):
        ray = self

        class Task:
            def __init__(self, fn):
                self.fn = fn

            def remote(self, *args):
                ref = object()
                ray.submitted.append((args[0].name, args[1], args[0].rerun))
                ray.results[ref] = self.fn(*args)
                return ref

        self.options, self.results = options, {}
        return Task

    def wait(self, refs, num_returns=1):
        return refs[:num_returns], refs[num_returns:]

    def get(self, ref):
        r = self.results.pop(ref)
        if isinstance(r, BaseException):  # as ray.get raises when the worker died
            raise r
        return r


def test_a_failing_cell_is_run_again_then_reported_and_the_others_keep_their_records(tmp_path, monkeypatch):
    from more_framework.sweep import ray_runner
    from more_framework.sweep.cell import CellResult
    from more_framework.sweep.plan import Cell
    from more_framework.sweep.table import failures, merged_table

    class WorkerDied(Exception):
        pass

    def fake_run_cell(cell, attempt, cwd, threads, log):
        if cell.name == "killed" and attempt == 0:
            return WorkerDied("the worker running it died (ping timeout)")
        if cell.name == "flaky" and attempt == 0 or cell.name == "broken":
            return CellResult(cell.name, None, "RuntimeError: worker ran out of luck", 1.0, attempt, log)
        if cell.name == "user_error":
            return CellResult(cell.name, None, "SpecError: bad", 1.0, attempt, log, retryable=False)
        return CellResult(cell.name, {"targets": []}, None, 1.0, attempt, log)

    monkeypatch.setattr(ray_runner, "run_cell", fake_run_cell)
    names = ("flaky", "broken", "user_error", "fine", "killed")
    cells = [Cell(n, "apply", "specs/push_t.yaml", [f"name={n}"]) for n in names]
    fake = _InlineRay()
    out = ray_runner._run(fake, cells, 2, 1, tmp_path / "rec", False, None, lambda m: None)
    # Ray never re-executes a task with the attempt's arguments: a dead worker is retried here, as a re-run
    assert fake.options == {"num_cpus": 2, "max_calls": 1, "max_retries": 0}
    # one more attempt for a failure that may pass, with overwrite=true (its failed report moved aside); none for
    # the error of a check, which would fail again
    assert fake.submitted == [("flaky", 0, False), ("broken", 0, False), ("user_error", 0, False), ("fine", 0, False),
                              ("killed", 0, False), ("flaky", 1, True), ("broken", 1, True), ("killed", 1, True)]
    assert {n: o.status for n, o in out.items()} == {"flaky": "ok", "broken": "failed", "user_error": "failed",
                                                     "fine": "ok", "killed": "ok"}
    assert sorted(p.name for p in (tmp_path / "rec").iterdir()) == ["fine.json", "flaky.json", "killed.json"]
    assert json.loads((tmp_path / "rec" / "flaky.json").read_text())["command"] == cells[0].command
    outcomes = [out[c.name] for c in cells]
    assert failures(outcomes) == ["broken: failed after 2 attempt(s): RuntimeError: worker ran out of luck",
                                  "user_error: failed after 1 attempt(s): SpecError: bad"]
    assert merged_table(outcomes).row_count == 5


def test_cells_that_generate_the_same_missing_dataset_do_not_run_at_once(tmp_path):
    from more_framework.sweep.plan import Cell
    from more_framework.sweep.ray_runner import _waits

    a, b, c = (Cell(n, "apply", "specs/knife_handover.yaml", []) for n in "abc")
    a.generates = b.generates = tmp_path / "demos"
    assert _waits(b, {object(): (a, 0)}) and not _waits(c, {object(): (a, 0)}) and not _waits(b, {})
    (tmp_path / "demos").mkdir()
    assert not _waits(b, {object(): (a, 0)})
