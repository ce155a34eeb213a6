"""Directories written whole or not at all, never over anything the caller did not ask to replace.

``with atomic_directory(T) as tmp:`` writes into a hidden sibling of ``T`` that becomes ``T`` only when the
block completes. An existing non-empty ``T`` is refused (:class:`OutputExistsError`) unless ``replace=True``;
commands call :func:`check_output_dir` up front so that the refusal comes before any work. The working
directory, its parents, the home directory and the filesystem root are never accepted as a target.

Hidden siblings of ``T`` (in ``T``'s parent directory), and what a leftover one means:

- ``.T.tmp-XXXXXXXX``: new content being written. A leftover one is the incomplete write of a process that
  died (it is never read and can be deleted once no process is writing ``T``).
- ``.T.old-PID-XXXXXXXX``: the previous content of ``T``, moved aside by a replacement (process ``PID``).

A replacement is, under an exclusive ``flock`` of the parent directory (so that concurrent writers and the
recovery below never interleave): (1) rename ``T`` to ``.T.old-…``; (2) rename the new content to ``T``;
(3) delete ``.T.old-…``. A crash before (1) leaves the old ``T``; after (2), the new ``T`` (plus, if before (3),
the old copy, reported by the next call with a :class:`LeftoverWarning` and left for the user to delete);
between (1) and (2) ``T`` is missing and ``.T.old-…`` holds the complete old content: the next
``atomic_directory`` or :func:`check_output_dir` call for ``T`` renames it back (:func:`restore_interrupted`), or
reports the copies if there are several. Renames within one directory are atomic, so no step leaves a
half-written ``T``.

What is made here is readable by others (directories ``0o777`` and files ``0o666`` less the umask, e.g.
0755 / 0644), not 0700 / 0600 as ``tempfile.mkdtemp`` or safetensors make them: datasets and checkpoints are
shared.
"""

from __future__ import annotations

import errno
import fcntl
import os
import secrets
import shutil
import tempfile
import warnings
from contextlib import contextmanager
from pathlib import Path

#: what an error tells the user to do to allow replacing an existing directory
DEFAULT_ALLOW = "pass --overwrite (overwrite=True) to replace it"


class OutputExistsError(FileExistsError, ValueError):
    """The target exists and may not be replaced. A ValueError too, so that the CLI shows it as one line."""


class UnsafeTargetError(ValueError):
    """The target is a directory no command may write over (the working directory, a parent, home, root)."""


class LeftoverWarning(UserWarning):
    """A hidden copy left by an interrupted replacement was found (and restored, or left for the user)."""


def _absolute(path: str | Path) -> Path:
    return Path(os.path.abspath(path))


def protected_reason(path: str | Path) -> str | None:
    """Why ``path`` may never be written over (None if it may): it is, or resolves to, the filesystem root, the
    home directory, the working directory or one of its parents."""
    real = Path(path).resolve()
    cwd = Path.cwd().resolve()
    if real == Path(real.anchor):
        return "the filesystem root"
    try:
        if real == Path.home().resolve():
            return "the home directory"
    except RuntimeError:  # no home directory known
        pass
    if real == cwd:
        return "the current directory"
    if real in cwd.parents:
        return "a parent of the current directory"
    return None


def check_output_dir(path: str | Path, overwrite: bool = False, *, allow: str = DEFAULT_ALLOW) -> Path:
    """Refuse, before any work, an output directory :func:`atomic_directory` would refuse: a protected
    directory (:class:`UnsafeTargetError`), something that is not a directory, or (without ``overwrite``) a
    non-empty directory (:class:`OutputExistsError`, whose message ends with ``allow``). An interrupted
    replacement of ``path`` is restored first. Returns ``path`` as given."""
    reason = protected_reason(path)
    if reason:
        raise UnsafeTargetError(f"refusing to write over {path}: it is {reason}; name a new directory instead")
    p = _absolute(path)
    if p.parent.is_dir():
        with _parent_lock(p):
            _restore_interrupted(p)
            _refuse_existing(p, overwrite, allow, shown=path)
    return Path(path)


def _refuse_existing(path: Path, overwrite: bool, allow: str, shown: str | Path) -> None:
    """Raise if ``path`` exists and may not be replaced; messages name it as the user gave it (``shown``)."""
    if os.path.lexists(path):
        if not path.is_dir():
            raise OutputExistsError(f"{shown} exists and is not a directory; name a new directory instead")
        if not overwrite and any(path.iterdir()):
            raise OutputExistsError(f"{shown} exists and is not empty; {allow}")


def _asides(path: Path) -> list[Path]:
    prefix = f".{path.name}.old-"
    return sorted(p for p in path.parent.iterdir() if p.name.startswith(prefix)) if path.parent.is_dir() else []


def restore_interrupted(path: str | Path) -> Path | None:
    """Undo the effect of a crash in the middle of replacing ``path`` (see :func:`_restore_interrupted`)."""
    path = _absolute(path)
    if not path.parent.is_dir():
        return None
    with _parent_lock(path):
        return _restore_interrupted(path)


