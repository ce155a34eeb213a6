"""Push-Wall geometry: the scene's numbers (docs: shared/design/tasks.md, "Push-Wall"), the state layout and the
mode rule.

World frame (ManiSkill's): the table top is ``z = 0``, ``+x`` points away from the robot (Panda base at
``x = -0.615``), ``+y`` to the robot's left. The cube starts behind a thin wall standing at the origin and must be
pushed round one of the wall's ends into the goal region beyond it:

* ``left``: the cube passes the wall on the ``-y`` side (it crosses ``x = 0`` at ``y ~ -0.15..-0.25``);
* ``right``: on the ``+y`` side.
"""

from __future__ import annotations

import numpy as np

MODES = ("left", "right")
#: the side of each mode: the sign of the cube's y where it crosses the wall's plane x = 0
MODE_SIGN = {"left": -1.0, "right": 1.0}

ROBOT_ROOT = np.array([-0.615, 0.0, 0.0])
CUBE_HALF_SIZE = 0.02
CUBE_START = np.array([-0.12, 0.0])
WALL_CENTER = np.array([0.0, 0.0, 0.02])
WALL_HALF_SIZES = np.array([0.005, 0.08, 0.02])
GOAL_CENTER = np.array([0.15, 0.0])
GOAL_RADIUS = 0.1

#: half-widths of the uniform reset perturbations per split: cube x, cube y (m), cube yaw (rad)
PERTURBATIONS = {
    "eval": (0.0, 0.01, 0.0),
    "eval_wide": (0.0025, 0.01, 0.025),  # robustness checks: half the demonstrations' extra x and yaw range
    "demo": (0.005, 0.01, 0.05),
}

# The privileged state vector of ``info["state"]`` (float64): the cube's pose, then the TCP position.
STATE_CUBE_POS = slice(0, 3)
STATE_CUBE_QUAT = slice(3, 7)  # (w, x, y, z)
STATE_TCP_POS = slice(7, 10)
STATE_DIM = 10

# The policy observation ``obs["state"]`` (float32): Panda qpos (9), qvel (9), TCP pose (7), cube pose (7).
OBS_DIM = 32


def sample_cube_pose(split: str, rng: np.random.Generator) -> np.ndarray:
    """``(x, y, yaw)`` of the cube for one reset of ``split``."""
    return perturbed_pose(CUBE_START, PERTURBATIONS, split, rng, "Push-Wall")


def perturbed_pose(start, perturbations: dict, split: str, rng: np.random.Generator,
                   title: str = "") -> np.ndarray:
    """``(x, y, yaw)``: ``start`` (x, y) plus the uniform perturbation of ``perturbations[split]``."""
    if split not in perturbations:
        raise ValueError(f"unknown {title} reset split {split!r}; expected one of {sorted(perturbations)}")
    dx, dy, dyaw = perturbations[split]
    return np.array([start[0] + rng.uniform(-dx, dx), start[1] + rng.uniform(-dy, dy),
                     rng.uniform(-dyaw, dyaw)])


def yaw_quat(yaw: float) -> np.ndarray:
    """The (w, x, y, z) quaternion of a rotation by ``yaw`` about z."""
    return np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)])


def crossing_y(cube_xy: np.ndarray, x: float = 0.0) -> float | None:
    """The cube's y (linearly interpolated) where its trajectory first crosses the plane ``x`` going forward,
    or ``None`` when it never does."""
    xy = np.asarray(cube_xy, dtype=float)
    if len(xy) < 2:
        return None
    before = xy[:-1, 0] < x
    after = xy[1:, 0] >= x
    idx = np.nonzero(before & after)[0]
    if len(idx) == 0:
        return None
    i = int(idx[0])
    x0, x1 = xy[i, 0], xy[i + 1, 0]
    t = (x - x0) / (x1 - x0) if x1 != x0 else 0.0
    return float(xy[i, 1] + t * (xy[i + 1, 1] - xy[i, 1]))


def mode_of_trajectory(cube_xy: np.ndarray, min_abs_y: float = WALL_HALF_SIZES[1]) -> str | None:
    """The geometry mode rule: the sign of the cube's y where it crosses the wall's plane ``x = 0``.

    ``"left"`` for ``y < 0``, ``"right"`` for ``y > 0``; ``None`` when the cube never crosses, or crosses within
    ``min_abs_y`` of the wall's centre line (through or over the wall: not a route round it)."""
    y = crossing_y(cube_xy)
    if y is None or abs(y) < min_abs_y:
        return None
    return "left" if y < 0 else "right"
