"""Fault injection: no command deletes or overwrites anything it did not create, and no crash loses data.

Faults injected (the count of each test, so that the figures can be reported):

- ``test_demos_never_writes_over_an_existing_directory``: 2 (``more demos --out`` at a non-empty directory, and at
  ``.``), through the CLI in a subprocess.
- ``test_demos_overwrite_replaces_only_with_a_complete_dataset``: 0 faults; ``--overwrite`` replaces, modes 0755/0644.
- ``test_atomic_directory_refuses_before_writing``: 7 (a non-empty target without ``replace``; a file as target;
  ``.``, the working directory, its parent, ``/`` and ``$HOME`` as targets to replace).
- ``test_simulated_crash_at_every_step``: 6 (a crash, after which every later rename/rmtree fails as in a dead
  process, at each of the 3 steps of a replacement; and one failing call, the rest working, at each step).
- ``test_crash_while_writing_and_on_a_new_target``: 2 (an exception inside the ``with`` block; a crash at the rename
  of a first write).
- ``test_several_aside_copies_are_reported_not_guessed``: 1 (a missing target with two aside copies: reported, and
  once one is moved away the other is restored).
- ``test_sigkill_at_every_step``: 4 (a child process killed with SIGKILL inside the ``with`` block by its parent,
  and killing itself at each of the 3 steps of a replacement).
- ``test_concurrent_writers``: 14 (2 rounds of 4 threads writing one new target, and 6 threads replacing one target,
  all released together at the rename).
- ``test_second_trainer_fails_fast``: 3 (a state dir locked by another process; a non-empty directory that is not
  a training state, refused by ``train_policy`` before training; a state dir that is the working directory).
- ``test_corrupt_dataset_is_one_clear_error``: 6 (a truncated ``meta.json``; a truncated episode file with and
  without checksums; one flipped byte in the episode file and one in ``meta.json``; metadata describing fewer
  episodes than the file holds, formerly an IndexError).
- ``test_save_episodes_refuses_an_existing_dataset``: 1 (``save_episodes`` at an existing dataset, without
  ``overwrite``).
- ``test_training_snapshots_replace_only_their_own_state``, ``test_shipped_dataset_without_checksums_...``: 0 (a
  training replaces its own snapshot 3 times; a shipped dataset without checksums loads with a warning, unmodified).

46 faults in all.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import stat
import subprocess
import sys
import threading
import time
import warnings
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pytest

from more_framework.atomic import (
    LeftoverWarning,
    OutputExistsError,
    UnsafeTargetError,
    atomic_directory,
    check_output_dir,
    restore_interrupted,
    umask,
)
from more_framework.data.episodes import (
    SEAL_FILE,
    DatasetError,
    DatasetWarning,
    Episode,
    load_episodes,
    save_episodes,
    seal_dataset,
)
from more_framework.zoo.provenance import dataset_fingerprint

#: faults injected per test, by category (docs/reliability.md is generated from these tables)
FAULTS = {
    'test_demos_never_writes_over_an_existing_directory': {'existing outputs written over': 2},
    'test_atomic_directory_refuses_before_writing': {'existing outputs written over': 7},
    'test_simulated_crash_at_every_step': {'simulated crashes': 6},
    'test_crash_while_writing_and_on_a_new_target': {'simulated crashes': 2},
    'test_several_aside_copies_are_reported_not_guessed': {'simulated crashes': 1},
    'test_sigkill_at_every_step': {'processes killed (SIGKILL)': 4},
    'test_concurrent_writers': {'concurrent writers': 14},
    'test_second_trainer_fails_fast': {'concurrent writers': 1, 'existing outputs written over': 2},
    'test_corrupt_dataset_is_one_clear_error': {'corrupt or forged inputs': 6},
    'test_sealing_an_older_dataset_verifies_every_later_load_and_keeps_its_fingerprint': {
        'corrupt or forged inputs': 4, 'existing outputs written over': 1},
    'test_save_episodes_refuses_an_existing_dataset': {'existing outputs written over': 1},
}

ROOT = Path(__file__).resolve().parents[1]
OLD = {"a.txt": b"old a", "sub/b.bin": b"old b" * 100}
NEW = {"a.txt": b"new a", "sub/b.bin": b"new b" * 1000, "c.txt": b"new c"}


def _tree(path: Path) -> dict[str, bytes]:
    return {str(p.relative_to(path)): p.read_bytes() for p in sorted(path.rglob("*")) if p.is_file()}


def _write(root: Path, files: dict[str, bytes]) -> None:
    for name, data in files.items():
        (root / name).parent.mkdir(parents=True, exist_ok=True)
        (root / name).write_bytes(data)


def _siblings(target: Path) -> list[str]:
    return sorted(p.name for p in target.parent.iterdir() if p.name.startswith(f".{target.name}."))


def _cli(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    env = {**os.environ, "MORE_PROGRESS": "0", "PYTHONPATH": str(ROOT)}
    return subprocess.run([sys.executable, "-m", "more_framework.cli", *args], cwd=cwd, env=env,
                          capture_output=True, text=True, timeout=300)


# ------------------------------------------------------------------------------------------------- more demos
def test_demos_never_writes_over_an_existing_directory(tmp_path):
    notes = tmp_path / "notes_dir"
    _write(notes, OLD)
    r = _cli("demos", "push_t", "--per-mode", "left=1", "--out", "notes_dir", cwd=tmp_path)
    err = " ".join(r.stderr.split())
    assert r.returncode == 2, r.stderr
    assert "notes_dir exists and is not empty" in err and "--overwrite" in err and "Traceback" not in r.stderr
    assert _tree(notes) == OLD and _siblings(notes) == []

    r = _cli("demos", "push_t", "--per-mode", "left=1", "--out", ".", cwd=notes)
    assert r.returncode == 2 and "current directory" in " ".join(r.stderr.split()), r.stderr
    assert _tree(notes) == OLD and sorted(os.listdir(tmp_path)) == ["notes_dir"]


def test_demos_overwrite_replaces_only_with_a_complete_dataset(tmp_path):
    notes = tmp_path / "notes_dir"
    _write(notes, OLD)
    r = _cli("demos", "push_t", "--per-mode", "left=1", "--out", "notes_dir", "--overwrite", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    eps, meta = load_episodes(notes)  # verified against its checksums
    assert len(eps) == 1 and set(meta["checksums"]) == {"episodes.safetensors"}
    assert sorted(os.listdir(tmp_path)) == ["notes_dir"]  # no aside copy or temporary directory left
    mask = umask()
    assert stat.S_IMODE(notes.stat().st_mode) == 0o777 & ~mask
    assert all(stat.S_IMODE(f.stat().st_mode) == 0o666 & ~mask for f in notes.iterdir())


# ------------------------------------------------------------------------------------------- atomic_directory
def test_atomic_directory_refuses_before_writing(tmp_path, monkeypatch):
    target = tmp_path / "t"
    _write(target, OLD)
    entered = []
    with pytest.raises(OutputExistsError, match="exists and is not empty; pass --overwrite"):
        with atomic_directory(target):
            entered.append(True)
    assert not entered and _tree(target) == OLD and _siblings(target) == []
    (tmp_path / "f").write_text("a file")
    with pytest.raises(OutputExistsError, match="not a directory"):
        check_output_dir(tmp_path / "f", overwrite=True)
    assert (tmp_path / "f").read_text() == "a file"

    work, home = tmp_path / "work", tmp_path / "home"
    _write(work, OLD)
    home.mkdir()
    monkeypatch.chdir(work)
    monkeypatch.setenv("HOME", str(home))
    for bad in (".", work, "..", "/", home):
        with pytest.raises(UnsafeTargetError, match="refusing to write over"):
            with atomic_directory(bad, replace=True):
                entered.append(bad)
    assert not entered and _tree(work) == OLD

    empty = tmp_path / "empty"
    empty.mkdir()
    with atomic_directory(empty) as tmp:  # an empty directory is not content: replaced without asking
        _write(tmp, NEW)
    assert _tree(empty) == NEW


class SimulatedCrash(BaseException):
    """The process dies: not an Exception, so nothing may catch and handle it."""


def _inject(monkeypatch, at: int, crash: bool) -> list:
    """Make the ``at``-th call of os.rename/os.replace/shutil.rmtree fail; with ``crash`` every later one fails
    too (a dead process runs no rollback or cleanup). Returns the log of calls."""
    calls = []
    for mod, name in ((os, "rename"), (os, "replace"), (shutil, "rmtree")):
        real = getattr(mod, name)

        def fake(*a, _real=real, _name=name, **k):
            calls.append(_name)
            n = len(calls)
            if n == at or (crash and n > at):
                raise SimulatedCrash(f"crash at {_name} #{n}") if crash else OSError(f"injected {_name} #{n}")
            return _real(*a, **k)
        monkeypatch.setattr(mod, name, fake)
    return calls


def _old_or_new(target: Path) -> dict:
    """What the target holds after recovery: exactly the old content or exactly the new one."""
    got = _tree(target)
    assert got in (OLD, NEW), got
    return got


@pytest.mark.parametrize("crash", [True, False], ids=["crash", "error"])
@pytest.mark.parametrize("at", [1, 2, 3], ids=["aside", "into-place", "discard-old"])
def test_simulated_crash_at_every_step(tmp_path, monkeypatch, at, crash):
    target = tmp_path / "t"
    _write(target, OLD)
    calls = _inject(monkeypatch, at, crash)
    # a failed deletion of the old copy (the new content being in place) only warns
    with pytest.warns(LeftoverWarning, match="could not delete") if at == 3 and not crash else _no_leftover():
        try:
            with atomic_directory(target, replace=True) as tmp:
                _write(tmp, NEW)
        except (SimulatedCrash, OSError):
            pass
    monkeypatch.undo()
    assert len(calls) >= at
    # on disk, before any recovery: a complete target, or the complete old content in exactly one aside copy
    if target.exists():
        assert _tree(target) in (OLD, NEW)
    else:
        (aside,) = [tmp_path / n for n in _siblings(target) if ".old-" in n]
        assert _tree(aside) == OLD
    with pytest.warns(LeftoverWarning) if at >= 2 and (crash or at == 3) else _no_leftover():
        check_output_dir(target, overwrite=True)  # the next command: restores or reports
    got = _old_or_new(target)
    assert got == (NEW if at == 3 else OLD)  # the swap is the only point after which the new content is there


@contextmanager
def _no_leftover():
    """Assert that the block reports no leftover copy."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        yield
    assert not [w for w in caught if issubclass(w.category, LeftoverWarning)], [str(w.message) for w in caught]


