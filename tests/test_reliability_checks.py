"""Nothing of a user's is ever silently wrong, and runs fail before their expensive steps.

Each test injects faults a hostile tester found and checks that they are refused (before any work, with a
one-screen error naming the field) or reported; the shipped zoo is only read (copies and exports live in tmp).
Faults injected, by test (27 in all, over 19 test cases):

- ``test_corrupted_fetched_checkpoint_is_refused``: 2 (flipped bytes in an exported model.safetensors, refused by
  ``more apply`` before any output exists; an extra file in the export, refused by resolve)
- ``test_checkpoint_directory_without_manifest_warns_and_records_its_digest``: 1 (a directory without manifest)
- ``test_zoo_list_reports_every_forged_entry_without_crashing``: 5 (a forged ``kind`` in provenance, an extra
  subdirectory, a MANIFEST without ``files``, an unparsable provenance.json, a child whose parent was replaced)
- ``test_verify_checks_subdirectories``: 1 (a file hidden in a subdirectory of an entry)
- ``test_shadowing_is_refused``: 2 (``publish.name`` of the base entry, refused at resolve; a direct
  ``ZooStore.publish`` of another kind, refused by the store)
- ``test_hostile_spec_fails_at_validate_time``: 10 (an interpolation bomb, a 1.1 MB YAML, ``${oc.env:HOME}``,
  ``${oc.decode:...}``, ``targets=[[]]``, ``output_dir=runs/{nokey}``, ``max_episode_steps=-5``, a publish zoo
  under a regular file, an output_dir holding an earlier run's report, an output_dir under a regular file)
- ``test_cli_validate_refuses_the_environment_resolver_in_one_line``: 1 (``${oc.env:HOME}`` through the CLI)
- ``test_concurrent_run_on_a_locked_output_dir_fails_at_once``: 1 (a second run on a locked output_dir)
- ``test_late_failure_writes_the_report_of_the_work_done``: 2 (a method that raises on the second target; an
  earlier run's report in the output_dir, which must not stay beside the new spec)
- ``test_fetch_into_a_file_or_a_symlink_is_one_line``: 2 (DEST a regular file, DEST a symlink)
"""

import fcntl
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import pytest

from more_framework import engine
from more_framework.plugin_api.interfaces import MethodOutput
from more_framework.resolve import LOCK_FILE, check_outputs, resolve_spec
from more_framework.spec.loader import SpecError, load_spec
from more_framework.zoo.store import (
    MANIFEST,
    ZooError,
    ZooIntegrityError,
    ZooStore,
    directory_digest,
    manifest_text,
    sha256_file,
)

#: faults injected per test, by category (docs/reliability.md is generated from these tables)
FAULTS = {
    'test_corrupted_fetched_checkpoint_is_refused': {'corrupt or forged inputs': 2},
    'test_checkpoint_directory_without_manifest_warns_and_records_its_digest': {'corrupt or forged inputs': 1},
    'test_zoo_list_reports_every_forged_entry_without_crashing': {'corrupt or forged inputs': 5},
    'test_verify_checks_subdirectories': {'corrupt or forged inputs': 1},
    'test_shadowing_is_refused': {'hostile specs': 2},
    'test_hostile_spec_fails_at_validate_time': {'hostile specs': 10},
    'test_cli_validate_refuses_the_environment_resolver_in_one_line': {'hostile specs': 1},
    'test_concurrent_run_on_a_locked_output_dir_fails_at_once': {'concurrent writers': 1},
    'test_late_failure_writes_the_report_of_the_work_done': {'simulated crashes': 2},
    'test_fetch_into_a_file_or_a_symlink_is_one_line': {'existing outputs written over': 2},
    'test_an_interrupted_removal_leaves_the_entry_whole_or_gone': {'simulated crashes': 2},
}

ROOT = Path(__file__).resolve().parent.parent
SPEC = ROOT / "specs/push_t.yaml"
BASE = "push_t/dp-base@2"


