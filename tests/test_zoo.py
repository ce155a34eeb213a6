"""The zoo: atomic publishing, versioning, checksums verified on load, export."""

import json

import pytest

from more_framework.zoo.store import ZooError, ZooIntegrityError, ZooStore, parse_ref


def _write(d):
    (d / "config.json").write_text(json.dumps({"type": "x"}))
    (d / "model.safetensors").write_bytes(b"weights")


def test_publish_resolve_versions(tmp_path):
    z = ZooStore(tmp_path)
    e1 = z.publish("task/model", _write, {"kind": "base"})
    e2 = z.publish("task/model", _write, {"kind": "base", "n": 2})
    assert (e1.ref, e2.ref) == ("task/model@1", "task/model@2")
    assert z.resolve("task/model").ref == "task/model@2"
    assert z.resolve("zoo:task/model@1").provenance["kind"] == "base"
    assert "created" in e2.provenance
    assert sorted(e1.manifest["files"]) == ["config.json", "model.safetensors", "provenance.json"]
    assert [e.ref for e in z.list()] == ["task/model@1", "task/model@2"]


def test_published_entries_are_readable_by_others(tmp_path):
    """Whatever modes the writer leaves (safetensors writes 0600 files, mkdtemp makes a 0700 folder), an entry gets
    the modes plain creation gives: 0666 / 0777 less the umask."""
    import os
    import stat

    from more_framework.atomic import umask

    def private(d):
        _write(d)
        os.chmod(d / "model.safetensors", 0o600)

    e = ZooStore(tmp_path).publish("t/m", private, {"kind": "base"})
    mask = umask()
    assert stat.S_IMODE(e.path.stat().st_mode) == 0o777 & ~mask
    assert {stat.S_IMODE(f.stat().st_mode) for f in e.path.iterdir()} == {0o666 & ~mask}


def test_checksum_failure_is_detected(tmp_path):
    z = ZooStore(tmp_path)
    e = z.publish("t/m", _write, {})
    (e.path / "model.safetensors").write_bytes(b"tampered")
    with pytest.raises(ZooIntegrityError, match="model.safetensors \\(checksum mismatch\\)"):
        z.resolve("t/m")
    (e.path / "model.safetensors").unlink()
    with pytest.raises(ZooIntegrityError, match="missing"):
        z.resolve("t/m")


def test_extra_file_is_detected(tmp_path):
    z = ZooStore(tmp_path)
    e = z.publish("t/m", _write, {})
    (e.path / "evil.py").write_text("")
    with pytest.raises(ZooIntegrityError, match="evil.py \\(not in manifest\\)"):
        z.resolve("t/m")


def test_interrupted_publish_leaves_nothing(tmp_path):
    z = ZooStore(tmp_path)

    def crash(d):
        (d / "config.json").write_text("{}")
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        z.publish("t/m", crash, {})
    assert z.list() == []
    assert not any(p.name.startswith(".staging") for p in tmp_path.iterdir())
    with pytest.raises(ZooError, match="no zoo entry t/m"):
        z.resolve("t/m")


@pytest.mark.parametrize("ref", ["../x/y", "a/../../b", "/abs/path", "a", "a/b@x", "a/b/c"])
def test_refs_cannot_escape(ref):
    with pytest.raises(ZooError, match="bad zoo reference"):
        parse_ref(ref)


def test_fetch_exports_verified_copy(tmp_path):
    z = ZooStore(tmp_path / "zoo")
    z.publish("t/m", _write, {"kind": "edited"})
    out = z.fetch("t/m", tmp_path / "deploy")
    assert (out / "model.safetensors").read_bytes() == b"weights"
    assert json.loads((out / "provenance.json").read_text())["kind"] == "edited"
    with pytest.raises(ZooError, match="not empty"):
        z.fetch("t/m", tmp_path / "deploy")


def test_unknown_version_lists_versions(tmp_path):
    z = ZooStore(tmp_path)
    z.publish("t/m", _write, {})
    with pytest.raises(ZooError, match=r"versions: \[1\]"):
        z.resolve("t/m@7")


