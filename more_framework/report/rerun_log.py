"""A rerun (``rerun-sdk``) recording of the evaluation rollouts, saved to an ``.rrd`` file."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .plots import mode_colors


def _rgb(hex_color: str) -> list[int]:
    h = hex_color.lstrip("#")
    return [int(h[i:i + 2], 16) for i in (0, 2, 4)]


def record_rollouts(task, groups: dict[str, tuple[list, list]], modes: list[str], path: Path,
                    frames: dict[str, list[np.ndarray]] | None = None) -> Path | None:
    """``groups``: entity path -> (episodes, mode labels). Each trajectory is logged through the task's
    ``log_episode_rerun`` (Push-T: agent path and final T pose), with its seed, success and mode as text;
    ``frames`` optionally adds camera images per entity."""
    import rerun as rr

    colors = {k: _rgb(v) for k, v in mode_colors(modes).items()}
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".rrd.tmp")
    rec = rr.RecordingStream(application_id="more", recording_id=path.stem)
    rec.save(str(tmp))
    for group, (episodes, labels) in groups.items():
        for e, m in zip(episodes, labels):
            ent = f"{group}/seed_{e.meta.get('seed', 'x')}"
            task.log_episode_rerun(rec, ent, e, colors.get(m, colors[None]))
            rec.log(f"{ent}/summary", rr.TextDocument(
                f"seed {e.meta.get('seed')}, mode {m or 'unlabeled'}, "
                f"{'completed' if e.success else 'failed'}, {len(e)} steps"))
    for ent, imgs in (frames or {}).items():
        for i, img in enumerate(imgs):
            rec.set_time("frame", sequence=i)
            rec.log(ent, rr.Image(img))
    rec.flush()
    del rec
    tmp.replace(path)
    return path
