"""Pictures of rollouts: trajectories coloured by mode, before and after the edit."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from matplotlib.lines import Line2D  # noqa: E402

PALETTE = ["#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b"]
UNLABELED = "#999999"


def mode_colors(modes: list[str]) -> dict:
    c = {m: PALETTE[i % len(PALETTE)] for i, m in enumerate(modes)}
    c[None] = UNLABELED
    return c


def plot_rollouts(task, panels: list[tuple[str, list, list]], modes: list[str], path: Path,
                  title: str | None = None) -> Path:
    """``panels``: ``(title, episodes, mode labels)`` per panel; failed rollouts are dashed."""
    colors = mode_colors(modes)
    n = len(panels)
    fig, axes = plt.subplots(1, n, figsize=(3.6 * n, 3.9), squeeze=False)
    for ax, (ptitle, episodes, labels) in zip(axes[0], panels):
        task.draw_scene(ax)
        for e, m in zip(episodes, labels):
            task.draw_episode(ax, e, colors.get(m, UNLABELED), alpha=0.55, linestyle="-" if e.success else "--")
        done = sum(e.success for e in episodes)
        ax.set_title(f"{ptitle}\n{done}/{len(episodes)} completed", fontsize=9)
    handles = [Line2D([], [], color=colors[m], label=m) for m in modes]
    handles += [Line2D([], [], color=UNLABELED, label="unlabeled"),
                Line2D([], [], color="k", ls="--", label="failed")]
    fig.legend(handles=handles, loc="lower center", ncol=len(handles), fontsize=8, frameon=False)
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout(rect=(0, 0.07, 1, 0.93 if title else 1))
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