def _cli(*args: str) -> tuple[int, str]:
    """``more ARGS`` in this process (typer's runner): exit code and everything printed."""
    from typer.testing import CliRunner

    from more_framework.cli import app

    r = CliRunner().invoke(app, list(args), env={"MORE_PROGRESS": "0", "COLUMNS": "250"})
    if r.exception is not None and not isinstance(r.exception, SystemExit):
        raise r.exception  # a traceback: the failure these tests look for
    return r.exit_code, r.stdout + r.stderr


def _cli_subprocess(*args: str) -> tuple[int, str]:
    """``python -m more_framework.cli ARGS``: what a user sees, traceback included."""
    r = subprocess.run([sys.executable, "-m", "more_framework.cli", *args], capture_output=True, text=True,
                       env=dict(os.environ, MORE_PROGRESS="0", COLUMNS="250"), cwd=ROOT, timeout=120)
    return r.returncode, r.stdout + r.stderr


def _export(dest: Path) -> Path:
    """The shipped Push-T base exported (verified) to ``dest``; the shipped zoo itself is only read."""
    return ZooStore(ROOT / "zoo").fetch(BASE, dest)


def _one_screen(err: SpecError) -> str:
    msg = str(err)
    assert len(msg.splitlines()) <= 6, msg
    return msg


def test_corrupted_fetched_checkpoint_is_refused(tmp_path):
    f2 = _export(tmp_path / "f2")
    model = f2 / "model.safetensors"
    data = bytearray(model.read_bytes())
    data[-16:] = bytes(b ^ 0xFF for b in data[-16:])
    model.write_bytes(bytes(data))
    rc, out = _cli("apply", str(SPEC), f"policy.checkpoint={f2}", f"output_dir={tmp_path / 'run'}",
                   f"publish.zoo={tmp_path / 'zoo'}")
    assert rc == 2, out[-2000:]
    assert "policy.checkpoint" in out and "model.safetensors (checksum mismatch)" in out
    assert "Traceback" not in out
    assert not (tmp_path / "run").exists() and not (tmp_path / "zoo").exists()  # refused before any work

    f3 = _export(tmp_path / "f3")
    (f3 / "extra.bin").write_bytes(b"x")
    with pytest.raises(SpecError, match=r"extra.bin \(not in manifest\)"):
        resolve_spec(load_spec(SPEC, [f"policy.checkpoint={f3}"]))


def test_checkpoint_directory_without_manifest_warns_and_records_its_digest(tmp_path, capsys):
    d = _export(tmp_path / "plain")
    (d / MANIFEST).unlink()
    r = resolve_spec(load_spec(SPEC, [f"policy.checkpoint={d}"]))
    err = capsys.readouterr().err
    assert "warning" in err and "has no MANIFEST.json" in err
    # the same scheme as the zoo's: the same files give the entry's own digest
    assert r.base_digest == directory_digest(d) == ZooStore(ROOT / "zoo").resolve(BASE).digest
    assert engine.loaded_checkpoints(r) == {str(d.absolute()): r.base_digest}


def _fake(d: Path, weights: bytes = b"weights") -> None:
    (d / "config.json").write_text("{}")
    (d / "model.safetensors").write_bytes(weights)


def _rewrite_manifest(entry_path: Path) -> None:
    """Forge an entry consistently: its manifest made to match its (changed) files."""
    files = {p.name: sha256_file(p) for p in sorted(entry_path.iterdir()) if p.is_file() and p.name != MANIFEST}
    (entry_path / MANIFEST).write_text(manifest_text(files))


