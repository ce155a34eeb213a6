"""The zoo: a directory of versioned policy checkpoints with provenance and checksums.

Layout of a store root::

    <root>/<namespace>/<name>/v<N>/
        config.json          # enough to rebuild the policy (backbone-specific)
        model.safetensors    # weights (never pickle)
        provenance.json      # kind, backbone, parent entry, spec, data and code fingerprints, metrics, time
        MANIFEST.json        # sha256 of every other file; written last
    <root>/<namespace>/<name>/evaluations/v<N>/<id>.json   # `more zoo evaluate` results, checksummed
    <root>/<namespace>/<name>/removed/v<N>.json           # what `more zoo remove` deleted (numbers never reused)

A reference is ``<namespace>/<name>`` (latest version) or ``<namespace>/<name>@<N>``; it can never resolve
outside the store. Publishing writes into a hidden staging directory inside the store and renames it into place
only when complete, so an interrupted run leaves no partial entry. Loading verifies every checksum, and every file
under an entry must be in its manifest (a subdirectory or an extra file is a verification failure).
:meth:`ZooStore.check` checks a whole store without raising (what ``more zoo list`` shows). A name keeps one
``kind``: publishing an edited policy under a base policy's name would shadow it for every ``zoo:ns/name``
reference, so the store refuses it.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import shutil
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from ..atomic import OutputExistsError, atomic_directory, finish_tree, make_readable_dir, write_text_atomic

_REF = re.compile(r"^(?P<ns>[A-Za-z0-9_.\-]+)/(?P<name>[A-Za-z0-9_.+\-]+)(@(?P<ver>\d+))?$")
MANIFEST = "MANIFEST.json"
MANIFEST_FORMAT = "more-zoo/1"
PROVENANCE = "provenance.json"
#: evaluations of ``<ns>/<name>/v<N>`` live in ``<ns>/<name>/evaluations/v<N>/<id>.json``, beside the entry
EVALUATIONS = "evaluations"
_EVAL_ID = re.compile(r"^[A-Za-z0-9_.\-]+$")
#: a removed version ``<ns>/<name>/v<N>`` leaves ``<ns>/<name>/removed/v<N>.json`` (what it was, and when), so that
#: its number is never given to other weights
REMOVED = "removed"


class ZooError(LookupError):
    pass


class ZooIntegrityError(ZooError):
    """A file of an entry does not match its manifest (corrupted or tampered with). ``problems`` lists each
    finding (``"model.safetensors (checksum mismatch)"``)."""

    def __init__(self, message: str, problems: list[str] | None = None):
        super().__init__(message)
        self.problems = problems or [message]


def sha256_file(path: Path, chunk: int = 1 << 20) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while True:
            b = f.read(chunk)
            if not b:
                break
            h.update(b)
    return h.hexdigest()


def manifest_text(files: dict[str, str]) -> str:
    """The MANIFEST.json that :meth:`ZooStore.publish` writes for ``files`` (name -> sha256)."""
    return json.dumps({"format": MANIFEST_FORMAT, "files": files}, indent=2)


def directory_files(path: Path) -> dict[str, str]:
    """sha256 of every file under ``path`` (POSIX names relative to it), MANIFEST.json excluded."""
    out = {}
    for p in sorted(path.rglob("*")):
        rel = p.relative_to(path).as_posix()
        if p.is_file() and rel != MANIFEST:
            out[rel] = sha256_file(p)
    return out


def directory_digest(path: Path) -> str:
    """The fingerprint of a checkpoint directory without a manifest: the digest a zoo entry holding exactly these
    files would have (sha256 of the manifest :meth:`ZooStore.publish` would write for them)."""
    return hashlib.sha256(manifest_text(directory_files(path)).encode()).hexdigest()


def read_manifest(path: Path, label: str) -> dict[str, str]:
    """The ``files`` mapping (name -> sha256) of ``path/MANIFEST.json``; ZooIntegrityError if it is missing,
    not JSON, or has no such mapping."""
    mpath = path / MANIFEST
    if not mpath.is_file():
        raise ZooIntegrityError(f"{label}: no {MANIFEST}", [f"no {MANIFEST}"])
    try:
        doc = json.loads(mpath.read_text())
    except (OSError, ValueError) as e:
        raise ZooIntegrityError(f"{label}: {MANIFEST} is unreadable ({e})", [f"{MANIFEST} unreadable"]) from None
    files = doc.get("files") if isinstance(doc, dict) else None
    if not isinstance(files, dict) or not all(isinstance(k, str) and isinstance(v, str) for k, v in files.items()):
        raise ZooIntegrityError(f"{label}: {MANIFEST} has no 'files' mapping of file name -> sha256",
                                [f"{MANIFEST} without 'files'"])
    return files


def _listed_problems(path: Path, files: dict[str, str]) -> list[str]:
    """What is wrong with the files a manifest lists: bad names, missing files, symlinks, checksum mismatches."""
    bad = []
    for fname, digest in files.items():
        if not fname or "/" in fname or "\\" in fname or fname in (".", "..", MANIFEST):
            bad.append(f"{fname!r} (not a plain file name)")
        elif (path / fname).is_symlink():
            bad.append(f"{fname} (a symlink)")
        elif not (path / fname).is_file():
            bad.append(f"{fname} (missing)")
        elif sha256_file(path / fname) != digest:
            bad.append(f"{fname} (checksum mismatch)")
    return bad


def _unlisted_problems(path: Path, files: dict[str, str]) -> list[str]:
    """Everything under ``path`` the manifest does not list: extra files, symlinks and subdirectories (an entry
    holds plain files only, so nothing can hide below it)."""
    bad = []
    for p in sorted(path.iterdir()):
        if p.is_symlink():
            if p.name not in files:
                bad.append(f"{p.name} (a symlink, not in manifest)")
        elif p.is_dir():
            n = sum(1 for q in p.rglob("*") if not q.is_dir())
            bad.append(f"{p.name}/ (a subdirectory with {n} file(s); entries hold plain files only)")
        elif p.name != MANIFEST and p.name not in files:
            bad.append(f"{p.name} (not in manifest)")
    return bad


def verify_directory(path: Path, label: str) -> str:
    """Check every file under ``path`` against its MANIFEST.json; return the digest (sha256 of the manifest).
    Raises ZooIntegrityError naming each problem. Used for zoo entries and for any checkpoint directory that
    carries a manifest (e.g. one exported by ``more zoo fetch``)."""
    files = read_manifest(path, label)
    bad = _listed_problems(path, files) + _unlisted_problems(path, files)
    if bad:
        raise ZooIntegrityError(f"{label} failed verification: {', '.join(bad)}", bad)
    return sha256_file(path / MANIFEST)


def read_provenance(path: Path) -> dict:
    """``path/provenance.json`` as a dict ({} when there is none); ZooIntegrityError if it is not a JSON
    object."""
    p = path / PROVENANCE
    if not p.exists():
        return {}
    try:
        doc = json.loads(p.read_text())
    except (OSError, ValueError) as e:
        raise ZooIntegrityError(f"{p} is not valid JSON ({e})", [f"{PROVENANCE} is not valid JSON"]) from None
    if not isinstance(doc, dict):
        raise ZooIntegrityError(f"{p} is not a JSON object", [f"{PROVENANCE} is not a JSON object"])
    return doc


@dataclass(frozen=True)
class EntryCheck:
    """The result of checking one entry: ``ok``, or ``problem`` saying what is wrong. ``provenance`` is what the
    entry's provenance.json says ({} if unreadable); trust it only when ``ok``."""

    entry: ZooEntry
    ok: bool
    problem: str | None
    provenance: dict


