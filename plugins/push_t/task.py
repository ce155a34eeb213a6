"""The ``push_t`` task plugin: modes left/right round the T, scripted expert, geometry mode rule."""

from __future__ import annotations

import numpy as np

from more_framework.plugin_api import Episode, Task

from . import geometry as G
from .env import PushTBenchmarkEnv
from .expert import PushTExpert

_T_OUTLINE = np.array([[-60, 0], [60, 0], [60, 30], [15, 30], [15, 120], [-15, 120], [-15, 30], [-60, 30],
                       [-60, 0]], dtype=float)


class PushTTask(Task):
    """Push-T with the paper's symmetric reset (gym-pusht, pymunk). Modes: ``left`` / ``right``.

    Options: ``max_episode_steps`` (300)."""

    name = "push_t"
    modes = G.MODES
    max_episode_steps = 300
    splits = ("eval", "eval_wide", "demo")

    def __init__(self, max_episode_steps: int = 300):
        self.max_episode_steps = int(max_episode_steps)

    def make_env(self, split: str = "eval", render: bool = False):
        return PushTBenchmarkEnv(split=split, render_mode="rgb_array" if render else None,
                                 max_episode_steps=self.max_episode_steps)

    def make_expert(self, mode: str, rng: np.random.Generator):
        expert = PushTExpert(mode, rng)
        return lambda obs, info: expert(info["state"])

    def geometry_mode(self, episode: Episode) -> str | None:
        s = np.asarray(episode.states)
        return G.mode_of_trajectory(s[:, :2], s[:, 2:5])

    # ------------------------------------------------------------------------------------------- pictures
    def draw_scene(self, ax) -> None:
        goal = G.local_to_world(G.GOAL_POSE, _T_OUTLINE)
        ax.fill(goal[:, 0], goal[:, 1], color="#b8e6b8", zorder=0)
        start = G.local_to_world(G.EVAL_BLOCK, _T_OUTLINE)
        ax.plot(start[:, 0], start[:, 1], color="0.4", lw=1.0, zorder=1)
        ax.set_xlim(0, 512)
        ax.set_ylim(512, 0)  # raw coordinates: y points down, as on the rendered image
        ax.set_aspect("equal")
        ax.set_xticks([])
        ax.set_yticks([])

    def draw_episode(self, ax, episode: Episode, color, alpha: float = 0.6, linestyle: str = "-") -> None:
        s = np.asarray(episode.states)
        ax.plot(s[:, 0], s[:, 1], color=color, alpha=alpha, lw=0.9, ls=linestyle)

    def log_episode_rerun(self, rec, path: str, episode: Episode, color) -> None:
        import rerun as rr

        s = np.asarray(episode.states)
        rec.log(f"{path}/agent", rr.LineStrips2D([s[:, :2]], colors=[color]))
        final = G.local_to_world(s[-1, 2:5], _T_OUTLINE)
        rec.log(f"{path}/block_final", rr.LineStrips2D([final], colors=[color]))
