"""A LeRobotDataset as :class:`~more_framework.data.episodes.Episode` objects, for editing or training data.

What goes where (the spec's ``data`` section with ``source: lerobot``, :class:`~more_framework.spec.schema.LeRobotData`):

* observations: ``features`` maps each observation key of ours to a LeRobot feature; without it every
  ``observation.*`` feature is taken with the prefix cut (``observation.state`` -> ``state``,
  ``observation.images.front`` -> ``images.front``). Camera features (``video`` or ``image``) stay encoded and are
  decoded when a batch reads them (:mod:`more_framework.data.frames`);
* ``action`` -> the actions; ``states`` (for example ``observation.environment_state``) -> the privileged states
  that geometry labelers read (none: an empty state per step);
* the frame's task text -> the ``instruction`` observation (UTF-8, at most 128 bytes; ``tasks`` renames long ones);
* the episode's mode -> its annotation, from an episode-level column, a per-frame column that is constant over each
  episode, or a mapping file (JSON ``{episode_index: mode}``); without any, the spec's labeler decides alone;
* success: a per-frame ``success`` column (any true frame) if named; else every recorded episode counts as a success.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from .episodes import Episode
from .frames import EncodedImageFrames, VideoFrames
from .lerobot_format import BOOKKEEPING, EpisodeLocation, Layout, LeRobotFormatError, open_layout, read_columns
from .text import INSTRUCTION_BYTES, encode_instruction


def feature_map(layout: Layout, spec) -> dict[str, str]:
    """Our observation key -> LeRobot feature, as the spec says or by the default rule."""
    if spec.features:
        return dict(spec.features)
    taken = {spec.action, spec.states, spec.success, getattr(spec.modes, "column", None)}
    return {k[len("observation."):]: k for k in layout.data_features()
            if k.startswith("observation.") and k not in taken}


def check(layout: Layout, spec, modes: list[str], shapes: dict[str, tuple] | None = None,
          action_dim: int | None = None) -> list[str]:
    """Everything that would make reading the dataset fail, as one line per problem (empty: it will read): the
    features named exist, their shapes match the task's observations and actions (when ``shapes`` are given),
    the mode source covers the episodes with known modes, the task texts fit an instruction."""
    problems = []
    available = ", ".join(layout.data_features())
    fmap = feature_map(layout, spec)
    named = [("data.action", spec.action)] + [(f"data.features.{k}", v) for k, v in fmap.items()]
    named += [(f"data.{f}", getattr(spec, f)) for f in ("states", "success") if getattr(spec, f)]
    for field, feat in named:
        if feat not in layout.features:
            problems.append(f"{field}: the dataset has no feature {feat!r}; it has {available}")
    if shapes is not None:
        for key, feat in fmap.items():
            if feat in layout.features and key in shapes and layout.feature_shape(feat) != tuple(shapes[key]):
                problems.append(f"data.features.{key}: {feat!r} is {list(layout.feature_shape(feat))} per frame, the "
                                f"task observes {key!r} as {list(shapes[key])}")
        if spec.instruction and spec.instruction in shapes and spec.instruction in fmap:
            problems.append(f"data.features.{spec.instruction}: the task text goes there (data.instruction)")
    if action_dim is not None and spec.action in layout.features:
        got = int(np.prod(layout.feature_shape(spec.action)))
        if got != action_dim:
            problems.append(f"data.action: {spec.action!r} has {got} dimensions, the task's actions {action_dim}")
    if spec.instruction:
        for text in layout.tasks.values():
            text = spec.tasks.get(text, text)
            if len(text.encode()) > INSTRUCTION_BYTES:
                problems.append(f"data.tasks: the task {text[:40]!r}... is {len(text.encode())} bytes, instructions "
                                f"are at most {INSTRUCTION_BYTES}; give it a shorter text in data.tasks")
    if spec.episodes is not None:
        known = {e.index for e in layout.episodes}
        missing = sorted(set(spec.episodes) - known)
        if missing:
            problems.append(f"data.episodes: the dataset has no episodes {missing[:10]} (it has {len(known)}, "
                            f"{min(known)}..{max(known)})")
    if spec.modes is not None:
        try:
            _modes_source(layout, spec.modes, modes, check_only=True)
        except (LeRobotFormatError, ValueError) as e:
            problems.append(str(e))
    return problems


def _modes_source(layout: Layout, m, modes: list[str], check_only: bool = False) -> dict[int, str | None]:
    """Episode index -> mode from ``data.modes`` (column or mapping file); per-frame columns are read unless
    ``check_only``."""
    def named(raw, where: str) -> str:
        value = m.values.get(str(raw)) if m.values else str(raw)
        if value not in modes:
            hint = (f"data.modes.values maps {sorted(m.values)}" if m.values else
                    "give data.modes.values to map the column's values to modes")
            raise ValueError(f"data.modes: {where} has the value {raw!r}, which is not a mode {modes} ({hint})")
        return value

    if m.mapping is not None:
        file = Path(m.mapping)
        if not file.is_absolute() and not file.exists():
            file = layout.root / m.mapping
        if not file.is_file():
            raise ValueError(f"data.modes.mapping: no file {m.mapping} (looked in the working directory and in "
                             f"{layout.root})")
        try:
            table = json.loads(file.read_text())
        except ValueError as e:
            raise ValueError(f"data.modes.mapping: {file} is not valid JSON ({e})") from None
        if not isinstance(table, dict):
            raise ValueError(f"data.modes.mapping: {file} must be a JSON object {{episode_index: mode}}")
        return {int(e): named(v, f"{file.name}, episode {e},") for e, v in table.items()}
    col = m.column
    if all(col in e.columns for e in layout.episodes):
        return {e.index: named(e.columns[col], f"episode {e.index}'s {col!r}") for e in layout.episodes}
    if col not in layout.features:
        raise ValueError(f"data.modes.column: {col!r} is neither an episode-level column of the episode metadata "
                         f"nor a feature; features: {', '.join(layout.data_features())}")
    if check_only:
        return {}
    out = {}
    for e in layout.episodes:
        v = np.asarray(read_columns(layout, e, [col])[col]).reshape(e.length, -1)
        if len(np.unique(v, axis=0)) != 1:
            raise ValueError(f"data.modes.column: {col!r} changes within episode {e.index}; a mode column must be "
                             "constant over each episode")
        raw = v[0].item() if v.shape[1] == 1 else tuple(v[0].tolist())
        out[e.index] = named(raw, f"episode {e.index}'s {col!r}")
    return out


def _camera(layout: Layout, ep: EpisodeLocation, feat: str, column: list | None) -> VideoFrames | EncodedImageFrames:
    shape = layout.feature_shape(feat)
    if layout.features[feat]["dtype"] == "video":
        path, start = ep.videos[feat]
        if not path.is_file():
            raise LeRobotFormatError(f"{path}: missing (camera {feat!r} of episode {ep.index})")
        return VideoFrames(path, start, ep.length, layout.fps, shape)
    encoded = []
    for i, cell in enumerate(column):
        data = cell.get("bytes") if isinstance(cell, dict) else None
        if data is None:
            rel = cell.get("path") if isinstance(cell, dict) else None
            if not rel or not (layout.root / rel).is_file():
                raise LeRobotFormatError(f"{ep.data_file}: frame {i} of {feat!r} has neither bytes nor a file")
            data = (layout.root / rel).read_bytes()
        encoded.append(data)
    return EncodedImageFrames(encoded, shape, where=f"{ep.data_file} {feat!r}")


def load_lerobot_episodes(spec, modes: list[str], root: str | Path | None = None) -> tuple[list[Episode], dict]:
    """The episodes of the spec's LeRobotDataset (``spec``: the ``data`` section; ``root``: where its root was
    found, else ``spec.root``), cameras left encoded, and a summary (layout version, feature map, tasks)."""
    layout = open_layout(root or spec.root)
    problems = check(layout, spec, modes)
    if problems:
        raise ValueError(f"{layout.root}: " + "; ".join(problems))
    fmap = feature_map(layout, spec)
    annotations = _modes_source(layout, spec.modes, modes) if spec.modes is not None else {}
    wanted = set(spec.episodes) if spec.episodes is not None else None
    numeric = [f for f in fmap.values() if not layout.is_camera(f)]
    images = [f for f in fmap.values() if layout.features[f]["dtype"] == "image"]
    extra = [f for f in (spec.states, spec.success) if f]
    episodes = []
    for ep in layout.episodes:
        if wanted is not None and ep.index not in wanted:
            continue
        cols = read_columns(layout, ep, list(dict.fromkeys([spec.action, *numeric, *images, *extra, "task_index"])))
        obs = {}
        for key, feat in fmap.items():
            if layout.is_camera(feat):
                obs[key] = _camera(layout, ep, feat, cols.get(feat))
            else:
                obs[key] = np.asarray(cols[feat]).reshape(ep.length, *layout.feature_shape(feat)).astype(np.float32)
        texts = [spec.tasks.get(layout.tasks[int(t)], layout.tasks[int(t)]) for t in np.asarray(cols["task_index"])]
        if spec.instruction:
            codes = {t: encode_instruction(t) for t in set(texts)}
            obs[spec.instruction] = np.stack([codes[t] for t in texts])
        actions = np.asarray(cols[spec.action]).reshape(ep.length, -1).astype(np.float32)
        states = (np.asarray(cols[spec.states]).reshape(ep.length, -1).astype(np.float64) if spec.states
                  else np.zeros((ep.length, 0)))
        success = bool(np.asarray(cols[spec.success]).astype(bool).any()) if spec.success else True
        episodes.append(Episode(obs, actions, states, success, annotation=annotations.get(ep.index),
                                meta={"source": "lerobot", "episode_index": ep.index, "tasks": sorted(set(texts))}))
    if not episodes:
        raise ValueError(f"{layout.root}: no episodes selected (data.episodes)")
    summary = {"format": f"LeRobotDataset {layout.version}", "root": str(layout.root), "fps": layout.fps,
               "features": fmap, "action": spec.action, "states": spec.states, "episodes": len(episodes),
               "tasks": sorted({t for e in episodes for t in e.meta["tasks"]})}
    return episodes, summary


__all__ = ["BOOKKEEPING", "check", "feature_map", "load_lerobot_episodes"]