def _forged_zoo(root: Path) -> dict[str, str]:
    """A zoo of tiny entries, five of them forged; returns ref -> the problem ``zoo list`` must report."""
    z = ZooStore(root)
    base = z.publish("t/base", _fake, {"kind": "base", "backbone": "b"})
    z.publish("t/good", _fake, {"kind": "edited", "backbone": "b", "parent": {"ref": base.ref, "digest": base.digest}})
    kind = z.publish("t/kind", _fake, {"kind": "edited", "backbone": "b"})
    prov = json.loads((kind.path / "provenance.json").read_text())
    (kind.path / "provenance.json").write_text(json.dumps({**prov, "kind": "base"}))
    sub = z.publish("t/subdir", _fake, {"kind": "edited"})
    (sub.path / "hidden").mkdir()
    (sub.path / "hidden" / "payload.py").write_text("")
    nofiles = z.publish("t/nofiles", _fake, {"kind": "edited"})
    (nofiles.path / MANIFEST).write_text(json.dumps({"format": "more-zoo/1"}))
    badjson = z.publish("t/badjson", _fake, {"kind": "edited"})
    (badjson.path / "provenance.json").write_text("{not json")
    _rewrite_manifest(badjson.path)
    parent = z.publish("t/parent", _fake, {"kind": "base"})
    z.publish("t/child", _fake, {"kind": "edited", "parent": {"ref": parent.ref, "digest": parent.digest}})
    _fake(parent.path, b"other weights")
    _rewrite_manifest(parent.path)  # the parent verifies on its own, but is no longer what the child was made from
    return {"t/kind@1": "provenance.json (checksum mismatch)", "t/subdir@1": "hidden/ (a subdirectory",
            "t/nofiles@1": "MANIFEST.json without 'files'", "t/badjson@1": "provenance.json is not valid JSON",
            "t/child@1": "parent t/parent@1 changed since this entry was made"}


def test_zoo_list_reports_every_forged_entry_without_crashing(tmp_path):
    expected = _forged_zoo(tmp_path / "zoo")
    checks = {c.entry.ref: c for c in ZooStore(tmp_path / "zoo").check()}
    assert {ref for ref, c in checks.items() if not c.ok} == set(expected)
    for ref, problem in expected.items():
        assert problem in checks[ref].problem, (ref, checks[ref].problem)
    assert checks["t/good@1"].ok and checks["t/base@1"].ok and checks["t/parent@1"].ok

    from more_framework.cli import _zoo_row

    row = _zoo_row(checks["t/kind@1"])
    assert row[2] == "-" and row[3].endswith("(unverified)")  # the forged kind is never shown as the entry's
    assert _zoo_row(checks["t/good@1"])[2] == "edited"

    rc, out = _cli("zoo", "list", "--zoo", str(tmp_path / "zoo"))
    assert rc == 1, out[-3000:]
    assert "5 of 8 entries failed verification" in out
    for ref in expected:
        assert ref in out


def test_verify_checks_subdirectories(tmp_path):
    z = ZooStore(tmp_path)
    e = z.publish("t/m", _fake, {})
    (e.path / "deep" / "er").mkdir(parents=True)
    (e.path / "deep" / "er" / "x.bin").write_bytes(b"")
    with pytest.raises(ZooIntegrityError, match=r"deep/ \(a subdirectory with 1 file"):
        z.resolve("t/m")


def test_shadowing_is_refused(tmp_path):
    with pytest.raises(SpecError) as e:
        resolve_spec(load_spec(SPEC, ["publish.name=push_t/dp-base"]))
    msg = _one_screen(e.value)
    for part in ("publish.name", "push_t/dp-base", "'base'", "'edited'", "Choose another publish.name"):
        assert part in msg
    z = ZooStore(tmp_path)
    z.publish("t/base", _fake, {"kind": "base"})
    with pytest.raises(ZooError, match="shadow"):
        z.publish("t/base", _fake, {"kind": "edited"})
    assert [x.ref for x in z.list()] == ["t/base@1"]


def _bomb() -> str:
    """12 levels of ten references each: about 10**13 characters once resolved, from under 1 kB."""
    lines = ["b0: xxxxxxxxxx"] + [f'b{i + 1}: "' + ("${b" + str(i) + "}") * 10 + '"' for i in range(12)]
    return "\n".join(lines) + "\n"


@pytest.mark.parametrize("case", ["bomb", "oversized", "oc.env", "oc.decode", "empty_target", "output_key",
                                  "episode_steps", "zoo_under_file", "collision", "output_under_file"])
