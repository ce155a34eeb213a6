"""The zoo: a directory of versioned policy checkpoints with provenance and checksums.

Layout of a store root::

    <root>/<namespace>/<name>/v<N>/
        config.json          # enough to rebuild the policy (backbone-specific)
        model.safetensors    # weights (never pickle)
        provenance.json      # kind, backbone, parent entry, spec, data and code fingerprints, metrics, time
        MANIFEST.json        # sha256 of every other file; written last

A reference is ``<namespace>/<name>`` (latest version) or ``<namespace>/<name>@<N>``; it can never resolve
outside the store. Publishing writes into a hidden staging directory inside the store and renames it into place
only when complete, so an interrupted run leaves no partial entry. Loading verifies every checksum.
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

from ..atomic import atomic_directory

_REF = re.compile(r"^(?P<ns>[A-Za-z0-9_.\-]+)/(?P<name>[A-Za-z0-9_.+\-]+)(@(?P<ver>\d+))?$")
MANIFEST = "MANIFEST.json"
PROVENANCE = "provenance.json"
#: evaluations of ``<ns>/<name>/v<N>`` live in ``<ns>/<name>/evaluations/v<N>/<id>.json``, beside the entry
EVALUATIONS = "evaluations"
_EVAL_ID = re.compile(r"^[A-Za-z0-9_.\-]+$")


class ZooError(LookupError):
    pass


class ZooIntegrityError(ZooError):
    """A file of an entry does not match its manifest (corrupted or tampered with)."""


def sha256_file(path: Path, chunk: int = 1 << 20) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while True:
            b = f.read(chunk)
            if not b:
                break
            h.update(b)
    return h.hexdigest()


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

    def resolve(self, ref: str, verify: bool = True) -> ZooEntry:
        ns, name, ver = parse_ref(ref)
        versions = self._versions(ns, name)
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
        mpath = entry.path / MANIFEST
        if not mpath.exists():
            raise ZooIntegrityError(f"{entry.ref}: no {MANIFEST}")
        files = json.loads(mpath.read_text())["files"]
        bad = []
        for fname, digest in files.items():
            f = entry.path / fname
            if not f.exists():
                bad.append(f"{fname} (missing)")
            elif sha256_file(f) != digest:
                bad.append(f"{fname} (checksum mismatch)")
        extra = sorted(p.name for p in entry.path.iterdir() if p.is_file() and p.name != MANIFEST
                       and p.name not in files)
        bad += [f"{x} (not in manifest)" for x in extra]
        if bad:
            raise ZooIntegrityError(f"{entry.ref} in {self.root} failed verification: {', '.join(bad)}")

    def list(self) -> list[ZooEntry]:
        out = []
        if not self.root.is_dir():
            return out
        for ns in sorted(p for p in self.root.iterdir() if p.is_dir() and not p.name.startswith(".")):
            for name in sorted(p for p in ns.iterdir() if p.is_dir() and not p.name.startswith(".")):
                for v in self._versions(ns.name, name.name):
                    out.append(ZooEntry(f"{ns.name}/{name.name}@{v}", name / f"v{v}", v))
        return out

    # ---------------------------------------------------------------------------------------------- writing
    def publish(self, name: str, write: Callable[[Path], object], provenance: dict) -> ZooEntry:
        """Create a new version of ``name`` (``ns/name``). ``write(dir)`` writes the checkpoint files into a
        staging directory; provenance and manifest are added, then the directory is renamed into place."""
        ns, nm, ver = parse_ref(name)
        if ver is not None:
            raise ZooError("publish takes a name without a version; versions are assigned by the store")
        self.root.mkdir(parents=True, exist_ok=True)
        staging = Path(tempfile.mkdtemp(prefix=".staging-", dir=self.root))
        try:
            write(staging)
            prov = dict(provenance)
            prov.setdefault("created", time.strftime("%Y-%m-%dT%H:%M:%S%z"))
            (staging / PROVENANCE).write_text(json.dumps(prov, indent=2, default=str))
            files = {p.name: sha256_file(p) for p in sorted(staging.iterdir()) if p.is_file()}
            (staging / MANIFEST).write_text(json.dumps({"format": "more-zoo/1", "files": files}, indent=2))
            parent = self.root / ns / nm
            parent.mkdir(parents=True, exist_ok=True)
            while True:
                version = (self._versions(ns, nm) or [0])[-1] + 1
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
        fd, tmp = tempfile.mkstemp(prefix=f".{eval_id}.", dir=d)
        try:
            with os.fdopen(fd, "w") as f:
                f.write(json.dumps(doc, indent=1, sort_keys=True, default=float) + "\n")
            os.chmod(tmp, 0o644)  # a shared zoo is read by others
            os.link(tmp, path)  # atomic, and fails if that evaluation exists
        except FileExistsError:
            raise ZooError(f"{entry.ref} already has an evaluation {eval_id!r} ({path}); evaluations are never "
                           "replaced") from None
        finally:
            if os.path.exists(tmp):
                os.unlink(tmp)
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

    def fetch(self, ref: str, dest: str | Path) -> Path:
        """Export a verified entry to ``dest`` (a new directory): the checkpoint, its provenance and manifest."""
        entry = self.resolve(ref, verify=True)
        dest = Path(dest)
        if dest.exists() and any(dest.iterdir()):
            raise ZooError(f"{dest} exists and is not empty")
        with atomic_directory(dest) as tmp:
            for f in entry.path.iterdir():
                if f.is_file():
                    shutil.copy2(f, tmp / f.name)
            self.verify(ZooEntry(entry.ref, tmp, entry.version))
        return dest