def test_crash_while_writing_and_on_a_new_target(tmp_path, monkeypatch):
    target = tmp_path / "t"
    _write(target, OLD)
    with pytest.raises(KeyboardInterrupt):
        with atomic_directory(target, replace=True) as tmp:
            _write(tmp, {"a.txt": b"half"})
            raise KeyboardInterrupt
    assert _tree(target) == OLD and _siblings(target) == []

    fresh = tmp_path / "fresh"
    _inject(monkeypatch, 1, crash=True)
    with pytest.raises(SimulatedCrash):
        with atomic_directory(fresh) as tmp:
            _write(tmp, NEW)
    monkeypatch.undo()
    assert not fresh.exists() and all(".tmp-" in n for n in _siblings(fresh))  # only an incomplete temporary


def test_several_aside_copies_are_reported_not_guessed(tmp_path):
    target = tmp_path / "t"
    _write(tmp_path / ".t.old-1-aaaa", OLD)
    _write(tmp_path / ".t.old-2-bbbb", NEW)
    with pytest.raises(OutputExistsError, match="2 earlier copies"):
        check_output_dir(target, overwrite=True)
    assert not target.exists() and _tree(tmp_path / ".t.old-1-aaaa") == OLD and _tree(tmp_path / ".t.old-2-bbbb") == NEW
    (tmp_path / ".t.old-2-bbbb").rename(tmp_path / "kept")
    with pytest.warns(LeftoverWarning, match="restored"):
        assert restore_interrupted(target) == target
    assert _tree(target) == OLD


