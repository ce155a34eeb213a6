"""The on-disk layout of a local LeRobotDataset (codebase versions v2.0/v2.1 and v3.0), read with pyarrow.

Both keep ``meta/info.json`` (fps, features, path templates). They differ in where episodes live:

* **v2.x**: one parquet file per episode (``data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet``),
  one mp4 per episode and camera, episode metadata in ``meta/episodes.jsonl``, tasks in ``meta/tasks.jsonl``;
* **v3.0**: many episodes per parquet and mp4 file (``data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet``);
  ``meta/episodes/*/*.parquet`` says, per episode, which files and which rows (``dataset_from_index``..) or video
  times (``videos/{key}/from_timestamp``) hold it; tasks in ``meta/tasks.parquet``.

:func:`open_layout` reads only the metadata; :func:`read_columns` reads an episode's rows of the data columns asked
for.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

#: LeRobot's own per-frame columns, not observations
BOOKKEEPING = ("timestamp", "frame_index", "episode_index", "index", "task_index")


class LeRobotFormatError(ValueError):
    """A directory that is not a LeRobotDataset this reader understands, or whose files disagree."""


@dataclass
class EpisodeLocation:
    index: int
    length: int
    tasks: list[str]
    data_file: Path
    rows: tuple[int, int] | None          # v3.0: global row range [from, to) in the file; v2.x: the whole file
    videos: dict[str, tuple[Path, float]]  # camera feature -> (mp4 file, time of the episode's first frame)
    columns: dict = field(default_factory=dict)  # the episode metadata's own columns (episode-level values)


@dataclass
class Layout:
    root: Path
    version: str
    fps: float
    features: dict[str, dict]
    episodes: list[EpisodeLocation]
    tasks: dict[int, str]

    def feature_shape(self, name: str) -> tuple[int, ...]:
        return tuple(int(n) for n in self.features[name]["shape"])

    def is_camera(self, name: str) -> bool:
        return self.features[name]["dtype"] in ("video", "image")

    def data_features(self) -> list[str]:
        return [k for k in self.features if k not in BOOKKEEPING]


def open_layout(root: str | Path) -> Layout:
    """The metadata of the LeRobotDataset at ``root`` (no frame is read)."""
    root = Path(root)
    info_file = root / "meta" / "info.json"
    if not info_file.is_file():
        raise LeRobotFormatError(f"{root} is not a LeRobotDataset root (no meta/info.json)")
    try:
        info = json.loads(info_file.read_text())
    except ValueError as e:
        raise LeRobotFormatError(f"{info_file}: not valid JSON ({e})") from None
    version = str(info.get("codebase_version", ""))
    for key in ("fps", "features", "data_path"):
        if key not in info:
            raise LeRobotFormatError(f"{info_file}: no {key!r}; is this a LeRobotDataset (v2.x or v3.0)?")
    if version.startswith("v2."):
        episodes, tasks = _v2_episodes(root, info)
    elif version.startswith("v3."):
        episodes, tasks = _v3_episodes(root, info)
    else:
        raise LeRobotFormatError(f"{info_file}: codebase_version {version!r} is not supported (v2.0, v2.1 and v3.0 "
                                 "are); convert it with LeRobot's conversion scripts")
    return Layout(root, version, float(info["fps"]), dict(info["features"]), episodes, tasks)


def _read_jsonl(file: Path) -> list[dict]:
    if not file.is_file():
        raise LeRobotFormatError(f"{file}: missing")
    try:
        return [json.loads(line) for line in file.read_text().splitlines() if line.strip()]
    except ValueError as e:
        raise LeRobotFormatError(f"{file}: not valid JSON lines ({e})") from None


def _v2_episodes(root: Path, info: dict) -> tuple[list[EpisodeLocation], dict[int, str]]:
    tasks = {int(t["task_index"]): t["task"] for t in _read_jsonl(root / "meta" / "tasks.jsonl")}
    chunks = int(info.get("chunks_size", 1000))
    cams = [k for k, f in info["features"].items() if f["dtype"] == "video"]
    out = []
    for m in _read_jsonl(root / "meta" / "episodes.jsonl"):
        e = int(m["episode_index"])
        fmt = {"episode_chunk": e // chunks, "episode_index": e}
        videos = {k: (root / info["video_path"].format(video_key=k, **fmt), 0.0) for k in cams}
        out.append(EpisodeLocation(e, int(m["length"]), list(m.get("tasks", [])), root / info["data_path"].format(**fmt),
                                   None, videos, {k: v for k, v in m.items() if k not in ("episode_index", "length")}))
    return sorted(out, key=lambda x: x.index), tasks


def _v3_episodes(root: Path, info: dict) -> tuple[list[EpisodeLocation], dict[int, str]]:
    import pyarrow.parquet as pq

    files = sorted((root / "meta" / "episodes").glob("*/*.parquet"))
    if not files:
        raise LeRobotFormatError(f"{root / 'meta' / 'episodes'}: no episode metadata (*/*.parquet)")
    tasks_file = root / "meta" / "tasks.parquet"
    if not tasks_file.is_file():
        raise LeRobotFormatError(f"{tasks_file}: missing")
    t = pq.read_table(tasks_file).to_pydict()
    names = t.get("task", t.get("__index_level_0__"))  # the task text is the table's pandas index
    if names is None:
        raise LeRobotFormatError(f"{tasks_file}: no task column")
    tasks = {int(i): s for i, s in zip(t["task_index"], names)}
    cams = [k for k, f in info["features"].items() if f["dtype"] == "video"]
    out = []
    for f in files:
        schema = pq.read_schema(f)
        cols = [c for c in schema.names if not c.startswith("stats/")]  # per-episode statistics are not needed
        for m in pq.read_table(f, columns=cols).to_pylist():
            fmt = {"chunk_index": m["data/chunk_index"], "file_index": m["data/file_index"]}
            videos = {}
            for k in cams:
                vfmt = {"chunk_index": m[f"videos/{k}/chunk_index"], "file_index": m[f"videos/{k}/file_index"]}
                videos[k] = (root / info["video_path"].format(video_key=k, **vfmt), float(m[f"videos/{k}/from_timestamp"]))
            own = {k: v for k, v in m.items() if "/" not in k and k not in ("episode_index", "length", "tasks",
                                                                            "dataset_from_index", "dataset_to_index")}
            out.append(EpisodeLocation(int(m["episode_index"]), int(m["length"]), list(m.get("tasks") or []),
                                       root / info["data_path"].format(**fmt),
                                       (int(m["dataset_from_index"]), int(m["dataset_to_index"])), videos, own))
    return sorted(out, key=lambda x: x.index), tasks


def read_columns(layout: Layout, ep: EpisodeLocation, columns: list[str]) -> dict[str, list | np.ndarray]:
    """The episode's rows of ``columns`` (numeric features as arrays, image structs as lists of dicts), in frame
    order, checked against the episode's length."""
    import pyarrow.compute as pc
    import pyarrow.parquet as pq

    if not ep.data_file.is_file():
        raise LeRobotFormatError(f"{ep.data_file}: missing (episode {ep.index})")
    want = list(dict.fromkeys([*columns, "frame_index", "index", "episode_index"]))
    table = pq.read_table(ep.data_file, columns=want)
    if ep.rows is not None:
        table = table.filter(pc.equal(table["episode_index"], ep.index))
    table = table.sort_by("frame_index")
    if table.num_rows != ep.length:
        raise LeRobotFormatError(f"{ep.data_file}: episode {ep.index} has {table.num_rows} rows, its metadata says "
                                 f"{ep.length}")
    out: dict[str, list | np.ndarray] = {}
    for c in columns:
        feat = layout.features.get(c, {})
        col = table[c]
        if feat.get("dtype") in ("image", "video") or feat.get("dtype") == "string":
            out[c] = col.to_pylist()
        else:
            out[c] = _numeric(col)
    return out