# ------------------------------------------------------------------------------------------------ removing
def test_remove_deletes_one_named_version_and_its_evaluations_only(tmp_path):
    z = ZooStore(tmp_path)
    e1 = z.publish("task/model", _write, {"kind": "base"})
    e2 = z.publish("task/model", _write, {"kind": "base"})
    z.add_evaluation(e1, "eval-n2", {"sr": 1.0})
    z.add_evaluation(e2, "eval-n2", {"sr": 0.5})
    with pytest.raises(ZooError, match="name the version"):
        z.removal("task/model")  # "latest" is never what is deleted
    entry, files = z.removal("task/model@1")
    assert entry.ref == "task/model@1"
    assert sorted(f.relative_to(tmp_path).as_posix() for f in files) == [
        "task/model/evaluations/v1/eval-n2.json", "task/model/v1/MANIFEST.json", "task/model/v1/config.json",
        "task/model/v1/model.safetensors", "task/model/v1/provenance.json"]
    assert (tmp_path / "task/model/v1").is_dir()  # removal() only says what would go
    assert z.remove("task/model@1") == files
    assert [e.ref for e in z.list()] == ["task/model@2"]
    assert [x["id"] for x in z.evaluations(z.resolve("task/model@2"))] == ["eval-n2"]
    assert not (tmp_path / "task/model/evaluations/v1").exists()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no leftover staging
    assert z.publish("task/model", _write, {"kind": "base"}).ref == "task/model@3"
    z.remove("task/model@3")  # the latest: its number is still never given to other weights
    assert z.publish("task/model", _write, {"kind": "base"}).ref == "task/model@4"
    with pytest.raises(ZooError, match=r"task/model@3 was removed \(more zoo remove; see .*removed/v3.json\)"):
        z.resolve("task/model@3")
    tomb = json.loads((tmp_path / "task/model/removed/v3.json").read_text())
    assert tomb["ref"] == "task/model@3" and "task/model/v3/model.safetensors" in tomb["files"] and tomb["digest"]
    assert [c.entry.ref for c in z.check()] == ["task/model@2", "task/model@4"] and all(c.ok for c in z.check())


def test_remove_refuses_a_parent_and_removes_a_corrupted_entry(tmp_path):
    z = ZooStore(tmp_path)
    base = z.publish("task/base", _write, {"kind": "base"})
    z.publish("task/edited", _write, {"kind": "edited", "parent": {"ref": base.ref, "digest": base.digest}})
    with pytest.raises(ZooError, match="parent of task/edited@1; remove those first"):
        z.remove("task/base@1")
    assert z.resolve("task/base@1")
    (tmp_path / "task/edited/v1/model.safetensors").write_bytes(b"tampered")
    with pytest.raises(ZooIntegrityError):
        z.resolve("task/edited@1")
    z.remove("task/edited@1")  # an entry that fails verification can still be removed
    z.remove("task/base@1")
    assert z.list() == []
    with pytest.raises(ZooError, match="was removed"):
        z.remove("task/base@1")


def test_more_zoo_remove_lists_without_yes_and_deletes_with_it(tmp_path):
    from typer.testing import CliRunner

    from more_framework.cli import app

    z = ZooStore(tmp_path)
    z.publish("task/model", _write, {"kind": "base"})
    run = CliRunner().invoke(app, ["zoo", "remove", "task/model@1", "--zoo", str(tmp_path)])
    assert run.exit_code == 1 and "task/model/v1/model.safetensors" in run.output and "--yes" in run.output
    assert z.resolve("task/model@1")
    run = CliRunner().invoke(app, ["zoo", "remove", "task/model", "--zoo", str(tmp_path), "--yes"])
    assert run.exit_code == 2 and "name the version" in run.output and z.resolve("task/model@1")
    run = CliRunner().invoke(app, ["zoo", "remove", "task/model@1", "--zoo", str(tmp_path), "--yes"])
    assert run.exit_code == 0 and "removed task/model@1 (4 file(s))" in run.output
    assert z.list() == []


def test_inspect_names_the_layout_only_of_a_checkpoint_that_names_its_backbone(tmp_path):
    """A backbone without its own inspection is summarised from the safetensors header: "more" layout when the
    checkpoint names that backbone (ours do), "unrecognised" when it names another."""
    import shutil
    from pathlib import Path

    from more_framework.inspect import inspect_checkpoint

    root = Path(__file__).resolve().parent.parent
    ours = ZooStore(root / "zoo").resolve("push_t/dp-base@2").path
    s = inspect_checkpoint(ours, device="cpu", backbone="diffusion_policy")
    assert (s.layout, s.backbone, s.state_dim, s.action_dim) == ("more", "diffusion_policy", 5, 2)
    foreign = tmp_path / "foreign"
    shutil.copytree(ours, foreign)
    cfg = json.loads((foreign / "config.json").read_text())
    cfg["type"] = "somebody_elses_policy"  # a checkpoint another stack wrote, inspected as a Diffusion Policy
    (foreign / "config.json").write_text(json.dumps(cfg))
    f = inspect_checkpoint(foreign, device="cpu", backbone="diffusion_policy")
    assert f.layout == "unrecognised" and f.parameters == s.parameters