CHILD = r"""
import os, shutil, signal, sys, time
from pathlib import Path
from more_framework.atomic import atomic_directory

target, kill_at = sys.argv[1], int(sys.argv[2])
calls = []
def dying(fn):
    def f(*a, **k):
        calls.append(fn)
        if len(calls) == kill_at:
            os.kill(os.getpid(), signal.SIGKILL)
        return fn(*a, **k)
    return f
os.rename, os.replace, shutil.rmtree = dying(os.rename), dying(os.replace), dying(shutil.rmtree)
with atomic_directory(target, replace=True) as tmp:
    (tmp / "a.txt").write_bytes(b"new a")
    if kill_at == 0:
        print("inside", flush=True)
        time.sleep(60)
    (tmp / "sub").mkdir()
    (tmp / "sub" / "b.bin").write_bytes(b"new b" * 1000)
    (tmp / "c.txt").write_bytes(b"new c")
print("done", flush=True)
"""


@pytest.mark.parametrize("kill_at", [0, 1, 2, 3], ids=["in-block", "aside", "into-place", "discard-old"])
def test_sigkill_at_every_step(tmp_path, kill_at):
    target = tmp_path / "t"
    _write(target, OLD)
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    p = subprocess.Popen([sys.executable, "-c", CHILD, str(target), str(kill_at)], stdout=subprocess.PIPE, text=True,
                         env=env)
    if kill_at == 0:
        assert p.stdout.readline().strip() == "inside"
        p.send_signal(signal.SIGKILL)
    p.wait(timeout=60)
    p.stdout.close()
    assert p.returncode == -signal.SIGKILL
    with pytest.warns(LeftoverWarning) if kill_at >= 2 else _no_leftover():
        check_output_dir(target, overwrite=True)
    assert _old_or_new(target) == (NEW if kill_at == 3 else OLD)


