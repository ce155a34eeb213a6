"""Episodes (trajectories) and their on-disk dataset format.

A dataset is a directory with ``episodes.safetensors`` (every array of every episode, concatenated along time,
plus ``episode_ends``) and ``meta.json`` (task, modes, per-episode annotation, success flag, generator and
free-form metadata). No pickle anywhere.

Integrity: ``meta.json`` carries the sha256 of every data file (``checksums``) and of its own content
(``meta_sha256``, over the canonical JSON of the rest), checked by :func:`load_episodes`; a truncated or corrupt
dataset is one :class:`DatasetError` naming the file. Datasets written before checksums existed still load, with
a :class:`DatasetWarning`.
"""

from __future__ import annotations

import hashlib
import json
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from safetensors.numpy import load_file, save_file

from ..atomic import OutputExistsError, atomic_directory, check_output_dir, write_text_atomic

FORMAT = "more-episodes/1"
DATA_FILE = "episodes.safetensors"
META_FILE = "meta.json"
#: the checksums of a dataset written before save_episodes wrote them (``seal_dataset``): beside its files, so that
#: they stay byte-identical (and the dataset's fingerprint in zoo provenance and run records stays the same)
SEAL_FILE = "checksums.json"
SEAL_FORMAT = "more-episodes-checksums/1"


class DatasetError(ValueError):
    """A dataset directory that cannot be trusted: truncated, corrupt, or not matching its checksums."""


class DatasetWarning(UserWarning):
    """A dataset that loads but cannot be verified (it was written without checksums)."""


@dataclass
class Episode:
    """One trajectory: observations and actions of equal length ``T``, the privileged simulator states used by
    geometry labelers, whether the task was completed, and an optional mode annotation."""

    observations: dict[str, np.ndarray]
    actions: np.ndarray
    states: np.ndarray
    success: bool
    annotation: str | None = None
    meta: dict = field(default_factory=dict)

    def __post_init__(self):
        T = len(self.actions)
        for k, v in self.observations.items():
            if len(v) != T:
                raise ValueError(f"observation {k!r} has {len(v)} steps, actions have {T}")
        if len(self.states) != T:
            raise ValueError(f"states have {len(self.states)} steps, actions have {T}")

    def __len__(self) -> int:
        return len(self.actions)


def save_episodes(episodes: list[Episode], path: str | Path, *, task: str, modes: list[str],
                  info: dict | None = None, overwrite: bool = False) -> Path:
    """Write a dataset directory atomically (a temporary directory renamed into place), with checksums.

    An existing non-empty ``path`` is refused (:class:`~more_framework.atomic.OutputExistsError`) unless
    ``overwrite``, in which case it is replaced only once the new dataset is complete."""
    path = Path(path)
    if not episodes:
        raise ValueError("cannot save an empty dataset")
    check_output_dir(path, overwrite)
    keys = sorted(episodes[0].observations)
    arrays = {
        "actions": np.concatenate([e.actions for e in episodes]).astype(np.float32),
        "states": np.concatenate([e.states for e in episodes]).astype(np.float64),
        "episode_ends": np.cumsum([len(e) for e in episodes]).astype(np.int64),
    }
    for k in keys:
        arrays[f"obs.{k}"] = np.ascontiguousarray(np.concatenate([e.observations[k] for e in episodes]))
    meta = {
        "format": FORMAT,
        "task": task,
        "modes": list(modes),
        "observation_keys": keys,
        "episodes": [
            {"success": bool(e.success), "annotation": e.annotation, "length": len(e), "meta": e.meta}
            for e in episodes
        ],
        "info": info or {},
    }
    with atomic_directory(path, replace=overwrite) as tmp:
        save_file(arrays, str(tmp / DATA_FILE))
        meta["checksums"] = {DATA_FILE: sha256_file(tmp / DATA_FILE)}
        meta = json.loads(json.dumps(meta))  # as it reads back (string keys), so that its digest matches
        meta["meta_sha256"] = _meta_digest(meta)
        (tmp / META_FILE).write_text(json.dumps(meta, indent=1))
    return path


