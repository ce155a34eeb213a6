"""A scripted pushing expert for the Panda tabletop tasks (gripper closed, the TCP is the pusher).

The cube is steered along a polyline of waypoints. At every step the expert projects the cube onto the polyline
(progress never goes backwards), aims at the point ``aim_ahead`` further along it and wants the TCP ``standoff``
behind the cube on the line from the aim point through the cube, low over the table. Then:

* ``push`` (the TCP is there): move forward along that line by ``speed`` per step, correcting sideways back onto
  the line and catching up when the cube has slid ahead;
* ``slide`` (the TCP is low, well behind the cube, and the straight way to its place is clear of the cube and the
  obstacles): move there sideways without lifting;
* ``lift`` / ``travel`` / ``descend`` (otherwise): rise to ``z_travel``, fly over to a drop point on the push line,
  moved back along it until it is at least ``clearance`` from every obstacle, and come down there.

Obstacles are axis-aligned boxes and vertical cylinders in the xy plane. Per-episode variation (waypoint jitter,
speed, stand-off, look-ahead) makes demonstrations differ. Actions are ``pd_ee_delta_pos`` actions: TCP
displacement / 0.1 m in [-1, 1] and the gripper at -1 (closed).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import geometry as G
from . import pillars_geometry as PG

ACTION_SCALE = 0.1  # m of TCP displacement per unit of pd_ee_delta_pos action
#: the TCP's steady motion per control step is about this share of the commanded displacement (the PD
#: controller sets its target relative to the current pose; measured: 0.4 for commands of 0.01-0.05 m)
TRACKING = 0.4
#: the share of the remaining distance to a target that the TCP is asked to cover per step
APPROACH_GAIN = 0.5


@dataclass(frozen=True)
class Box2D:
    center: tuple[float, float]
    half: tuple[float, float]

    def distance(self, p: np.ndarray) -> float:
        d = np.abs(np.asarray(p, float)[:2] - np.asarray(self.center)) - np.asarray(self.half)
        return float(np.linalg.norm(np.maximum(d, 0.0)) + min(max(d[0], d[1]), 0.0))


@dataclass(frozen=True)
class Cylinder2D:
    center: tuple[float, float]
    radius: float

    def distance(self, p: np.ndarray) -> float:
        return float(np.linalg.norm(np.asarray(p, float)[:2] - np.asarray(self.center)) - self.radius)


@dataclass
class PusherStyle:
    """Per-episode parameters of the pusher."""

    speed: float = 0.012        # m per step along the push line
    standoff: float = 0.055     # TCP behind the cube centre while pushing
    aim_ahead: float = 0.03     # look-ahead on the polyline
    z_push: float = 0.018
    z_travel: float = 0.075
    clearance: float = 0.04     # drop points at least this far from every obstacle
    lateral_tol: float = 0.012  # start pushing within this of the line; reposition beyond 2.5 times it
    max_step: float = 0.025     # largest TCP displacement per step while repositioning
    lateral_gain: float = 0.3   # share of the TCP's offset from the push line corrected per step while pushing

    @classmethod
    def sample(cls, rng: np.random.Generator, aim_ahead: tuple[float, float] = (0.025, 0.035)) -> PusherStyle:
        """Speed, stand-off and look-ahead drawn uniformly (the look-ahead from the range ``aim_ahead``)."""
        return cls(speed=float(rng.uniform(0.010, 0.014)), standoff=float(rng.uniform(0.052, 0.058)),
                   aim_ahead=float(rng.uniform(*aim_ahead)))


class PolylinePusher:
    """Closed-loop pusher along ``waypoints`` (the first one is replaced by the cube's position at the first
    call). Call with the privileged state (:mod:`.geometry` layout); returns a 4-vector action."""

    #: the TCP counts as behind the cube when at least this far behind it along the push line
    _BEHIND = 0.05
    #: the closed fingers' half-extent around the TCP: keep at least this from obstacles while sliding
    _FINGER = 0.03

    def __init__(self, waypoints, obstacles=(), style: PusherStyle | None = None):
        self.waypoints = np.asarray(waypoints, dtype=float)
        self.obstacles = tuple(obstacles)
        self.style = style or PusherStyle()
        self.path: np.ndarray | None = None
        self.progress = 0.0
        self.phase = "lift"
        self.drop: np.ndarray | None = None

    # --------------------------------------------------------------------------------------------- polyline
    def _prepare(self, cube_xy: np.ndarray) -> None:
        self.path = np.vstack([cube_xy[None], self.waypoints[1:]])
        seg = np.diff(self.path, axis=0)
        self._len = np.linalg.norm(seg, axis=1)
        self._cum = np.concatenate([[0.0], np.cumsum(self._len)])

    def _project(self, p: np.ndarray) -> float:
        best_s, best_d = 0.0, np.inf
        for i in range(len(self._len)):
            a, v, L = self.path[i], self.path[i + 1] - self.path[i], self._len[i]
            t = float(np.clip(np.dot(p - a, v) / L ** 2, 0.0, 1.0))
            d = float(np.linalg.norm(a + t * v - p))
            if d < best_d:
                best_d, best_s = d, self._cum[i] + t * L
        return best_s

    def _point(self, s: float) -> np.ndarray:
        if s >= self._cum[-1]:
            v = (self.path[-1] - self.path[-2]) / self._len[-1]
            return self.path[-1] + (s - self._cum[-1]) * v
        i = int(np.clip(np.searchsorted(self._cum, s, side="right") - 1, 0, len(self._len) - 1))
        return self.path[i] + (s - self._cum[i]) / self._len[i] * (self.path[i + 1] - self.path[i])

    # ------------------------------------------------------------------------------------------- geometry
    def _clear(self, p: np.ndarray, margin: float) -> bool:
        return all(o.distance(p) >= margin for o in self.obstacles)

    def _segment_clear(self, a: np.ndarray, b: np.ndarray, cube: np.ndarray, margin: float) -> bool:
        for t in np.linspace(0.0, 1.0, 9):
            q = a + t * (b - a)
            if not self._clear(q, margin):
                return False
            if np.linalg.norm(q - cube) < G.CUBE_HALF_SIZE * np.sqrt(2) + self._FINGER:
                return False
        return True

    def _drop_point(self, cube: np.ndarray, d: np.ndarray) -> np.ndarray:
        back = self.style.standoff
        q = cube - d * back
        while not self._clear(q, self.style.clearance) and back < self.style.standoff + 0.15:
            back += 0.005
            q = cube - d * back
        return q

    # ----------------------------------------------------------------------------------------------- call
    def __call__(self, state: np.ndarray) -> np.ndarray:
        st = self.style
        cube = np.asarray(state[G.STATE_CUBE_POS][:2], dtype=float)
        tcp = np.asarray(state[G.STATE_TCP_POS], dtype=float)
        if self.path is None:
            self._prepare(cube)
        self.progress = max(self.progress, self._project(cube))
        aim = self._point(self.progress + st.aim_ahead)
        d = aim - cube
        if np.linalg.norm(d) < 1e-6:
            d = self.path[-1] - self.path[-2]
        d = d / np.linalg.norm(d)
        n = np.array([-d[1], d[0]])
        place = cube - d * st.standoff
        r = tcp[:2] - cube
        along = -float(np.dot(r, d))  # > 0: behind the cube
        lat = float(np.dot(r, n))
        low = tcp[2] < st.z_push + 0.02

        # enter the push within ``lateral_tol`` of the line, keep pushing (and steering back) within 2.5 times that
        tol = st.lateral_tol * (2.5 if self.phase == "push" else 1.0)
        on_line = low and abs(lat) < tol and 0.01 < along < st.standoff + 0.04
        if on_line:
            self.phase = "push"
        elif self.phase == "push" or self.phase == "slide":
            # lost the line: slide if well behind and the way is clear, else lift
            if low and along > self._BEHIND and self._segment_clear(tcp[:2], place, cube, self._FINGER):
                self.phase = "slide"
            else:
                self.phase, self.drop = "lift", None
        elif self.phase == "descend" and tcp[2] < st.z_push + 0.01:
            self.phase = "slide"

        move = np.zeros(3)
        if self.phase == "push":
            catch_up = float(np.clip(along - st.standoff, 0.0, 0.01))
            move[:2] = d * (st.speed + catch_up) - n * float(np.clip(st.lateral_gain * lat, -0.004, 0.004))
            move[2] = APPROACH_GAIN * (st.z_push - tcp[2])
        elif self.phase == "slide":
            move[:2] = self._approach(place - tcp[:2])
            move[2] = APPROACH_GAIN * (st.z_push - tcp[2])
        else:
            if self.drop is None or np.linalg.norm(self.drop - self._drop_point(cube, d)) > 0.02:
                self.drop = self._drop_point(cube, d)
            horiz = self.drop - tcp[:2]
            if self.phase == "lift":
                move[2] = self._approach(st.z_travel - tcp[2])
                if tcp[2] > st.z_travel - 0.012:
                    self.phase = "travel"
            if self.phase == "travel":
                move[:2] = self._approach(horiz)
                move[2] = self._approach(st.z_travel - tcp[2])
                if np.linalg.norm(horiz) < 0.006:
                    self.phase = "descend"
            if self.phase == "descend":
                move[:2] = self._approach(horiz)
                move[2] = self._approach(st.z_push - tcp[2])
        action = move / (ACTION_SCALE * TRACKING)
        return np.concatenate([np.clip(action, -1.0, 1.0), [-1.0]]).astype(np.float32)

    def _approach(self, v):
        """The TCP motion for one step towards a target ``v`` away: a share of the way, at most ``max_step``."""
        v = APPROACH_GAIN * np.asarray(v, dtype=float)
        if v.ndim == 0:
            return float(np.clip(v, -self.style.max_step, self.style.max_step))
        return _clip_norm(v, self.style.max_step)


def _clip_norm(v: np.ndarray, m: float) -> np.ndarray:
    n = float(np.linalg.norm(v))
    return v if n <= m else v * (m / n)


# ------------------------------------------------------------------------------------------------ Push-Wall
#: how far beside the wall's centre line the Push-Wall routes pass (the cube crosses x = 0 about there)
PUSH_WALL_ROUTE_Y = 0.22


def push_wall_route(mode: str, route_y: float = PUSH_WALL_ROUTE_Y) -> np.ndarray:
    """The waypoints of ``mode`` after the cube's start: out to the wall's side, past it, into the goal."""
    s = G.MODE_SIGN[mode]
    return np.array([[-0.07, s * route_y], [0.05, s * route_y], [0.13, s * 0.02]])


def push_wall_obstacles():
    return (Box2D(tuple(G.WALL_CENTER[:2]), tuple(G.WALL_HALF_SIZES[:2])),)


def make_push_wall_expert(mode: str, rng: np.random.Generator, jitter: float = 0.01,
                          route_y: float = PUSH_WALL_ROUTE_Y) -> PolylinePusher:
    """The Push-Wall expert for ``mode``: the waypoints of :func:`push_wall_route`, each jittered by up to
    ``jitter`` (the last one, in the goal, by half of it)."""
    if mode not in G.MODES:
        raise ValueError(f"unknown Push-Wall mode {mode!r}; expected one of {G.MODES}")
    base = push_wall_route(mode, route_y)
    route = base + rng.uniform(-jitter, jitter, size=base.shape)
    route[-1] = base[-1] + rng.uniform(-jitter / 2, jitter / 2, 2)
    waypoints = np.vstack([G.CUBE_START[None], route])  # the first point becomes the cube's actual start
    return PolylinePusher(waypoints, push_wall_obstacles(), PusherStyle.sample(rng))


# --------------------------------------------------------------------------------------------- Push-Pillars
def push_pillars_route(mode: str, route_y: float | None = None) -> np.ndarray:
    """The waypoints of ``mode`` after the cube's start: first sideways to the route's y a little behind the
    pillars (x = -0.13), then straight forward past the pillar line and across the finish line (x = 0.10)."""
    y = PG.ROUTE_Y[mode] if route_y is None else float(route_y)
    return np.array([[-0.13, y], [0.10, y]])


def push_pillars_obstacles():
    return tuple(Cylinder2D((float(x), float(y)), PG.PILLAR_RADIUS) for x, y in PG.PILLAR_CENTERS)


#: the share of the waypoint jitter applied to the y of the gap routes: the gaps leave the cube only ~0.025 m
#: on each side
GAP_JITTER_SHARE = 0.3
#: the pushers' look-ahead range on Push-Pillars: longer than Push-Wall's, so that the cube settles on the
#: route's y before it reaches the pillars (with Push-Wall's 0.025-0.035 the cube overshoots the sideways turn
#: and drifts into the centre pillar in ~1 of 8 left-gap episodes)
PUSH_PILLARS_AIM_AHEAD = (0.04, 0.05)


def make_push_pillars_expert(mode: str, rng: np.random.Generator, jitter: float = 0.01) -> PolylinePusher:
    """The Push-Pillars expert for ``mode``: the waypoints of :func:`push_pillars_route`, each jittered by up to
    ``jitter`` in x and in y (the gap routes' y by :data:`GAP_JITTER_SHARE` of it, the same offset for both
    waypoints so that the cube runs straight through the gap), and a sampled :class:`PusherStyle` (look-ahead
    from :data:`PUSH_PILLARS_AIM_AHEAD`)."""
    if mode not in PG.MODES:
        raise ValueError(f"unknown Push-Pillars mode {mode!r}; expected one of {PG.MODES}")
    base = push_pillars_route(mode)
    route = base.copy()
    route[:, 0] += rng.uniform(-jitter, jitter, size=len(route))
    if mode in ("LG", "RG"):
        route[:, 1] += rng.uniform(-1.0, 1.0) * GAP_JITTER_SHARE * jitter
    else:
        route[:, 1] += rng.uniform(-jitter, jitter, size=len(route))
    waypoints = np.vstack([PG.CUBE_START[None], route])  # the first point becomes the cube's actual start
    style = PusherStyle.sample(rng, aim_ahead=PUSH_PILLARS_AIM_AHEAD)
    return PolylinePusher(waypoints, push_pillars_obstacles(), style)