def test_concurrent_writers(tmp_path):
    def race(target: Path, n: int, replace: bool) -> list:
        gate, results = threading.Barrier(n), [None] * n

        def writer(i):
            try:
                with atomic_directory(target, replace=replace) as tmp:
                    _write(tmp, {"who": str(i).encode(), "data.bin": bytes([i]) * 100_000})
                    gate.wait(timeout=30)  # every writer is done writing: all reach the rename together
                results[i] = "won"
            except OutputExistsError:
                results[i] = "refused"
        threads = [threading.Thread(target=writer, args=(i,)) for i in range(n)]
        for t in threads:
            t.start()
        for t in threads:
            t.join(timeout=60)
        return results

    for round_ in range(2):
        target = tmp_path / f"new{round_}"
        results = race(target, 4, replace=False)
        assert results.count("won") == 1 and results.count("refused") == 3, results
        who = int((target / "who").read_bytes())
        assert results[who] == "won" and (target / "data.bin").read_bytes() == bytes([who]) * 100_000
        assert _siblings(target) == []

    target = tmp_path / "shared"
    _write(target, OLD)
    results = race(target, 6, replace=True)  # serialised: each replacement complete, the last one stays
    assert results == ["won"] * 6
    who = int((target / "who").read_bytes())
    assert _tree(target) == {"data.bin": bytes([who]) * 100_000, "who": str(who).encode()}
    assert _siblings(target) == []


# -------------------------------------------------------------------------------------------------- training
LOCKER = r"""
import sys, time
from more_framework.training.trainer import lock_state_dir
with lock_state_dir(sys.argv[1]):
    print("locked", flush=True)
    time.sleep(60)
"""