def test_hostile_spec_fails_at_validate_time(case, tmp_path):
    """What `more spec validate` runs (load, resolve, output checks) refuses each, naming the field."""
    text = SPEC.read_text()
    (tmp_path / "file.txt").write_text("")
    overrides = [f"output_dir={tmp_path / 'run'}", f"publish.zoo={tmp_path / 'pub'}"]
    expected = {
        "bomb": "interpolation expands this to more than", "oversized": "a spec may be at most",
        "oc.env": "description: the resolver 'oc.env' is not allowed", "oc.decode": "the resolver 'oc.decode'",
        "empty_target": "targets: desired set #1 is empty", "output_key": "output_dir: unknown placeholder {nokey}",
        "episode_steps": "task.options.max_episode_steps: must be an integer >= 1 (got -5)",
        "zoo_under_file": "publish.zoo: zoo root", "collision": "already holds report.json",
        "output_under_file": "output_dir:",
    }[case]
    if case == "bomb":
        text += _bomb()
    elif case == "oversized":
        text += "#" + "x" * 1_100_000 + "\n"
    elif case == "oc.env":
        overrides.append("description=${oc.env:HOME}")
    elif case == "oc.decode":
        text += "secret: \"${oc.decode:'${oc.env:HOME}'}\"\n"
    elif case == "empty_target":
        overrides.append("targets=[[]]")
    elif case == "output_key":
        overrides.append("output_dir=runs/{nokey}")
    elif case == "episode_steps":
        overrides.append("task.options.max_episode_steps=-5")
    elif case == "zoo_under_file":
        overrides.append(f"publish.zoo={tmp_path / 'file.txt' / 'zoo'}")
    elif case == "collision":
        (tmp_path / "run").mkdir()
        (tmp_path / "run" / "report.json").write_text("{}")
    elif case == "output_under_file":
        overrides.append(f"output_dir={tmp_path / 'file.txt' / 'run'}")
    path = tmp_path / "spec.yaml"
    path.write_text(text)
    with pytest.raises(SpecError) as e:
        s = load_spec(path, overrides)
        resolve_spec(s, source=str(path))
        check_outputs(s, source=str(path))
    assert expected in _one_screen(e.value)
    if case == "collision":  # the override is what the message says
        s = load_spec(path, [*overrides, "overwrite=true"])
        assert check_outputs(s) == tmp_path / "run"


def test_cli_validate_refuses_the_environment_resolver_in_one_line():
    rc, out = _cli_subprocess("spec", "validate", str(SPEC), "description=${oc.env:HOME}")
    assert rc == 2 and "Traceback" not in out
    assert "description: the resolver 'oc.env' is not allowed" in out
    assert os.environ.get("HOME", "/nonexistent-home") not in out.replace("${oc.env:HOME}", "")


def test_concurrent_run_on_a_locked_output_dir_fails_at_once(tmp_path):
    s = load_spec(SPEC, [f"output_dir={tmp_path / 'run'}"])
    out, lock = engine.claim_output_dir(s)
    try:
        assert (out / LOCK_FILE).exists()
        with pytest.raises(SpecError, match="is in use by another run"):
            check_outputs(s)  # what `more spec validate` says
        with pytest.raises(SpecError, match="is in use by another run"):
            engine.claim_output_dir(s)
    finally:
        lock.close()
    with open(out / LOCK_FILE, "a") as f:  # released: the lock can be taken again
        fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)