def _restore_interrupted(path: Path) -> Path | None:
    """Undo the effect of a crash in the middle of replacing ``path``; the caller holds the parent's lock.

    If ``path`` is missing and exactly one moved-aside copy ``.NAME.old-…`` exists, it is renamed back and
    ``path`` is returned. Several copies are reported (:class:`OutputExistsError`), not guessed between. Copies
    beside an existing ``path`` are old content left by a crash after the new content was in place: they are
    reported with a :class:`LeftoverWarning` and left for the user to delete."""
    path = _absolute(path)
    asides = _asides(path)
    if not asides:
        return None
    if os.path.lexists(path):
        for a in asides:
            warnings.warn(f"{a} is an earlier copy of {path} left by an interrupted replacement; delete it if it "
                          "is not needed", LeftoverWarning, stacklevel=3)
        return None
    if len(asides) > 1:
        raise OutputExistsError(f"{path} is missing and {len(asides)} earlier copies of it were left by interrupted "
                                f"replacements ({', '.join(a.name for a in asides)}); rename the one to keep to "
                                f"{path.name}")
    os.rename(asides[0], path)
    _fsync_dir(path.parent)
    warnings.warn(f"restored {path} from {asides[0].name}, left by an interrupted replacement", LeftoverWarning,
                  stacklevel=3)
    return path


@contextmanager
def _parent_lock(path: Path):
    """An exclusive flock of ``path``'s parent directory, held while renaming (released when the process dies)."""
    fd = os.open(path.parent, os.O_RDONLY)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        yield
    finally:
        os.close(fd)


def umask() -> int:
    """The process's umask, read without changing it where the system allows."""
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except OSError:
        pass
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def make_readable_dir(path: str | Path) -> None:
    """Give a directory the mode a plain ``mkdir`` would (0o777 less the umask), e.g. after ``mkdtemp``."""
    os.chmod(path, 0o777 & ~umask())


def _fsync(path: Path) -> None:
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:  # a filesystem that cannot sync directories
        pass
    finally:
        os.close(fd)


def _fsync_dir(path: Path) -> None:
    _fsync(path)


def finish_tree(root: Path) -> None:
    """Give every file and directory under ``root`` the mode plain creation would (0o666 / 0o777 less the umask,
    executables keep their x bits; some writers, e.g. safetensors, make 0600 files) and flush it to disk, so that
    the rename never exposes unwritten data."""
    mask = umask()
    for d, dirs, files in os.walk(root):
        for name in files:
            f = Path(d) / name
            if not f.is_symlink():
                x = 0o111 if f.stat().st_mode & 0o100 else 0
                os.chmod(f, (0o666 | x) & ~mask)
                _fsync(f)
        for name in dirs:
            if not (Path(d) / name).is_symlink():
                os.chmod(Path(d) / name, 0o777 & ~mask)
        _fsync(Path(d))


def _commit(tmp: Path, path: Path, replace: bool, allow: str, shown: str | Path) -> None:
    """Rename ``tmp`` into place, moving an old ``path`` aside first (if ``replace``) and deleting it last: all
    under the parent's lock, so that no other writer ever sees an aside copy of a live replacement."""
    with _parent_lock(path):
        _restore_interrupted(path)
        _refuse_existing(path, replace, allow, shown)  # another writer may have won since the first check
        old = None
        if os.path.lexists(path) and any(path.iterdir()):
            old = path.parent / f".{path.name}.old-{os.getpid()}-{secrets.token_hex(4)}"
            os.rename(path, old)
        try:
            os.rename(tmp, path)  # atomic; replaces an empty directory, fails on a non-empty one
        except OSError as e:
            if old is not None:
                os.rename(old, path)  # put the old content back
            if e.errno in (errno.ENOTEMPTY, errno.EEXIST):
                raise OutputExistsError(f"{shown} exists and is not empty; {allow}") from None
            raise
        _fsync_dir(path.parent)
        if old is not None:
            _discard(old, path)


def _discard(old: Path, path: Path) -> None:
    """Delete the moved-aside old content (after the new content is in place); a failure only warns."""
    try:
        if old.is_symlink() or not old.is_dir():
            old.unlink()
        else:
            shutil.rmtree(old)
    except OSError as e:
        warnings.warn(f"could not delete {old}, the previous content of {path}: {e}; delete it by hand",
                      LeftoverWarning, stacklevel=5)


@contextmanager
def atomic_directory(path: str | Path, replace: bool = False, *, allow: str = DEFAULT_ALLOW):
    """``with atomic_directory(p) as tmp: write files into tmp``. On success ``tmp`` becomes ``p``; on any
    exception, including KeyboardInterrupt, ``p`` is untouched and the temporary directory is removed.

    An existing non-empty ``p`` is refused before the block runs (and again at the rename, in case another
    writer won meanwhile) unless ``replace``; with ``replace`` it is swapped crash-safely (module docstring).
    An empty directory at ``p`` is simply replaced."""
    check_output_dir(path, replace, allow=allow)
    shown, path = path, _absolute(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{path.name}.tmp-", dir=path.parent))
    try:
        make_readable_dir(tmp)
        yield tmp
        finish_tree(tmp)
        _commit(tmp, path, replace, allow, shown)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def write_text_atomic(path: str | Path, text: str, *, replace: bool = False, mode: int = 0o644) -> Path:
    """Write ``text`` to ``path`` through a temporary sibling, so that a reader sees the old file or the new one,
    never half of one. ``replace=False`` (the default) never replaces an existing file: the complete file is
    hard-linked into place, which fails with :class:`OutputExistsError` if ``path`` exists or appears meanwhile.
    The file is made readable by ``mode`` (a record or zoo file is read by everyone who reads the checkout)."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    try:
        with os.fdopen(fd, "w") as f:
            f.write(text)
        os.chmod(tmp, mode)
        if replace:
            os.replace(tmp, path)
        else:
            try:
                os.link(tmp, path)
            except FileExistsError:
                raise OutputExistsError(f"{path} exists; it is never replaced") from None
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return path