def test_second_trainer_fails_fast(tmp_path, monkeypatch):
    import torch

    from more_framework.training.trainer import StateDirError, TrainRecipe, check_state_dir, train_policy

    state = tmp_path / "run" / "state"
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    p = subprocess.Popen([sys.executable, "-c", LOCKER, str(state)], stdout=subprocess.PIPE, text=True, env=env)
    try:
        assert p.stdout.readline().strip() == "locked"
        t = time.time()
        with pytest.raises(StateDirError, match=rf"in use by another training \(process {p.pid}\)"):
            check_state_dir(state)
        assert time.time() - t < 5
    finally:
        p.kill()
        p.wait()
        p.stdout.close()
    check_state_dir(state)  # the lock died with its process

    notes = tmp_path / "notes"
    _write(notes, OLD)
    with pytest.raises(StateDirError, match="not a training state"):
        train_policy(torch.nn.Linear(2, 2), None, TrainRecipe(steps=2, warmup_steps=0), state_dir=notes)
    assert _tree(notes) == OLD
    monkeypatch.chdir(notes)
    with pytest.raises(StateDirError, match="current directory"):
        check_state_dir(".")


def test_training_snapshots_replace_only_their_own_state(tmp_path):
    import torch

    from more_framework.training.trainer import TrainRecipe, read_state_meta, train_policy

    class Tiny(torch.nn.Module):
        def __init__(self):
            super().__init__()
            self.lin = torch.nn.Linear(2, 1)

        def bc_loss(self, batch, generator=None):
            return self.lin(batch) ** 2

    class Windows:
        def __len__(self):
            return 4

        def batch(self, idx):
            return torch.ones(len(idx), 2)

    state = tmp_path / "state"
    recipe = TrainRecipe(steps=4, batch_size=2, warmup_steps=0, checkpoint_every=1, log_every=1)
    train_policy(Tiny(), Windows(), recipe, state_dir=state, state_key="k")
    assert read_state_meta(state)["step"] == 3 and _siblings(state) == [".state.lock"]


# -------------------------------------------------------------------------------------------------- datasets
def _dataset(path: Path) -> Path:
    eps = [Episode(observations={"state": np.full((n, 3), i, np.float32)}, actions=np.zeros((n, 2), np.float32),
                   states=np.zeros((n, 4)), success=True, annotation="left") for i, n in enumerate((5, 7, 6))]
    return save_episodes(eps, path, task="push_t", modes=["left", "right"])


def _truncate(f: Path, keep: float = 0.5) -> None:
    data = f.read_bytes()
    f.write_bytes(data[: int(len(data) * keep)])


def _strip_checksums(d: Path) -> None:
    meta = json.loads((d / "meta.json").read_text())
    del meta["checksums"]
    del meta["meta_sha256"]
    (d / "meta.json").write_text(json.dumps(meta))


def test_corrupt_dataset_is_one_clear_error(tmp_path):
    eps, meta = load_episodes(_dataset(tmp_path / "ok"))
    assert [len(e) for e in eps] == [5, 7, 6] and meta["meta_sha256"]

    d = _dataset(tmp_path / "meta_cut")
    _truncate(d / "meta.json")
    with pytest.raises(DatasetError, match=r"meta\.json: not valid JSON, the file is truncated"):
        load_episodes(d)

    d = _dataset(tmp_path / "data_cut")
    _truncate(d / "episodes.safetensors")
    with pytest.raises(DatasetError, match=r"episodes\.safetensors: does not match its sha256"):
        load_episodes(d)
    _strip_checksums(d)  # an older dataset, without checksums: the file itself is found unreadable
    with pytest.warns(DatasetWarning), pytest.raises(DatasetError, match=r"episodes\.safetensors: unreadable"):
        load_episodes(d)

    d = _dataset(tmp_path / "flipped")
    f = d / "episodes.safetensors"
    data = bytearray(f.read_bytes())
    data[-3] ^= 0x01
    f.write_bytes(bytes(data))
    with pytest.raises(DatasetError, match="does not match its sha256"):
        load_episodes(d)

    d = _dataset(tmp_path / "meta_flipped")
    (d / "meta.json").write_text((d / "meta.json").read_text().replace('"left"', '"rigt"', 1))
    with pytest.raises(DatasetError, match="meta_sha256"):
        load_episodes(d)

    d = _dataset(tmp_path / "fewer")
    meta = json.loads((d / "meta.json").read_text())
    meta["episodes"] = meta["episodes"][:2]
    (d / "meta.json").write_text(json.dumps(meta))
    _strip_checksums(d)
    with pytest.warns(DatasetWarning), pytest.raises(DatasetError, match="describes 2 episodes"):
        load_episodes(d)


