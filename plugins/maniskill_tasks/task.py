"""The ManiSkill3 task plugins: ``push_wall`` (Push-Wall, modes left/right round the wall) and ``push_pillars``
(Push-Pillars, four routes past a row of pillars); scripted pushers, the geometry mode rules."""

from __future__ import annotations

import os

import numpy as np

from more_framework.plugin_api import Episode, Task

from . import geometry as G
from . import pillars_geometry as PG
from .expert import make_push_pillars_expert, make_push_wall_expert


class _ManiSkillPushTask(Task):
    """What the two pushing tasks share: options, the ManiSkill check, the geometry rule on the cube's path and
    the trajectory pictures. A subclass sets ``name``, ``modes``, ``geometry`` (its geometry module) and
    ``_env_class()``."""

    geometry = G
    max_episode_steps = 150
    splits = tuple(G.PERTURBATIONS)  # Push-Pillars uses the same split names (pillars_geometry.PERTURBATIONS)

    def __init__(self, max_episode_steps: int = 150, render_backend: str = "auto",
                 robot_init_qpos_noise: float = 0.02, expert_jitter: float = 0.01, eval_workers: int | None = None):
        from .push_wall_env import RENDER_BACKENDS

        if render_backend not in RENDER_BACKENDS:
            raise ValueError(f"unknown render_backend {render_backend!r}; expected one of {RENDER_BACKENDS}")
        self.max_episode_steps = int(max_episode_steps)
        self.render_backend = render_backend
        self.robot_init_qpos_noise = float(robot_init_qpos_noise)
        self.expert_jitter = float(expert_jitter)
        # one simulated environment per process runs at ~400 steps/s on a CPU core: rollouts step their
        # environments in this many worker processes (more_framework.eval.env_workers)
        self.eval_workers = int(eval_workers) if eval_workers is not None else min(4, os.cpu_count() or 1)

    def _env_class(self):
        raise NotImplementedError

    def make_env(self, split: str = "eval", render: bool = False):
        from .push_wall_env import maniskill_available

        if not maniskill_available():
            raise RuntimeError(f"the {self.name} task needs ManiSkill3: pip install -c constraints/cpu.txt "
                               "mani-skill==3.0.1")
        return self._env_class()(split=split, render_mode="rgb_array" if render else None,
                                 max_episode_steps=self.max_episode_steps, render_backend=self.render_backend,
                                 robot_init_qpos_noise=self.robot_init_qpos_noise)

    def geometry_mode(self, episode: Episode) -> str | None:
        g = self.geometry
        return g.mode_of_trajectory(np.asarray(episode.states)[:, g.STATE_CUBE_POS][:, :2])

    def draw_episode(self, ax, episode: Episode, color, alpha: float = 0.6, linestyle: str = "-") -> None:
        s = np.asarray(episode.states)
        ax.plot(s[:, 0], s[:, 1], color=color, alpha=alpha, lw=0.9, ls=linestyle)

    def log_episode_rerun(self, rec, path: str, episode: Episode, color) -> None:
        import rerun as rr

        s = np.asarray(episode.states)
        rec.log(f"{path}/cube", rr.LineStrips3D([s[:, self.geometry.STATE_CUBE_POS]], colors=[color]))
        rec.log(f"{path}/tcp", rr.LineStrips3D([s[:, self.geometry.STATE_TCP_POS]], colors=[color]))


