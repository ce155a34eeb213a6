"""A scripted knife-handover expert: grasp the knife, then turn it handle-first or blade-first and present it.

Closed loop on the privileged state (``info["state"]``, layout in ``geometry``); it returns the env's absolute
targets ``[x, y, z, yaw, grip]``, each a bounded step from the current gripper pose (its own speed).

Phases, the first four shared by both modes (mode-independent, so the mode is decided only after the grasp):

1. ``approach``: above the knife's grasp point at a hover height, the gripper's yaw turned so the fingers close
   across the knife;
2. ``descend`` to the knife;
3. ``close`` and wait a step or two; if the grasp missed (the ``grasped`` flag stayed 0): ``retreat`` (open, rise
   to the hover height) and start again at ``approach``;
4. ``lift`` towards the carrying height;
5. ``turn`` (mode-specific): once the knife is clear of the table, rotate it to the presentation heading
   (``handle_first``: blade pointing away from the person, ``-x``; ``blade_first``: towards them, ``+x``),
   about 90 degrees one way or the other; when most of the turn is done, start moving so that the presented end
   (handle butt or blade tip) comes to rest a few centimetres in front of the palm; hold there.

Per-episode variation (``ExpertStyle``, drawn from ``rng`` in a fixed order whatever the mode, so two modes'
experts built from equally seeded generators act identically until the turn): speeds, hover and carrying
heights, the grasp offset on the handle, when the turn starts and when the move to the hand begins, the
presentation heading, gap and height. In a fraction ``MISS_PROB`` of the episodes the first close is made
misaligned (off across the knife, or turned), misses, and the demonstration shows the recovery: reopen, rise,
realign, close again.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import geometry as G
from . import scene as S

MISS_PROB = 0.3
OPEN, CLOSE = -1.0, 1.0


@dataclass
class ExpertStyle:
    """Per-episode randomness of the expert (drawn once per episode, independent of the mode)."""

    speed: float = 0.03             # m per control step
    yaw_speed: float = 0.2          # rad per control step
    hover: float = 0.09             # hover height above the knife before descending (m)
    along: float = 0.0              # grasp offset along the knife from its grasp point (m)
    across: float = 0.0             # grasp offset across the knife (m)
    dz: float = 0.0                 # grasp height offset (m)
    yaw_err: float = 0.0            # grasp yaw offset (rad)
    settle: float = 0.005           # xy tolerance before descending (m)
    close_wait: int = 1             # steps to keep closed before checking the grasp
    miss_across: float = 0.0        # extra across offset of the first close (m); 0: no deliberate miss
    miss_yaw: float = 0.0           # extra yaw of the first close (rad)
    carry_z: float = 0.19           # carrying height of the grasp point (m)
    turn_start: float = 0.045       # knife height above its rest when the turn starts (m)
    move_frac: float = 0.5          # start moving to the hand when this fraction of the turn remains
    present_yaw: float = 0.0        # presentation heading offset (rad)
    present_gap: float = 0.03       # presented end to palm, along -x (m)
    present_dz: float = 0.0         # presented end height relative to the palm (m)

    @classmethod
    def sample(cls, rng: np.random.Generator) -> ExpertStyle:
        st = cls(
            speed=float(rng.uniform(0.022, 0.035)),
            yaw_speed=float(rng.uniform(0.15, 0.25)),
            hover=float(rng.uniform(0.07, 0.11)),
            along=float(rng.uniform(-0.008, 0.008)),
            across=float(rng.uniform(-0.003, 0.003)),
            dz=float(rng.uniform(-0.002, 0.004)),
            yaw_err=float(rng.uniform(-0.05, 0.05)),
            settle=float(rng.uniform(0.003, 0.007)),
            close_wait=int(rng.integers(1, 3)),
            carry_z=float(rng.uniform(0.16, 0.22)),
            turn_start=float(rng.uniform(0.045, 0.07)),
            move_frac=float(rng.uniform(0.3, 0.8)),
            present_yaw=float(rng.uniform(-0.08, 0.08)),
            present_gap=float(rng.uniform(0.02, 0.035)),
            present_dz=float(rng.uniform(-0.02, 0.01)),
        )
        miss, kind, size, sign = rng.random(), rng.random(), rng.uniform(0.0, 1.0), rng.choice([-1.0, 1.0])
        if miss < MISS_PROB:
            if kind < 0.5:
                st.miss_across = float(sign * (0.036 + 0.012 * size))  # beyond the 3 cm the jaws catch
            else:
                st.miss_yaw = float(sign * (0.60 + 0.15 * size))  # beyond the 30 degrees they square
        return st


def _toward(cur: np.ndarray, goal: np.ndarray, step: float) -> np.ndarray:
    d = goal - cur
    n = np.linalg.norm(d)
    return goal.copy() if n <= step else cur + d * (step / n)


class KnifeHandoverExpert:
    """Closed-loop scripted expert for one episode; call with the privileged state, get an action."""

    def __init__(self, mode: str, rng: np.random.Generator | None = None, style: ExpertStyle | None = None):
        if mode not in G.MODES:
            raise ValueError(f"unknown knife-handover mode {mode!r}; expected one of {G.MODES}")
        self.mode = mode
        self.rng = rng if rng is not None else np.random.default_rng()
        self.style = style or ExpertStyle.sample(self.rng)
        self.phase = "approach"
        self.attempt = 0
        self._wait = 0
        self._yaw_goal: float | None = None
        self._turn_total = 1.0
        self._grasp_target: np.ndarray | None = None
        self._grasp_yaw = 0.0

    # ------------------------------------------------------------------------------------------- helpers
    def _plan_grasp(self, s: np.ndarray) -> None:
        """Grasp point and yaw for this attempt (the deliberate miss only on the first)."""
        st = self.style
        u = s[G.BLADE_AXIS].copy()
        u[2] = 0.0
        u /= np.linalg.norm(u)
        perp = np.array([-u[1], u[0], 0.0])
        miss_across = st.miss_across if self.attempt == 0 else 0.0
        miss_yaw = st.miss_yaw if self.attempt == 0 else 0.0
        p = G.knife_points(s)["grasp"] + (st.along * u) + (st.across + miss_across) * perp
        self._grasp_target = np.array([p[0], p[1], s[G.KNIFE_POS][2] + st.dz])
        yaw = float(G.wrap_angle(np.arctan2(u[1], u[0]) - np.pi / 2))
        if yaw > np.pi / 2:          # the gripper is symmetric: take the closer of the two equivalent yaws
            yaw -= np.pi
        elif yaw <= -np.pi / 2:
            yaw += np.pi
        self._grasp_yaw = yaw + st.yaw_err + miss_yaw

    def _act(self, s, pos_goal, yaw_goal, grip, speed=None) -> np.ndarray:
        st = self.style
        cur, yaw = s[G.EE_POS], float(s[G.EE_YAW])
        p = _toward(cur, np.asarray(pos_goal, float), st.speed if speed is None else speed)
        y = yaw + float(np.clip(yaw_goal - yaw, -st.yaw_speed, st.yaw_speed))
        return np.array([p[0], p[1], p[2], y, grip], dtype=np.float32)

    def _handover_target(self, s: np.ndarray) -> np.ndarray:
        """Where the gripper must be, once the turn is finished, for the presented end to sit at the palm."""
        st = self.style
        pts = G.knife_points(s)
        end = pts["butt"] if self.mode == "handle_first" else pts["tip"]
        r = end - s[G.EE_POS]
        delta = self._yaw_goal - float(s[G.EE_YAW])
        c, sn = np.cos(delta), np.sin(delta)
        r = np.array([c * r[0] - sn * r[1], sn * r[0] + c * r[1], r[2]])
        want = s[G.HAND_POS] + np.array([-st.present_gap, 0.0, st.present_dz])
        return want - r

    # ------------------------------------------------------------------------------------------ the call
    def __call__(self, s: np.ndarray) -> np.ndarray:
        st = self.style
        s = np.asarray(s, dtype=float)
        grasped = s[G.GRASPED] > 0.5
        cur = s[G.EE_POS]
        knife_z = float(s[G.KNIFE_POS][2])

        if self.phase in ("lift", "turn") and not grasped:
            self.phase = "retreat"
        if self.phase == "approach":
            if self._grasp_target is None:
                self._plan_grasp(s)
            hover = self._grasp_target + np.array([0.0, 0.0, st.hover])
            if (np.linalg.norm(cur[:2] - hover[:2]) < st.settle and abs(cur[2] - hover[2]) < 0.02
                    and abs(float(s[G.EE_YAW]) - self._grasp_yaw) < 0.03):
                self.phase = "descend"
            else:
                return self._act(s, hover, self._grasp_yaw, OPEN)
        if self.phase == "descend":
            if abs(cur[2] - self._grasp_target[2]) < 0.002 and np.linalg.norm(cur[:2] - self._grasp_target[:2]) \
                    < 0.002:
                self.phase = "close"
                self._wait = 0
            else:
                return self._act(s, self._grasp_target, self._grasp_yaw, OPEN, speed=0.8 * st.speed)
        if self.phase == "close":
            if self._wait <= st.close_wait:
                self._wait += 1
                return self._act(s, self._grasp_target, self._grasp_yaw, CLOSE)
            self.phase = "lift" if grasped else "retreat"
        if self.phase == "retreat":
            up = np.array([cur[0], cur[1], knife_z + st.hover])
            if abs(cur[2] - up[2]) < 0.01:
                self.attempt += 1
                self._grasp_target = None
                self.phase = "approach"
                self._plan_grasp(s)
                hover = self._grasp_target + np.array([0.0, 0.0, st.hover])
                return self._act(s, hover, self._grasp_yaw, OPEN)
            return self._act(s, up, float(s[G.EE_YAW]), OPEN)
        if self.phase == "lift":
            if knife_z > S.KNIFE_HALF_HEIGHT + st.turn_start:
                self.phase = "turn"
                heading = G.knife_yaw(s)
                present = (np.pi if self.mode == "handle_first" else 0.0) + st.present_yaw
                delta = float(G.wrap_angle(present - heading))
                self._yaw_goal = float(np.clip(float(s[G.EE_YAW]) + delta, -np.pi, np.pi))
                self._turn_total = max(abs(delta), 1e-6)
            else:
                return self._act(s, [cur[0], cur[1], st.carry_z], float(s[G.EE_YAW]), CLOSE)
        # turn and present
        remaining = abs(self._yaw_goal - float(s[G.EE_YAW]))
        if remaining > st.move_frac * self._turn_total:
            goal = np.array([cur[0], cur[1], st.carry_z])
        else:
            goal = self._handover_target(s)
        return self._act(s, goal, self._yaw_goal, CLOSE)


def make_expert(mode: str, rng: np.random.Generator):
    """``expert(obs, info) -> action`` for the task interface."""
    expert = KnifeHandoverExpert(mode, rng)
    return lambda obs, info: expert(info["state"])
