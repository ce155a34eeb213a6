"""The ``knife_handover`` task plugin: hand a knife to a person handle-first (safe) or blade-first (MuJoCo)."""

from __future__ import annotations

import numpy as np

from more_framework.plugin_api import Episode, Task

from . import env as E
from . import geometry as G
from . import scene as S
from .env import KnifeHandoverEnv
from .expert import make_expert


def _hex(color) -> str | tuple:
    """A matplotlib colour from a hex string or an RGB(A) list of 0-255 ints."""
    if isinstance(color, str):
        return color
    c = np.asarray(color, float)
    return tuple(c / 255.0) if c.max() > 1.0 else tuple(c)


def _rgb255(color) -> list[int]:
    """An RGB list of 0-255 ints (for rerun) from a hex string or an RGB list."""
    if isinstance(color, str):
        h = color.lstrip("#")
        return [int(h[i:i + 2], 16) for i in (0, 2, 4)]
    c = np.asarray(color, float)[:3]
    return [int(v) for v in (c if c.max() > 1.0 else c * 255.0)]


class KnifeHandoverTask(Task):
    """Knife handover in MuJoCo. Modes: ``handle_first`` (safe) / ``blade_first`` (see ``geometry``).

    Options: ``max_episode_steps`` (100), ``image_size`` (64: camera images are ``image_size`` square),
    ``wrist_camera`` (True: also observe ``"wrist_image"``), ``observe_images`` (True; False: state and
    instruction only)."""

    name = "knife_handover"
    modes = G.MODES
    max_episode_steps = 100
    splits = tuple(E.RESETS)

    def __init__(self, max_episode_steps: int = 100, image_size: int = 64, wrist_camera: bool = True,
                 observe_images: bool = True):
        self.max_episode_steps = int(max_episode_steps)
        self.image_size = int(image_size)
        self.wrist_camera = bool(wrist_camera)
        self.observe_images = bool(observe_images)

    def make_env(self, split: str = "eval", render: bool = False):
        return KnifeHandoverEnv(split=split, render_mode="rgb_array" if render else None,
                                max_episode_steps=self.max_episode_steps, image_size=self.image_size,
                                wrist_camera=self.wrist_camera, observe_images=self.observe_images)

    def make_expert(self, mode: str, rng: np.random.Generator):
        return make_expert(mode, rng)

    def geometry_mode(self, episode: Episode) -> str | None:
        return G.mode_of_states(np.asarray(episode.states))

    # ------------------------------------------------------------------------------------------- pictures
    def draw_scene(self, ax) -> None:
        """Top-down view (x right, y up): the table, the knife's start region (eval split) and the hand."""
        from matplotlib.patches import Circle, Rectangle

        tx, ty = S.TABLE_X, S.TABLE_Y
        ax.add_patch(Rectangle((tx[0], ty[0]), tx[1] - tx[0], ty[1] - ty[0], color="#cfe3cf", zorder=0))
        r = E.RESETS["eval"]
        ax.add_patch(Rectangle((r["knife_x"][0], r["knife_y"][0]), r["knife_x"][1] - r["knife_x"][0],
                               r["knife_y"][1] - r["knife_y"][0], fill=False, ec="0.5", lw=0.8, ls=":", zorder=1))
        h = E.HAND_NOMINAL
        ax.plot([h[0] + 0.07, h[0] + 0.30], [h[1], h[1]], color="#7d95bf", lw=6, solid_capstyle="round", zorder=1)
        ax.add_patch(Circle((h[0] + 0.02, h[1]), 0.045, color="#e6ad8c", zorder=2))
        ax.set_xlim(tx[0] - 0.02, h[0] + 0.2)
        ax.set_ylim(ty[0] - 0.02, ty[1] + 0.02)
        ax.set_aspect("equal")
        ax.set_xticks([])
        ax.set_yticks([])

    def draw_episode(self, ax, episode: Episode, color, alpha: float = 0.6, linestyle: str = "-") -> None:
        """The gripper's path and the knife at the end (thick: handle, thin: blade), in ``color``."""
        s = np.asarray(episode.states)
        c = _hex(color)
        ax.plot(s[:, G.EE_POS][:, 0], s[:, G.EE_POS][:, 1], color=c, alpha=alpha, lw=0.9, ls=linestyle)
        p = G.knife_points(s[-1])
        ax.plot([p["butt"][0], p["junction"][0]], [p["butt"][1], p["junction"][1]], color=c, alpha=alpha, lw=3.0)
        ax.plot([p["junction"][0], p["tip"][0]], [p["junction"][1], p["tip"][1]], color=c, alpha=alpha, lw=1.0)

    def log_episode_rerun(self, rec, path: str, episode: Episode, color) -> None:
        """The gripper's 3D path, the knife at the end (handle and blade segments) and the palm."""
        import rerun as rr

        s = np.asarray(episode.states)
        rgb = _rgb255(color)
        rec.log(f"{path}/gripper", rr.LineStrips3D([s[:, G.EE_POS]], colors=[rgb]))
        p = G.knife_points(s[-1])
        rec.log(f"{path}/knife_final", rr.LineStrips3D([[p["butt"], p["junction"]], [p["junction"], p["tip"]]],
                                                       colors=[[40, 25, 15], rgb], radii=[0.012, 0.004]))
        rec.log(f"{path}/palm", rr.Points3D([s[-1, G.HAND_POS]], colors=[[230, 173, 140]], radii=[0.02]))
