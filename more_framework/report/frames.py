"""Camera frames of rollouts (before / after the edit), for tasks whose observations include images."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


def image_keys(episode) -> list[str]:
    return [k for k, v in episode.observations.items()
            if np.asarray(v).ndim == 4 and np.asarray(v).shape[-1] == 3 and np.asarray(v).dtype == np.uint8]


def save_frames(rows: list[tuple[str, object, str | None]], path: Path, n_frames: int = 5) -> Path | None:
    """One row per ``(title, episode, mode)``: ``n_frames`` evenly spaced camera frames of every camera."""
    rows = [r for r in rows if r[1] is not None and image_keys(r[1])]
    if not rows:
        return None
    keys = image_keys(rows[0][1])
    fig, axes = plt.subplots(len(rows) * len(keys), n_frames, figsize=(1.6 * n_frames, 1.7 * len(rows) * len(keys)),
                             squeeze=False)
    for r, (title, ep, mode) in enumerate(rows):
        steps = np.linspace(0, len(ep) - 1, n_frames).round().astype(int)
        for c, key in enumerate(keys):
            for j, t in enumerate(steps):
                ax = axes[r * len(keys) + c, j]
                ax.imshow(ep.observations[key][t])
                ax.set_xticks([])
                ax.set_yticks([])
                if j == 0:
                    ax.set_ylabel(f"{title}\n{key}", fontsize=7)
                if r == 0 and c == 0:
                    ax.set_title(f"step {t}", fontsize=7)
            axes[r * len(keys) + c, -1].set_xlabel(f"{mode or 'unlabeled'}, "
                                                   f"{'completed' if ep.success else 'failed'}", fontsize=7)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