def _numeric(col) -> np.ndarray:
    """A numeric column as ``(rows,)`` or ``(rows, *shape)``, without going through Python objects."""
    import pyarrow as pa

    arr = col.combine_chunks()
    if pa.types.is_list(arr.type) or pa.types.is_fixed_size_list(arr.type) or pa.types.is_large_list(arr.type):
        flat = arr.flatten()
        inner = _numeric(pa.chunked_array([flat])) if len(flat) else np.zeros(0)
        return inner.reshape(len(arr), -1, *inner.shape[1:]) if len(arr) else inner
    return arr.to_numpy(zero_copy_only=False)


def describe(layout: Layout) -> dict:
    """What a spec author needs to know of a dataset: layout, episodes, features with dtypes and shapes, tasks, and
    the episode-level columns and scalar per-frame features that could hold modes."""
    frames = sum(e.length for e in layout.episodes)
    episode_columns = sorted({k for e in layout.episodes for k in e.columns if k != "tasks"})
    scalar = [k for k in layout.data_features() if not layout.is_camera(k) and layout.feature_shape(k) in ((), (1,))]
    return {
        "format": f"LeRobotDataset {layout.version}", "root": str(layout.root), "fps": layout.fps,
        "episodes": len(layout.episodes), "frames": frames,
        "features": {k: {"dtype": layout.features[k]["dtype"], "shape": list(layout.feature_shape(k))}
                     for k in layout.data_features()},
        "tasks": [layout.tasks[i] for i in sorted(layout.tasks)],
        "mode_column_candidates": {"episode_level": episode_columns, "per_frame": scalar},
    }


def format_description(d: dict) -> str:
    lines = [f"{d['format']} at {d['root']}: {d['episodes']} episodes, {d['frames']} frames at {d['fps']:g} fps",
             "features:"]
    width = max(len(k) for k in d["features"])
    lines += [f"  {k:<{width}}  {f['dtype']:<8} {f['shape']}" for k, f in d["features"].items()]
    lines.append(f"tasks ({len(d['tasks'])}): " + "; ".join(repr(t) for t in d["tasks"][:5])
                 + (" ..." if len(d["tasks"]) > 5 else ""))
    c = d["mode_column_candidates"]
    lines.append("columns that could hold each episode's mode (data.modes.column): "
                 + (", ".join(c["episode_level"] + c["per_frame"]) or "none; use data.modes.mapping or a labeler"))
    return "\n".join(lines)