def sha256_file(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _meta_digest(meta: dict) -> str:
    """sha256 of the metadata without its own digest, in a canonical JSON form."""
    body = {k: v for k, v in meta.items() if k != "meta_sha256"}
    return hashlib.sha256(json.dumps(body, sort_keys=True, separators=(",", ":")).encode()).hexdigest()


def load_episodes(path: str | Path) -> tuple[list[Episode], dict]:
    """Read a dataset directory written by :func:`save_episodes`; returns ``(episodes, meta)``.

    Its checksums are verified when it has them (a :class:`DatasetWarning` says when it has none); a
    truncated, corrupt or inconsistent dataset is a :class:`DatasetError` naming the file and the problem."""
    path = Path(path)
    if not (path / META_FILE).exists():
        raise FileNotFoundError(f"{path} is not a dataset directory (no {META_FILE})")
    meta = _read_meta(path / META_FILE)
    _verify_checksums(path, meta)
    arrays = _read_arrays(path / DATA_FILE)
    ends = _episode_ends(path, meta, arrays)
    starts = np.concatenate([[0], ends[:-1]]).astype(np.int64)
    try:
        return [Episode(
            observations={k: arrays[f"obs.{k}"][s:e] for k in meta["observation_keys"]},
            actions=arrays["actions"][s:e],
            states=arrays["states"][s:e],
            success=m["success"],
            annotation=m.get("annotation"),
            meta=m.get("meta", {}),
        ) for s, e, m in zip(starts, ends, meta["episodes"])], meta
    except (KeyError, TypeError, AttributeError, ValueError) as e:
        raise DatasetError(f"{path}: inconsistent dataset ({type(e).__name__}: {e}); regenerate it") from None


def _read_meta(file: Path) -> dict:
    try:
        meta = json.loads(file.read_text())
    except (ValueError, UnicodeDecodeError) as e:  # JSONDecodeError is a ValueError
        raise DatasetError(f"{file}: not valid JSON, the file is truncated or corrupt ({e}); regenerate the "
                           "dataset") from None
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        got = meta.get("format") if isinstance(meta, dict) else type(meta).__name__
        raise DatasetError(f"{file}: not a {FORMAT} dataset (format {got!r})")
    missing = [k for k in ("episodes", "observation_keys") if not isinstance(meta.get(k), list)]
    if missing:
        raise DatasetError(f"{file}: corrupt metadata, {' and '.join(missing)} missing or not a list")
    return meta


def _verify_checksums(path: Path, meta: dict) -> None:
    """Check the metadata's own digest and each data file's sha256 (or, for an older dataset, the files' sha256s in
    its ``checksums.json``); warn when the dataset has none."""
    sums = meta.get("checksums")
    if sums is None and "meta_sha256" not in meta:
        if (path / SEAL_FILE).exists():
            _verify_files(path, _read_seal(path / SEAL_FILE), SEAL_FILE)
            return
        warnings.warn(f"{path} has no checksums (written by an older version): it cannot be verified; "
                      f"`more dataset seal {path}` adds them beside its files (which stay unchanged)",
                      DatasetWarning, stacklevel=3)
        return
    if meta.get("meta_sha256") != _meta_digest(meta):
        raise DatasetError(f"{path / META_FILE}: does not match its checksum (meta_sha256): the file was modified or "
                           "is corrupt")
    if not isinstance(sums, dict) or DATA_FILE not in sums:
        raise DatasetError(f"{path / META_FILE}: corrupt metadata, no checksum of {DATA_FILE}")
    _verify_files(path, sums, META_FILE)


def _verify_files(path: Path, sums: dict, listed_in: str) -> None:
    for name, digest in sums.items():
        f = path / name
        if not f.is_file():
            raise DatasetError(f"{f}: missing (the dataset's {listed_in} lists it)")
        if sha256_file(f) != digest:
            raise DatasetError(f"{f}: does not match its sha256 in {listed_in}: the file is truncated, corrupt or "
                               "was modified; regenerate the dataset")


def _read_seal(file: Path) -> dict[str, str]:
    try:
        seal = json.loads(file.read_text())
    except (ValueError, UnicodeDecodeError) as e:
        raise DatasetError(f"{file}: not valid JSON, the file is truncated or corrupt ({e})") from None
    files = seal.get("files") if isinstance(seal, dict) else None
    if not isinstance(seal, dict) or seal.get("format") != SEAL_FORMAT or not isinstance(files, dict) \
            or set(files) != {META_FILE, DATA_FILE} or not all(isinstance(v, str) for v in files.values()):
        raise DatasetError(f"{file}: not a {SEAL_FORMAT} file with the sha256 of {META_FILE} and {DATA_FILE}")
    return files


def seal_dataset(path: str | Path) -> Path:
    """Add checksums to a dataset written without them (before save_episodes wrote them), as ``checksums.json``
    beside its files, which are not changed: every later load verifies them. The dataset is read in full first (a
    corrupt or inconsistent one is a :class:`DatasetError` and nothing is written); a dataset that has checksums, or
    a ``checksums.json`` already, is refused. Returns the path of the file written."""
    path = Path(path)
    if not (path / META_FILE).exists():
        raise FileNotFoundError(f"{path} is not a dataset directory (no {META_FILE})")
    meta = _read_meta(path / META_FILE)
    if "checksums" in meta or "meta_sha256" in meta:
        raise DatasetError(f"{path} has checksums in its {META_FILE} already; nothing to seal")
    if (path / SEAL_FILE).exists():
        raise OutputExistsError(f"{path / SEAL_FILE} exists; it is never replaced")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DatasetWarning)
        load_episodes(path)  # every array read and checked against the metadata before it is vouched for
    files = {META_FILE: sha256_file(path / META_FILE), DATA_FILE: sha256_file(path / DATA_FILE)}
    return write_text_atomic(path / SEAL_FILE, json.dumps({"format": SEAL_FORMAT, "files": files}, indent=1) + "\n")