def test_late_failure_writes_the_report_of_the_work_done(tmp_path, monkeypatch):
    """A real base policy (a directory without manifest), real publishing; the editing data, rollouts and the
    method are stand-ins, and the method raises on the second target."""
    ckpt = _export(tmp_path / "plain")
    (ckpt / MANIFEST).unlink()
    run = tmp_path / "run"
    run.mkdir()
    (run / "report.json").write_text(json.dumps({"name": "earlier run"}))
    (run / "spec.resolved.json").write_text("{}")
    spec = load_spec(SPEC, [f"policy.checkpoint={ckpt}", f"output_dir={run}", f"publish.zoo={tmp_path / 'pub'}",
                            "eval.seeds=2", "eval.record_rerun=false"])
    with pytest.raises(SpecError, match="already holds"):
        engine.run_spec(spec)
    spec = spec.model_copy(update={"overwrite": True})
    r = resolve_spec(spec)
    r.task.geometry_mode = lambda ep: "left"
    data = SimpleNamespace(summary={"episodes": {"left": 1}, "train_windows": 1, "val_windows": 1}, fingerprint="f")
    monkeypatch.setattr(engine, "load_editing_data", lambda *a, **k: data)
    monkeypatch.setattr(engine, "rollout_policy", lambda task, policy, seeds, **k: [SimpleNamespace(success=True)
                                                                                    for _ in seeds])
    monkeypatch.setattr(engine, "_latency", lambda *a, **k: {"ratio": 1.0})
    calls = []

    def apply(ctx, target, seed):
        calls.append(target)
        if len(calls) == 2:
            raise RuntimeError("injected failure on the second target")
        return MethodOutput(ctx.base, {}, 0.0)

    monkeypatch.setattr(r.method, "prepare", lambda ctx, seed: {})
    monkeypatch.setattr(r.method, "apply", apply)
    with pytest.raises(RuntimeError, match="injected failure"):
        engine.run_spec(spec, resolved=r)
    rep = json.loads((run / "report.json").read_text())
    assert "injected failure on the second target" in rep["failed"]["error"]
    assert [d["label"] for d in rep["completed"]] == ["left"] and rep["published"] == ["push_t/dp-more-left@1"]
    assert "FAILED" in (run / "report.md").read_text()
    # the earlier run's files were moved aside, not deleted, and not left beside the new spec
    (old,) = (run / "superseded").iterdir()
    assert json.loads((old / "report.json").read_text())["name"] == "earlier run"
    # the published entry names the directory's computed digest as its parent's, not None
    prov = ZooStore(tmp_path / "pub").resolve("push_t/dp-more-left").provenance
    assert prov["parent"]["digest"] == directory_digest(ckpt) == rep["base"]["digest"]
    assert not _locked(run)  # the run released its output directory


def _locked(run: Path) -> bool:
    with open(run / LOCK_FILE, "a") as f:
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            return True
    return False


def test_fetch_into_a_file_or_a_symlink_is_one_line(tmp_path):
    (tmp_path / "file").write_text("keep me")
    (tmp_path / "target").mkdir()
    (tmp_path / "link").symlink_to(tmp_path / "target")
    for dest, expected in ((tmp_path / "file", "is not a directory"), (tmp_path / "link", "is a symlink")):
        rc, out = _cli("zoo", "fetch", BASE, "--zoo", str(ROOT / "zoo"), str(dest))
        assert rc == 2 and expected in out, out[-2000:]
    assert (tmp_path / "file").read_text() == "keep me" and not any((tmp_path / "target").iterdir())
    shutil.rmtree(tmp_path / "target")


def _write_entry(d):
    (d / "config.json").write_text(json.dumps({"type": "x"}))
    (d / "model.safetensors").write_bytes(b"weights")


def test_an_interrupted_removal_leaves_the_entry_whole_or_gone(tmp_path, monkeypatch):
    """Killed while deleting (here: the delete of the renamed-aside folder raises), the entry is gone from the store
    as a whole (nothing half-deleted is listed or loadable), its files sit complete in one hidden .removing-*
    folder, and its number stays taken. Killed before the rename, it is whole and loads."""
    from more_framework.zoo import store as store_mod

    z = ZooStore(tmp_path)
    z.publish("task/model", _write_entry, {"kind": "base"})
    z.publish("task/model", _write_entry, {"kind": "base"})
    real_rename = store_mod.os.rename

    def no_rename(*a):
        raise KeyboardInterrupt

    monkeypatch.setattr(store_mod.os, "rename", no_rename)
    with pytest.raises(KeyboardInterrupt):
        z.remove("task/model@2")
    monkeypatch.setattr(store_mod.os, "rename", real_rename)
    assert z.resolve("task/model@2").ref == "task/model@2"  # whole: it verifies and loads
    monkeypatch.setattr(store_mod.shutil, "rmtree", no_rename)
    with pytest.raises(KeyboardInterrupt):
        z.remove("task/model@2")
    assert [e.ref for e in z.list()] == ["task/model@1"] and all(c.ok for c in z.check())
    (aside,) = [p for p in tmp_path.iterdir() if p.name.startswith(".removing-")]
    assert sorted(p.name for p in (aside / "entry").iterdir()) == ["MANIFEST.json", "config.json", "model.safetensors",
                                                                  "provenance.json"]
    monkeypatch.undo()
    assert z.publish("task/model", _write_entry, {"kind": "base"}).ref == "task/model@3"