@dataclass(frozen=True)
class ZooEntry:
    ref: str          # fully qualified: ns/name@N
    path: Path
    version: int

    @property
    def provenance(self) -> dict:
        p = self.path / PROVENANCE
        return json.loads(p.read_text()) if p.exists() else {}

    @property
    def manifest(self) -> dict:
        return json.loads((self.path / MANIFEST).read_text())

    @property
    def digest(self) -> str:
        """sha256 of the manifest: one fingerprint for the whole entry."""
        return sha256_file(self.path / MANIFEST)


def parse_ref(ref: str) -> tuple[str, str, int | None]:
    if ref.startswith("zoo:"):
        ref = ref[4:]
    m = _REF.match(ref)
    if not m or ".." in ref:
        raise ZooError(f"bad zoo reference {ref!r}; expected '<namespace>/<name>' or '<namespace>/<name>@<N>'")
    return m["ns"], m["name"], int(m["ver"]) if m["ver"] else None


class ZooStore:
    def __init__(self, root: str | Path):
        self.root = Path(root).resolve()

    # ---------------------------------------------------------------------------------------------- reading
    def _versions(self, ns: str, name: str) -> list[int]:
        d = self.root / ns / name
        if not d.is_dir():
            return []
        return sorted(int(p.name[1:]) for p in d.iterdir() if p.is_dir() and re.fullmatch(r"v\d+", p.name))

    def _removed(self, ns: str, name: str) -> list[int]:
        d = self.root / ns / name / REMOVED
        return sorted(int(p.stem[1:]) for p in d.glob("v*.json") if re.fullmatch(r"v\d+", p.stem)) \
            if d.is_dir() else []

    def resolve(self, ref: str, verify: bool = True) -> ZooEntry:
        ns, name, ver = parse_ref(ref)
        versions = self._versions(ns, name)
        if ver is not None and ver not in versions and ver in self._removed(ns, name):
            raise ZooError(f"{ns}/{name}@{ver} was removed (more zoo remove; see "
                           f"{self.root / ns / name / REMOVED / f'v{ver}.json'}); versions: {versions}")
        if not versions:
            known = ", ".join(e.ref.split("@")[0] for e in self.list()) or "none"
            raise ZooError(f"no zoo entry {ns}/{name} in {self.root}; entries: {known}")
        if ver is None:
            ver = versions[-1]
        elif ver not in versions:
            raise ZooError(f"{ns}/{name} has no version {ver}; versions: {versions}")
        path = (self.root / ns / name / f"v{ver}").resolve()
        if self.root not in path.parents:
            raise ZooError(f"reference {ref!r} resolves outside the store")
        entry = ZooEntry(f"{ns}/{name}@{ver}", path, ver)
        if verify:
            self.verify(entry)
        return entry

    def verify(self, entry: ZooEntry) -> None:
        """Every file under the entry matches its manifest, and nothing else is there (ZooIntegrityError)."""
        verify_directory(entry.path, f"{entry.ref} in {self.root}")

    def list(self) -> list[ZooEntry]:
        out = []
        if not self.root.is_dir():
            return out
        for ns in sorted(p for p in self.root.iterdir() if p.is_dir() and not p.name.startswith(".")):
            for name in sorted(p for p in ns.iterdir() if p.is_dir() and not p.name.startswith(".")):
                for v in self._versions(ns.name, name.name):
                    out.append(ZooEntry(f"{ns.name}/{name.name}@{v}", name / f"v{v}", v))
        return out

    def check(self) -> list[EntryCheck]:
        """Check every entry without raising: its files against its manifest, its provenance.json, and that the
        parent it names (when that parent is in this store) still has the digest the entry recorded. One bad
        entry never hides the others."""
        digests: dict[str, str | None] = {}
        return [self._check_entry(e, digests) for e in self.list()]

    def _check_entry(self, entry: ZooEntry, digests: dict[str, str | None]) -> EntryCheck:
        prov: dict = {}
        try:
            self.verify(entry)
            prov = read_provenance(entry.path)
            problem = self._parent_problem(prov.get("parent"), digests)
        except ZooIntegrityError as e:
            problem = "; ".join(e.problems)
            prov = _provenance_or_empty(entry.path)
        except (ZooError, OSError, ValueError) as e:
            problem = str(e)
        return EntryCheck(entry, problem is None, problem, prov)

    def _parent_problem(self, parent, digests: dict[str, str | None]) -> str | None:
        """Why the recorded parent no longer matches (None if it does, or if the parent is not a reference into
        this store: a directory checkpoint, or an entry of another zoo)."""
        if not isinstance(parent, dict) or not isinstance(parent.get("ref"), str):
            return None
        ref, recorded = parent["ref"], parent.get("digest")
        try:
            parse_ref(ref)
            pentry = self.resolve(ref, verify=False)
        except ZooError:
            return None
        if pentry.ref not in digests:
            mpath = pentry.path / MANIFEST
            digests[pentry.ref] = sha256_file(mpath) if mpath.is_file() else None
        current = digests[pentry.ref]
        if current is None:
            return f"parent {pentry.ref} has no {MANIFEST}"
        if recorded != current:
            return (f"parent {pentry.ref} changed since this entry was made (recorded parent.digest "
                    f"{str(recorded)[:12]}..., current {current[:12]}...)")
        return None

    def kinds(self, name: str) -> dict[int, str | None]:
        """The ``kind`` of every version of ``name`` (``ns/name``), read from provenance.json (``"unreadable"``
        when it cannot be read)."""
        ns, nm, _ = parse_ref(name)
        out: dict[int, str | None] = {}
        for v in self._versions(ns, nm):
            try:
                out[v] = read_provenance(self.root / ns / nm / f"v{v}").get("kind")
            except ZooError:
                out[v] = "unreadable"
        return out

    def check_kind(self, name: str, kind: str | None) -> None:
        """Refuse (ZooError) a new version of ``name`` whose kind differs from its existing versions': every
        ``zoo:ns/name`` reference without a version would silently load it instead of what it meant."""
        ns, nm, _ = parse_ref(name)
        other = {v: k for v, k in self.kinds(name).items() if k != kind}
        if other:
            theirs = ", ".join(sorted({repr(k) for k in other.values()}))
            raise ZooError(f"{ns}/{nm} in {self.root} holds {theirs} entries (versions {sorted(other)}); "
                           f"publishing an entry of kind {kind!r} under that name would shadow them for every "
                           f"'zoo:{ns}/{nm}' reference. Choose another publish.name (e.g. '{ns}/{nm}-{kind}')")

    def check_writable(self) -> None:
        """Refuse (ZooError) a root that cannot be created or written: its nearest existing ancestor must be a
        writable directory. Checked before any work by commands that will publish."""
        p = self.root
        while not p.exists() and p != p.parent:
            p = p.parent
        if not p.is_dir():
            raise ZooError(f"zoo root {self.root} cannot be created: {p} is not a directory")
        if not os.access(p, os.W_OK | os.X_OK):
            raise ZooError(f"zoo root {self.root} is not writable ({p} does not allow writing)")

    # ---------------------------------------------------------------------------------------------- writing
    def publish(self, name: str, write: Callable[[Path], object], provenance: dict) -> ZooEntry:
        """Create a new version of ``name`` (``ns/name``). ``write(dir)`` writes the checkpoint files into a
        staging directory; provenance and manifest are added, then the directory is renamed into place."""
        ns, nm, ver = parse_ref(name)
        if ver is not None:
            raise ZooError("publish takes a name without a version; versions are assigned by the store")
        self.check_kind(name, provenance.get("kind"))
        self.check_writable()
        self.root.mkdir(parents=True, exist_ok=True)
        staging = Path(tempfile.mkdtemp(prefix=".staging-", dir=self.root))
        try:
            make_readable_dir(staging)
            write(staging)
            subdirs = sorted(p.name for p in staging.iterdir() if p.is_dir())
            if subdirs:
                raise ZooError(f"the checkpoint writer made subdirectories {subdirs}; zoo entries hold plain files "
                               "only")
            prov = dict(provenance)
            prov.setdefault("created", time.strftime("%Y-%m-%dT%H:%M:%S%z"))
            (staging / PROVENANCE).write_text(json.dumps(prov, indent=2, default=str))
            files = {p.name: sha256_file(p) for p in sorted(staging.iterdir()) if p.is_file()}
            (staging / MANIFEST).write_text(manifest_text(files))
            finish_tree(staging)  # readable by others whatever the writer made (safetensors writes 0600 files)
            parent = self.root / ns / nm
            parent.mkdir(parents=True, exist_ok=True)
            while True:
                version = max([0, *self._versions(ns, nm), *self._removed(ns, nm)]) + 1  # removed ones too
                try:
                    os.rename(staging, parent / f"v{version}")  # atomic; fails if another run took it
                    break
                except OSError:
                    if not (parent / f"v{version}").exists():
                        raise
        except BaseException:
            shutil.rmtree(staging, ignore_errors=True)
            raise
        return ZooEntry(f"{ns}/{nm}@{version}", parent / f"v{version}", version)

    # ------------------------------------------------------------------------------------------ evaluations
    def add_evaluation(self, entry: ZooEntry, eval_id: str, evaluation: dict) -> Path:
        """Record an evaluation of ``entry`` as a new checksummed file beside it; the entry itself (and so its
        digest, which children name as their parent's) is never touched. An evaluation of that id is never
        replaced: evaluate with other settings, or under another id."""
        if not _EVAL_ID.match(eval_id) or ".." in eval_id:
            raise ZooError(f"bad evaluation id {eval_id!r}")
        ns, name, _ = parse_ref(entry.ref)
        d = self.root / ns / name / EVALUATIONS / f"v{entry.version}"
        d.mkdir(parents=True, exist_ok=True)
        body = {"entry": entry.ref, "entry_digest": entry.digest, "id": eval_id, "evaluation": evaluation}
        text = json.dumps(body, indent=1, sort_keys=True, default=float)
        doc = {**body, "sha256": hashlib.sha256(text.encode()).hexdigest()}
        path = d / f"{eval_id}.json"
        try:  # linked into place: atomic, and fails if that evaluation exists
            write_text_atomic(path, json.dumps(doc, indent=1, sort_keys=True, default=float) + "\n")
        except OutputExistsError:
            raise ZooError(f"{entry.ref} already has an evaluation {eval_id!r} ({path}); evaluations are never "
                           "replaced") from None
        return path

    def evaluations(self, entry: ZooEntry) -> list[dict]:
        """Every evaluation of ``entry``, each checked: ``ok`` is False (with ``problem``) when its checksum does
        not match its content or it evaluated other weights than the entry's current ones."""
        ns, name, _ = parse_ref(entry.ref)
        d = self.root / ns / name / EVALUATIONS / f"v{entry.version}"
        out = []
        for f in sorted(d.glob("*.json")) if d.is_dir() else []:
            try:
                doc = json.loads(f.read_text())
                body = {k: doc[k] for k in ("entry", "entry_digest", "id", "evaluation")}
                text = json.dumps(body, indent=1, sort_keys=True, default=float)
                problem = None
                if hashlib.sha256(text.encode()).hexdigest() != doc.get("sha256"):
                    problem = "checksum mismatch"
                elif body["entry_digest"] != entry.digest:
                    problem = "evaluated other weights (entry digest differs)"
                out.append({**body, "path": str(f), "ok": problem is None, "problem": problem})
            except (OSError, ValueError, KeyError, TypeError) as e:
                out.append({"id": f.stem, "path": str(f), "ok": False, "problem": f"unreadable ({e})"})
        return out

    # -------------------------------------------------------------------------------------------- removing
    def dependents(self, entry: ZooEntry) -> list[str]:
        """The entries of this store whose provenance names ``entry`` as their parent."""
        out = []
        for other in self.list():
            if other.path == entry.path:
                continue
            try:
                parent = read_provenance(other.path).get("parent")
            except ZooError:
                continue
            ref = parent.get("ref") if isinstance(parent, dict) else None
            try:
                if isinstance(ref, str) and self.resolve(ref, verify=False).path == entry.path:
                    out.append(other.ref)
            except ZooError:
                continue
        return out

    def removal(self, ref: str) -> tuple[ZooEntry, list[Path]]:
        """What :meth:`remove` would delete for ``ref``: the entry and its files, then its evaluations. The
        reference must name a version (``ns/name@N``); ZooError when it does not, when there is no such entry, or
        when another entry names it as its parent (removing it would leave that one's lineage unverifiable)."""
        ns, name, ver = parse_ref(ref)
        if ver is None:
            raise ZooError(f"name the version to remove ({ns}/{name}@N; versions: {self._versions(ns, name)}): "
                           "a reference without one means whichever is latest")
        entry = self.resolve(ref, verify=False)  # a corrupted entry can be removed too
        children = self.dependents(entry)
        if children:
            raise ZooError(f"{entry.ref} is the parent of {', '.join(children)}; remove those first")
        evals = self.root / ns / name / EVALUATIONS / f"v{ver}"
        files = sorted(p for p in entry.path.rglob("*") if not p.is_dir())
        files += sorted(p for p in evals.rglob("*") if not p.is_dir()) if evals.is_dir() else []
        return entry, files

    def remove(self, ref: str) -> list[Path]:
        """Delete one version of an entry and its evaluations (:meth:`removal` says what, and what is refused);
        -> the files deleted. Both directories are first renamed into one hidden ``.removing-*`` directory of
        the store, so an interruption leaves the entry whole or gone, never part of it (a leftover
        ``.removing-*`` holds only what was being deleted). A note of what was removed stays in
        ``<ns>/<name>/removed/v<N>.json``: the number is never given to another entry, and a reference to it says
        it was removed."""
        entry, files = self.removal(ref)
        ns, name, _ = parse_ref(entry.ref)
        evals = self.root / ns / name / EVALUATIONS / f"v{entry.version}"
        manifest = entry.path / MANIFEST
        tomb = {"ref": entry.ref, "digest": sha256_file(manifest) if manifest.is_file() else None,
                "removed": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
                "files": [f.relative_to(self.root).as_posix() for f in files]}
        (self.root / ns / name / REMOVED).mkdir(exist_ok=True)
        write_text_atomic(self.root / ns / name / REMOVED / f"v{entry.version}.json", json.dumps(tomb, indent=1) + "\n",
                          replace=True)  # first: a retried removal rewrites it
        trash = Path(tempfile.mkdtemp(prefix=".removing-", dir=self.root))
        try:
            os.rename(entry.path, trash / "entry")
        except BaseException:
            trash.rmdir()  # nothing was moved: the entry is whole
            raise
        if evals.is_dir():
            os.rename(evals, trash / "evaluations")
        shutil.rmtree(trash)
        try:
            evals.parent.rmdir()  # only when empty
        except OSError:
            pass
        return files

    def fetch(self, ref: str, dest: str | Path) -> Path:
        """Export a verified entry to ``dest`` (a new or empty directory): the checkpoint, its provenance and
        manifest, so that the copy verifies on its own."""
        entry = self.resolve(ref, verify=True)
        dest = _fetch_target(Path(dest))
        try:
            with atomic_directory(dest) as tmp:
                for f in entry.path.iterdir():
                    if f.is_file():
                        shutil.copy2(f, tmp / f.name)
                self.verify(ZooEntry(entry.ref, tmp, entry.version))
        except OSError as e:
            raise ZooError(f"cannot export {entry.ref} to {dest}: {e.strerror or e}") from None
        return dest


