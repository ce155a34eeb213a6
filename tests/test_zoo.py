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