class PushWallTask(_ManiSkillPushTask):
    """Push-Wall (ManiSkill3, Panda, CPU simulation, state observations). Modes: ``left`` (the cube passes the
    wall on its -y side) / ``right`` (+y side).

    Options: ``max_episode_steps`` (150), ``render_backend`` (``"auto"``: lavapipe when installed by
    ``scripts/setup_lavapipe.sh``, else ``"none"``, which simulates the same physics without a renderer),
    ``robot_init_qpos_noise`` (0.02 rad), ``expert_jitter`` (0.01 m: waypoint jitter of the expert),
    ``expert_route_y`` (0.22 m: how far beside the wall's centre line the expert's routes pass, so that the cube
    crosses x = 0 at |y| ~ 0.2-0.23, as the paper's demonstrations do at ~0.18-0.25), ``eval_workers`` (worker
    processes that step the environments of a rollout; default ``min(4, cpu count)``)."""

    name = "push_wall"
    modes = G.MODES
    geometry = G

    def __init__(self, max_episode_steps: int = 150, render_backend: str = "auto",
                 robot_init_qpos_noise: float = 0.02, expert_jitter: float = 0.01, expert_route_y: float = 0.22,
                 eval_workers: int | None = None):
        super().__init__(max_episode_steps, render_backend, robot_init_qpos_noise, expert_jitter, eval_workers)
        self.expert_route_y = float(expert_route_y)

    def _env_class(self):
        from .push_wall_env import PushWallBenchmarkEnv

        return PushWallBenchmarkEnv

    def make_expert(self, mode: str, rng: np.random.Generator):
        expert = make_push_wall_expert(mode, rng, jitter=self.expert_jitter, route_y=self.expert_route_y)
        return lambda obs, info: expert(info["state"])

    # ------------------------------------------------------------------------------------------- pictures
    def draw_scene(self, ax) -> None:
        """Top view, x (away from the robot) to the right, y up: ``left`` routes run below the wall."""
        from matplotlib.patches import Circle, Rectangle

        ax.add_patch(Circle(tuple(G.GOAL_CENTER), G.GOAL_RADIUS, color="#b8e6b8", zorder=0))
        wx, wy = G.WALL_HALF_SIZES[:2]
        ax.add_patch(Rectangle((G.WALL_CENTER[0] - wx, G.WALL_CENTER[1] - wy), 2 * wx, 2 * wy, color="0.3",
                               zorder=2))
        h = G.CUBE_HALF_SIZE
        ax.add_patch(Rectangle((G.CUBE_START[0] - h, G.CUBE_START[1] - h), 2 * h, 2 * h, fill=False,
                               ec="0.4", lw=1.0, zorder=1))
        ax.set_xlim(-0.2, 0.28)
        ax.set_ylim(-0.3, 0.3)
        ax.set_aspect("equal")
        ax.set_xticks([])
        ax.set_yticks([])


class PushPillarsTask(_ManiSkillPushTask):
    """Push-Pillars (ManiSkill3, Panda, CPU simulation, state observations). Modes, by where the cube's centre
    first crosses the pillar line x = -0.06 (:data:`.pillars_geometry.MODE_INTERVALS`): ``L`` (outside the
    -y pillar), ``LG`` (the gap between the -y and the centre pillar), ``RG`` (the other gap), ``R`` (outside
    the +y pillar).

    Options: ``max_episode_steps`` (150), ``render_backend`` (as for ``push_wall``), ``robot_init_qpos_noise``
    (0.02 rad), ``expert_jitter`` (0.01 m: waypoint jitter of the expert; the gap routes' y gets 30 % of it),
    ``eval_workers`` (as for ``push_wall``)."""

    name = "push_pillars"
    modes = PG.MODES
    geometry = PG

    def _env_class(self):
        from .push_pillars_env import PushPillarsBenchmarkEnv

        return PushPillarsBenchmarkEnv

    def make_expert(self, mode: str, rng: np.random.Generator):
        expert = make_push_pillars_expert(mode, rng, jitter=self.expert_jitter)
        return lambda obs, info: expert(info["state"])

    # ------------------------------------------------------------------------------------------- pictures
    def draw_scene(self, ax) -> None:
        """Top view, x (away from the robot) to the right, y up: ``L`` routes run below the pillars, ``R``
        routes above them."""
        from matplotlib.patches import Circle, Rectangle

        ax.axvspan(PG.FINISH_X, 0.14, color="#b8e6b8", zorder=0, lw=0)
        ax.axvline(PG.FINISH_X, color="#2a9d3c", lw=1.2, zorder=1)
        ax.axvline(PG.PILLAR_X, color="0.75", lw=0.6, ls=":", zorder=1)
        for x, y in PG.PILLAR_CENTERS:
            ax.add_patch(Circle((float(x), float(y)), PG.PILLAR_RADIUS, color="0.3", zorder=2))
        h = PG.CUBE_HALF_SIZE
        ax.add_patch(Rectangle((PG.CUBE_START[0] - h, PG.CUBE_START[1] - h), 2 * h, 2 * h, fill=False,
                               ec="0.4", lw=1.0, zorder=1))
        ax.set_xlim(-0.24, 0.14)
        ax.set_ylim(-0.28, 0.28)
        ax.set_aspect("equal")
        ax.set_xticks([])
        ax.set_yticks([])
