"""Push-T geometry: the T's shape, frames, the goal, the symmetric reset and the mode rule.

Coordinates are gym-pusht's raw pymunk coordinates (pixels, 512 x 512, y pointing *down* on the rendered
image). A block pose is ``(x, y, theta)`` of the pymunk body origin, which lies at the middle of the bar's
outer edge; the T's centre of gravity is at local ``(0, 45)``.

Mode convention (checked against the rendered image, see docs/tasks/push_t.md): the agent starts beyond the bar
and must get behind the stem tip. ``left`` is the route that is counter-clockwise *as seen on the rendered
image* (round the bar's local -x end, the upper-left of the image at the evaluation reset); in raw
coordinates, whose y axis points down, that route has a *negative* unwrapped angle.
"""

from __future__ import annotations

import numpy as np

# The T (gym-pusht ``add_tee`` with scale 30, length 4), in the block's local frame.
BAR_HALF_WIDTH = 60.0
BAR_DEPTH = 30.0
STEM_HALF_WIDTH = 15.0
STEM_END = 120.0
COG_LOCAL = np.array([0.0, 45.0])
AGENT_RADIUS = 15.0

GOAL_POSE = np.array([256.0, 256.0, np.pi / 4])

# The paper's symmetric evaluation reset: agent, then the observed block pose.
EVAL_AGENT = np.array([328.0, 191.0])
EVAL_BLOCK = np.array([185.0, 327.0, np.pi / 4])

MODES = ("left", "right")
MODE_WINDOW_STEPS = 50
MODE_ANGLE_THRESHOLD_DEG = 30.0


def rot(theta: float) -> np.ndarray:
    c, s = np.cos(theta), np.sin(theta)
    return np.array([[c, -s], [s, c]])


def local_to_world(pose: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """Map points ``(..., 2)`` in the block frame to world coordinates."""
    return np.asarray(pts) @ rot(pose[2]).T + pose[:2]


def world_to_local(pose: np.ndarray, pts: np.ndarray) -> np.ndarray:
    return (np.asarray(pts) - pose[:2]) @ rot(pose[2])


def cog_world(pose: np.ndarray) -> np.ndarray:
    return local_to_world(pose, COG_LOCAL)


def reset_to_state(agent: np.ndarray, block_pose: np.ndarray) -> list[float]:
    """The ``reset_to_state`` vector for gym-pusht that yields the *observed* block pose ``block_pose``.

    gym-pusht sets the position at angle 0 and then rotates about the centre of gravity, so the position to pass
    is the wanted one plus ``R(theta) cog - cog``.
    """
    theta = float(block_pose[2])
    p = np.asarray(block_pose[:2], dtype=float) + rot(theta) @ COG_LOCAL - COG_LOCAL
    return [float(agent[0]), float(agent[1]), float(p[0]), float(p[1]), theta]


def wrap_angle(a):
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


def unwrapped_angle_around_cog(agent_xy: np.ndarray, block_poses: np.ndarray) -> np.ndarray:
    """Unwrapped angle (radians, raw coordinates) of the agent around the T's centre of gravity, per step."""
    cog = np.stack([cog_world(p) for p in block_poses])
    d = np.asarray(agent_xy) - cog
    return np.unwrap(np.arctan2(d[:, 1], d[:, 0]))


def mode_of_trajectory(agent_xy: np.ndarray, block_poses: np.ndarray,
                       window: int = MODE_WINDOW_STEPS,
                       threshold_deg: float = MODE_ANGLE_THRESHOLD_DEG) -> str | None:
    """The geometry mode rule of tasks.md: net rotation of the agent about the T's CoG over the first steps.

    Returns ``"left"`` (counter-clockwise on the rendered image), ``"right"`` or ``None`` (unlabeled).
    """
    n = min(window, len(agent_xy))
    if n < 2:
        return None
    ang = unwrapped_angle_around_cog(agent_xy[:n], block_poses[:n])
    # Raw y points down, so a visually counter-clockwise sweep has a negative raw angle.
    net_visual_ccw = -np.degrees(ang[-1] - ang[0])
    if net_visual_ccw > threshold_deg:
        return "left"
    if net_visual_ccw < -threshold_deg:
        return "right"
    return None
