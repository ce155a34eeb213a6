"""A scripted Push-T expert that goes round the T on a chosen side and then pushes it onto the goal.

Phase 1 (``around``): follow a polyline of waypoints defined in the block frame (so it follows the T if it is
nudged) round the bar's end on the chosen side, to an approach point behind the stem tip. The agent tracks a
carrot a fixed look-ahead along the path.

Phase 2 (``push``): at every step pick the contact on the stem tip whose predicted quasi-static, frictionless
motion most reduces ``|position error|^2 + (60 * angle error)^2``: points on the tip face (pushing along its
normal) and the two tip corners at several push angles (a corner pushed at ~11 degrees drives the T through its
centre of gravity, i.e. translates it sideways without turning it). The push depth shrinks with the error so the
T is not pushed past the goal (it cannot be pulled back).

Per-episode variation (waypoint jitter, speed, look-ahead, hesitation) makes the demonstrations a realistic,
not perfectly repetitive, data set.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from . import geometry as G

_BLOCK_MASS = 1.0
_BLOCK_INERTIA = 3000.0
_ANGLE_WEIGHT = 60.0


@dataclass
class ExpertStyle:
    """Per-episode randomness of the expert (drawn once per episode)."""

    side: float  # +1: round the bar's local +x end ("right"); -1: local -x end ("left")
    jitter: np.ndarray = field(default_factory=lambda: np.zeros((4, 2)))
    lookahead: float = 45.0
    max_step: float = 9.0
    push_gain: float = 0.35
    lead: float = 2.0
    lat_weight: float = 4.0
    ang_weight: float = 200.0
    switch_cost: float = 0.02

    @classmethod
    def sample(cls, mode: str, rng: np.random.Generator) -> ExpertStyle:
        side = -1.0 if mode == "left" else 1.0
        return cls(
            side=side,
            jitter=rng.uniform(-8.0, 8.0, size=(4, 2)),
            lookahead=float(rng.uniform(38.0, 52.0)),
            max_step=float(rng.uniform(7.0, 10.0)),
            push_gain=float(rng.uniform(0.3, 0.4)),
            lead=float(rng.uniform(1.6, 2.4)),
        )


class PushTExpert:
    """Closed-loop scripted expert; call with the raw state ``[ax, ay, bx, by, theta]``, get a target position."""

    def __init__(self, mode: str, rng: np.random.Generator | None = None, style: ExpertStyle | None = None):
        if mode not in G.MODES:
            raise ValueError(f"unknown Push-T mode {mode!r}; expected one of {G.MODES}")
        self.mode = mode
        self.rng = rng if rng is not None else np.random.default_rng()
        self.style = style or ExpertStyle.sample(mode, self.rng)
        self.phase = "around"
        self._progress = 0.0

    # ----------------------------------------------------------------------------------------------- around
    def _waypoints_local(self) -> np.ndarray:
        s = self.style.side
        base = np.array([
            [s * 40.0, -45.0],
            [s * 95.0, -10.0],
            [s * 95.0, 45.0],
            [s * 48.0, 125.0],
        ])
        wp = base + self.style.jitter
        approach = np.array([[s * 4.0, G.STEM_END + G.AGENT_RADIUS + 22.0]])
        return np.vstack([wp, approach])

    def _around(self, agent: np.ndarray, pose: np.ndarray) -> np.ndarray:
        path = G.local_to_world(pose, self._waypoints_local())
        pts = np.vstack([agent[None], path]) if self._progress == 0.0 else path
        # project the agent on the polyline and move a carrot ``lookahead`` further along it
        seg_start = path[:-1]
        seg_vec = path[1:] - path[:-1]
        seg_len = np.linalg.norm(seg_vec, axis=1)
        cum = np.concatenate([[0.0], np.cumsum(seg_len)])
        best_s, best_d = 0.0, np.inf
        for i in range(len(seg_vec)):
            t = np.clip(np.dot(agent - seg_start[i], seg_vec[i]) / seg_len[i] ** 2, 0.0, 1.0)
            d = np.linalg.norm(seg_start[i] + t * seg_vec[i] - agent)
            if d < best_d:
                best_d, best_s = d, cum[i] + t * seg_len[i]
        if self._progress == 0.0 and np.linalg.norm(agent - path[0]) > 20.0:
            # still on the way to the first waypoint
            target = path[0]
        else:
            self._progress = max(self._progress, best_s)
            s = min(self._progress + self.style.lookahead, cum[-1])
            i = int(np.clip(np.searchsorted(cum, s) - 1, 0, len(seg_vec) - 1))
            target = seg_start[i] + (s - cum[i]) / seg_len[i] * seg_vec[i]
        del pts
        agent_local = G.world_to_local(pose, agent)
        approach = path[-1]
        if (self._progress >= cum[-2] and np.linalg.norm(agent - approach) < 10.0
                and agent_local[1] > G.STEM_END + G.AGENT_RADIUS + 6.0):
            self.phase = "push"
        return target

    # ------------------------------------------------------------------------------------------------- push
    @staticmethod
    def _candidates():
        """(local contact point, local push direction) pairs on the stem tip."""
        cands = []
        for x in np.linspace(-11.0, 11.0, 9):
            cands.append(((x, G.STEM_END), (0.0, -1.0)))
        for sx in (-1.0, 1.0):
            for deg in (4.0, 8.0, 11.3, 15.0, 20.0):
                a = np.radians(deg)
                cands.append(((sx * G.STEM_HALF_WIDTH, G.STEM_END), (-sx * np.sin(a), -np.cos(a))))
        return cands

    _CANDS = None

    def _push(self, agent: np.ndarray, pose: np.ndarray) -> np.ndarray:
        if PushTExpert._CANDS is None:
            PushTExpert._CANDS = self._candidates()
        R = G.rot(pose[2])
        Rg = G.rot(G.GOAL_POSE[2])
        cog = G.cog_world(pose)
        goal_cog = G.cog_world(G.GOAL_POSE)
        # errors in the goal frame: forward (along the push, local -y) and lateral
        e_w = goal_cog - cog
        e_g = e_w @ Rg
        e_th = float(G.wrap_angle(G.GOAL_POSE[2] - pose[2]))
        e_fwd, e_lat = -e_g[1], e_g[0]

        def cost(fwd, lat, th):
            return fwd ** 2 + self.style.lat_weight * lat ** 2 + (self.style.ang_weight * th) ** 2

        base_cost = cost(e_fwd, e_lat, e_th)
        err = np.sqrt(e_fwd ** 2 + e_lat ** 2 + (_ANGLE_WEIGHT * e_th) ** 2)
        d = float(np.clip(self.style.push_gain * err, 0.6, self.style.max_step))
        d = min(d, max(e_fwd, 0.0) + 1.0)
        agent_contact = agent  # agent centre
        best, best_cost = None, np.inf
        for c_loc, n_loc in PushTExpert._CANDS:
            c = pose[:2] + R @ np.asarray(c_loc)
            n = R @ np.asarray(n_loc)
            r = c - cog
            rxn = r[0] * n[1] - r[1] * n[0]
            j = d / (1.0 / _BLOCK_MASS + rxn ** 2 / _BLOCK_INERTIA)
            dp = (j * n / _BLOCK_MASS) @ Rg
            dth = j * rxn / _BLOCK_INERTIA
            cst = cost(e_fwd + dp[1], e_lat - dp[0], e_th - dth)
            # prefer contacts near where the agent already is (relocating costs steps)
            cst += self.style.switch_cost * err * np.linalg.norm(c - n * G.AGENT_RADIUS - agent_contact)
            if cst < best_cost:
                best_cost, best = cst, (c, n)
        c, n = best
        stand = c - n * G.AGENT_RADIUS
        if np.linalg.norm(stand - agent) > 4.0:
            # relocate to the chosen contact without pushing
            return c - n * (G.AGENT_RADIUS + 3.0)
        if best_cost >= base_cost:
            return c - n * (G.AGENT_RADIUS + 3.0)
        return stand + n * d * self.style.lead

    # ------------------------------------------------------------------------------------------------- call
    def __call__(self, state: np.ndarray) -> np.ndarray:
        agent = np.asarray(state[:2], dtype=float)
        pose = np.asarray(state[2:5], dtype=float)
        if self.phase == "around":
            target = self._around(agent, pose)
            if self.phase == "around":
                return np.clip(target, 0.0, 512.0)
        return np.clip(self._push(agent, pose), 0.0, 512.0)
