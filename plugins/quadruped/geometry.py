"""Quadruped navigation geometry: start regions, the pillar, the goal, and the mode rule.

World frame: x forward from the start region to the goal line, y to the robot's left, metres. The paper's setting
(tasks.md, "Quadruped"): start x in [0.32, 0.82], y in [-0.17, 0.16]; a pillar at (2.5, 0) of radius 0.2; a goal
point at x = 4.5 with y in [-0.25, 0.26]; an episode succeeds when the base is within 0.3 m of its goal point.

Mode rule: ``left`` passes the pillar at +y, ``right`` at -y, read where the base first crosses x = 2.5. A
trajectory that never gets there, or crosses within the pillar's radius, has no mode (``None``).
"""

from __future__ import annotations

import numpy as np

MODES = ("left", "right")

PILLAR_XY = np.array([2.5, 0.0])
PILLAR_RADIUS = 0.2
PILLAR_HEIGHT = 0.5
GOAL_X = 4.5
SUCCESS_RADIUS = 0.3

# Reset regions per split: start x, y, yaw ranges and the goal's y range. `eval` is the paper's; `demo` (the
# demonstrations') is wider; `eval_wide` (the wider starts of robustness checks, `eval.robustness`) lies halfway
# between the two, inside what the demonstrations cover, as for the knife handover.
RESETS = {
    "eval": {"x": (0.32, 0.82), "y": (-0.17, 0.16), "yaw": (-0.16, 0.14), "goal_y": (-0.25, 0.26)},
    "demo": {"x": (0.22, 0.92), "y": (-0.27, 0.26), "yaw": (-0.26, 0.24), "goal_y": (-0.33, 0.34)},
}
RESETS["eval_wide"] = {k: tuple(round((a + b) / 2, 3) for a, b in zip(RESETS["eval"][k], RESETS["demo"][k],
                                                                       strict=True)) for k in RESETS["eval"]}
SPLIT_STREAMS = {"eval": 1, "demo": 2, "eval_wide": 3}

# The arena the episode must stay in (leaving it ends the episode as a failure).
ARENA_X = (-0.5, 5.5)
ARENA_Y = (-1.75, 1.75)

# Privileged state vector (``info["state"]``, ``Episode.states``): base x, y, yaw, body-frame v_x, v_y, yaw rate,
# goal x, goal y.
STATE_FIELDS = ("x", "y", "yaw", "vx", "vy", "yaw_rate", "goal_x", "goal_y")


def sample_reset(split: str, seed: int) -> dict:
    """The start pose and goal of seed ``seed`` in ``split`` (deterministic; each split has its own stream)."""
    if split not in RESETS:
        raise ValueError(f"unknown split {split!r}; splits: {sorted(RESETS)}")
    region = RESETS[split]
    rng = np.random.default_rng([SPLIT_STREAMS[split], int(seed)])
    return {"x": rng.uniform(*region["x"]), "y": rng.uniform(*region["y"]), "yaw": rng.uniform(*region["yaw"]),
            "goal": np.array([GOAL_X, rng.uniform(*region["goal_y"])])}


def crossing_y(xy: np.ndarray, x_line: float = PILLAR_XY[0]) -> float | None:
    """y where the path first crosses ``x = x_line`` going forward (linear between samples), or None."""
    xy = np.asarray(xy, float)
    ahead = np.nonzero(xy[:, 0] >= x_line)[0]
    if len(ahead) == 0:
        return None
    i = int(ahead[0])
    if i == 0:
        return float(xy[0, 1])
    (x0, y0), (x1, y1) = xy[i - 1], xy[i]
    t = (x_line - x0) / (x1 - x0) if x1 != x0 else 1.0
    return float(y0 + t * (y1 - y0))


def mode_of_path(xy: np.ndarray) -> str | None:
    y = crossing_y(xy)
    if y is None or abs(y - PILLAR_XY[1]) <= PILLAR_RADIUS:
        return None
    return "left" if y > PILLAR_XY[1] else "right"


def wrap_angle(a):
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi
