"""The Push-Pillars environment of the benchmark: ``MorePushPillars-v1`` (:mod:`.maniskill_envs`) behind the
``more`` env contract, through the Push-Wall wrapper (:class:`.push_wall_env.PushWallBenchmarkEnv`).

Everything but the scene is Push-Wall's: one environment, PhysX on the CPU, ``pd_ee_delta_pos`` control at
20 Hz; observation ``{"state": float32 (32,)}`` (Panda qpos, qvel, TCP pose, cube pose); action float32 (4,);
``info["is_success"]`` (the cube's centre across the finish line ``x = 0.06``, the cube on the table),
``info["goal_dist"]`` (how far the cube still is behind the finish line) and ``info["state"]`` (cube position,
cube quaternion, TCP position). ``reset(seed=s)`` draws the cube pose of ``split`` from ``s``
(:data:`.pillars_geometry.PERTURBATIONS` round ``(-0.18, 0)``) and seeds the robot's joint noise with ``s``.
"""

from __future__ import annotations

from typing import ClassVar

import numpy as np

from . import pillars_geometry as PG
from .push_wall_env import RENDER_BACKENDS, PushWallBenchmarkEnv, maniskill_available  # noqa: F401


class PushPillarsBenchmarkEnv(PushWallBenchmarkEnv):
    """Push-Pillars for ``more``: dict observations, seeded resets per split, ``is_success`` and ``state`` in
    info."""

    ENV_ID: ClassVar[str] = "MorePushPillars-v1"
    TITLE: ClassVar[str] = "Push-Pillars"
    PERTURBATIONS: ClassVar[dict] = PG.PERTURBATIONS

    @staticmethod
    def sample_cube_pose(split: str, rng: np.random.Generator) -> np.ndarray:
        return PG.sample_cube_pose(split, rng)
