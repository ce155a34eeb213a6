"""The ``quadruped`` task plugin: a Go1 walked by a frozen Brax-PPO gait past a pillar, left or right."""

from __future__ import annotations

import numpy as np

from more_framework.plugin_api import Episode, Task

from . import geometry as G
from .expert import QuadrupedExpert

DEFAULT_GAIT = "zoo:quadruped/go1-gait"


class QuadrupedTask(Task):
    """Quadruped navigation (MuJoCo, Unitree Go1; the paper's fourth simulated task). Modes: ``left`` (the base
    passes the pillar at +y) / ``right`` (-y).

    The policy being edited outputs body-frame commands ``(v_x, v_y, yaw rate)`` at 10 Hz; the frozen gait tracks
    them at 50 Hz (``plugins/quadruped/env.py``). Options: ``gait`` (a gait directory or zoo reference, default
    ``zoo:quadruped/go1-gait``), ``max_episode_steps`` (100 high-level steps, 10 s), ``image_size`` ([48, 96],
    height and width of the overhead image), ``observe_images`` (True)."""

    name = "quadruped"
    modes = G.MODES
    max_episode_steps = 100
    splits = tuple(G.RESETS)

    def __init__(self, gait: str = DEFAULT_GAIT, max_episode_steps: int = 100, image_size=(48, 96),
                 observe_images: bool = True):
        self.gait_source = str(gait)
        self.max_episode_steps = int(max_episode_steps)
        self.image_size = tuple(int(v) for v in image_size)
        if len(self.image_size) != 2:
            raise ValueError(f"image_size is [height, width], got {image_size!r}")
        self.observe_images = bool(observe_images)
        self._gait = None

    @property
    def gait(self):
        """The frozen gait, loaded (and, from the zoo, verified) on first use."""
        if self._gait is None:
            from .gait.controller import load_gait

            self._gait = load_gait(self.gait_source)
        return self._gait

    def make_env(self, split: str = "eval", render: bool = False):
        from .env import QuadrupedEnv

        return QuadrupedEnv(self.gait, split=split, render_mode="rgb_array" if render else None,
                            max_episode_steps=self.max_episode_steps, image_size=self.image_size,
                            observe_images=self.observe_images)

    def make_expert(self, mode: str, rng: np.random.Generator):
        expert = QuadrupedExpert(mode, rng, self.gait.config.command_a)
        return lambda obs, info: expert(info["state"])

    def geometry_mode(self, episode: Episode) -> str | None:
        return G.mode_of_path(np.asarray(episode.states)[:, 0:2])

    # ------------------------------------------------------------------------------------------- pictures
    def draw_scene(self, ax) -> None:
        import matplotlib.patches as patches

        ax.add_patch(patches.Circle(G.PILLAR_XY, G.PILLAR_RADIUS, color="#d9534f", zorder=1))
        for split, ls in (("eval", "-"), ("demo", ":")):
            r = G.RESETS[split]
            ax.add_patch(patches.Rectangle((r["x"][0], r["y"][0]), r["x"][1] - r["x"][0], r["y"][1] - r["y"][0],
                                           fill=False, ls=ls, color="0.4", zorder=1))
            ax.plot([G.GOAL_X, G.GOAL_X], r["goal_y"], color="#5cb85c", ls=ls, lw=2, zorder=1)
        ax.set_xlim(-0.2, 5.0)
        ax.set_ylim(-1.3, 1.3)
        ax.set_aspect("equal")

    def draw_episode(self, ax, episode: Episode, color, alpha: float = 0.6, linestyle: str = "-") -> None:
        s = np.asarray(episode.states)
        ax.plot(s[:, 0], s[:, 1], color=color, alpha=alpha, lw=0.9, ls=linestyle)

    def log_episode_rerun(self, rec, path: str, episode: Episode, color) -> None:
        import rerun as rr

        s = np.asarray(episode.states)
        rec.log(f"{path}/base", rr.LineStrips2D([s[:, 0:2]], colors=[color]))