def test_sealing_an_older_dataset_verifies_every_later_load_and_keeps_its_fingerprint(tmp_path):
    d = _dataset(tmp_path / "old")
    _strip_checksums(d)  # as an older version wrote it
    before = dataset_fingerprint(d)
    files = {f.name: f.read_bytes() for f in d.iterdir()}
    with pytest.warns(DatasetWarning, match="more dataset seal"):
        load_episodes(d)
    assert seal_dataset(d) == d / SEAL_FILE
    assert {f.name: f.read_bytes() for f in d.iterdir() if f.name != SEAL_FILE} == files  # its files unchanged
    assert dataset_fingerprint(d) == before
    with warnings.catch_warnings():
        warnings.simplefilter("error", DatasetWarning)  # a sealed dataset loads verified, without the warning
        assert [len(e) for e in load_episodes(d)[0]] == [5, 7, 6]
    seal = (d / SEAL_FILE).read_bytes()
    with pytest.raises(OutputExistsError):  # never replaced
        seal_dataset(d)
    assert (d / SEAL_FILE).read_bytes() == seal
    with pytest.raises(DatasetError, match="checksums in its meta.json already"):  # a new dataset has its own
        seal_dataset(_dataset(tmp_path / "new"))

    f = d / "episodes.safetensors"
    data = bytearray(f.read_bytes())
    data[-3] ^= 0x01
    f.write_bytes(bytes(data))
    with pytest.raises(DatasetError, match=r"episodes\.safetensors: does not match its sha256 in checksums\.json"):
        load_episodes(d)
    f.write_bytes(files["episodes.safetensors"])
    (d / "meta.json").write_text((d / "meta.json").read_text().replace('"left"', '"rigt"', 1))
    with pytest.raises(DatasetError, match=r"meta\.json: does not match its sha256 in checksums\.json"):
        load_episodes(d)
    (d / SEAL_FILE).write_text("{}")
    with pytest.raises(DatasetError, match="checksums.json: not a more-episodes-checksums/1 file"):
        load_episodes(d)

    bad = _dataset(tmp_path / "corrupt")  # a corrupt dataset is not vouched for: nothing is written
    _strip_checksums(bad)
    _truncate(bad / "episodes.safetensors")
    with pytest.raises(DatasetError, match="unreadable"):
        seal_dataset(bad)
    assert not (bad / SEAL_FILE).exists()


@pytest.mark.parametrize("task", ["push_t", "push_wall", "push_pillars"])
def test_shipped_datasets_are_sealed_and_verify(task):
    d = ROOT / "datasets" / task / "demos"
    before = {f.name: (f.stat().st_mtime_ns, f.read_bytes()) for f in d.iterdir()}
    with warnings.catch_warnings():
        warnings.simplefilter("error", DatasetWarning)
        eps, _ = load_episodes(d)
    assert eps and (d / SEAL_FILE).is_file()
    assert {f.name: (f.stat().st_mtime_ns, f.read_bytes()) for f in d.iterdir()} == before  # reading changes nothing


def test_save_episodes_refuses_an_existing_dataset(tmp_path):
    d = _dataset(tmp_path / "d")
    before = _tree(d)
    with pytest.raises(OutputExistsError):
        _dataset(d)
    assert _tree(d) == before
    eps, _ = load_episodes(d)
    save_episodes(eps[:1], d, task="push_t", modes=["left", "right"], overwrite=True)
    assert len(load_episodes(d)[0]) == 1