def _read_arrays(file: Path) -> dict[str, np.ndarray]:
    if not file.is_file():
        raise DatasetError(f"{file}: missing, the dataset is incomplete")
    try:
        return load_file(str(file))
    except Exception as e:  # safetensors raises its own SafetensorError (and others) on a truncated file
        raise DatasetError(f"{file}: unreadable, the file is truncated or corrupt ({type(e).__name__}: {e}); "
                           "regenerate the dataset") from None


def _episode_ends(path: Path, meta: dict, arrays: dict[str, np.ndarray]) -> np.ndarray:
    """The episode boundaries, after checking that the arrays and the metadata agree on every length."""
    file = path / DATA_FILE
    needed = ["episode_ends", "actions", "states"] + [f"obs.{k}" for k in meta["observation_keys"]]
    missing = [k for k in needed if k not in arrays]
    if missing:
        raise DatasetError(f"{file}: corrupt, arrays {missing} are missing")
    ends = arrays["episode_ends"].astype(np.int64)
    total = len(arrays["actions"])
    if ends.ndim != 1 or np.any(np.diff(ends, prepend=0) < 0) or (len(ends) and ends[-1] != total):
        raise DatasetError(f"{file}: corrupt, episode_ends do not partition the {total} steps")
    bad = [k for k in needed[2:] if len(arrays[k]) != total]
    if bad:
        raise DatasetError(f"{file}: corrupt, arrays {bad} do not have {total} steps like actions")
    if len(ends) != len(meta["episodes"]):
        raise DatasetError(f"{path}: {META_FILE} describes {len(meta['episodes'])} episodes, {DATA_FILE} holds "
                           f"{len(ends)}")
    lengths = np.diff(ends, prepend=0)
    for i, (m, n) in enumerate(zip(meta["episodes"], lengths)):
        if isinstance(m, dict) and "length" in m and m["length"] != n:
            raise DatasetError(f"{path}: episode {i} has {n} steps in {DATA_FILE} but {m['length']} in {META_FILE}")
    return ends