def default_store(root: str | Path | None = None) -> ZooStore:
    """The store a command uses: ``root`` when given, else ``$MORE_ZOO``, else ``./zoo`` (a relative path found
    from the working directory, else from the project root)."""
    from ..resolve import find_path

    return ZooStore(find_path(root or os.environ.get("MORE_ZOO", "zoo")))


def _fetch_target(dest: Path) -> Path:
    """``dest`` if it can receive an export: not a symlink, not a file, empty if it exists (ZooError)."""
    if dest.is_symlink():
        raise ZooError(f"{dest} is a symlink; give the path of a new directory to export into")
    if dest.exists() and not dest.is_dir():
        raise ZooError(f"{dest} exists and is not a directory; give the path of a new directory to export into")
    if dest.exists() and any(dest.iterdir()):
        raise ZooError(f"{dest} exists and is not empty")
    parent = next((p for p in dest.absolute().parents if p.exists()), None)
    if parent is not None and not parent.is_dir():
        raise ZooError(f"cannot export into {dest}: {parent} is not a directory")
    return dest


def _provenance_or_empty(path: Path) -> dict:
    """provenance.json of an entry that failed verification, for display marked as unverified ({} if
    unreadable)."""
    try:
        return read_provenance(path)
    except ZooError:
        return {}
