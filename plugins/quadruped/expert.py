"""The scripted high-level expert: round the pillar on one side, then to the goal, by pure pursuit.

Per episode it draws the route's variation (the recorded rollouts of the paper's site pass the pillar at
|y| 0.36-0.70 m, median about 0.46 m): the pass offset at x = 2.5, how early the route swings out and back in, the
walking speed and the look-ahead distance. Every step it reads the base pose (``info["state"]``), takes the point
``lookahead`` metres ahead along the route and commands a body-frame velocity towards it, with a yaw rate that turns
the body towards the walking direction. Closed loop, so it corrects for the gait's own tracking errors.
"""

from __future__ import annotations

import numpy as np

from . import geometry as G

PASS_OFFSET = (0.40, 0.62)
SWING = (0.8, 1.2)       # how far before/after the pillar (m, along x) the route leaves / rejoins the centre line
SPEED = (0.6, 0.85)
LOOKAHEAD = (0.45, 0.7)
YAW_GAIN = 1.5
SLOW_RADIUS = 0.8        # slows down within this distance of the goal


class QuadrupedExpert:
    def __init__(self, mode: str, rng: np.random.Generator, command_limit):
        if mode not in G.MODES:
            raise ValueError(f"unknown quadruped mode {mode!r}; modes: {G.MODES}")
        self.side = 1.0 if mode == "left" else -1.0
        self.offset = rng.uniform(*PASS_OFFSET)
        self.swing_in, self.swing_out = rng.uniform(*SWING), rng.uniform(*SWING)
        self.speed = rng.uniform(*SPEED)
        self.lookahead = rng.uniform(*LOOKAHEAD)
        self.limit = np.asarray(command_limit, float)
        self.route = None

    def _make_route(self, start: np.ndarray, goal: np.ndarray) -> np.ndarray:
        px, py = G.PILLAR_XY
        y = py + self.side * self.offset
        pts = [start, [px - self.swing_in, start[1] + 0.3 * (y - start[1])], [px - 0.35, y], [px, y], [px + 0.35, y],
               [px + self.swing_out, goal[1] + 0.3 * (y - goal[1])], goal]
        return _densify(np.array(pts, float), 0.05)

    def __call__(self, state: np.ndarray) -> np.ndarray:
        pos, yaw, goal = state[0:2], float(state[2]), state[6:8]
        if self.route is None:
            self.route = self._make_route(pos.copy(), goal.copy())
        i = int(np.argmin(np.linalg.norm(self.route - pos, axis=1)))
        along = np.cumsum(np.r_[0, np.linalg.norm(np.diff(self.route[i:], axis=0), axis=1)])
        j = i + int(np.searchsorted(along, self.lookahead))
        target = self.route[min(j, len(self.route) - 1)]
        direction = target - pos
        dist_goal = float(np.linalg.norm(goal - pos))
        speed = self.speed * min(1.0, 0.35 + dist_goal / SLOW_RADIUS)
        v_world = speed * direction / max(np.linalg.norm(direction), 1e-6)
        c, s = np.cos(yaw), np.sin(yaw)
        v_body = np.array([c * v_world[0] + s * v_world[1], -s * v_world[0] + c * v_world[1]])
        heading_error = float(G.wrap_angle(np.arctan2(direction[1], direction[0]) - yaw))
        command = np.array([v_body[0], v_body[1], YAW_GAIN * heading_error])
        return np.clip(command, -self.limit, self.limit).astype(np.float32)


def _densify(points: np.ndarray, step: float) -> np.ndarray:
    out = [points[0]]
    for a, b in zip(points[:-1], points[1:], strict=True):
        n = max(1, int(np.ceil(np.linalg.norm(b - a) / step)))
        out.extend(a + (b - a) * (k / n) for k in range(1, n + 1))
    return np.array(out)
