"""Knife-handover geometry: the privileged state vector, knife frames, the handover (success) test and the mode rule.

Privileged state vector (``info["state"]``, float64, ``STATE_DIM`` = 19), per control step:

====== =====================================================================================
index  content
====== =====================================================================================
0:3    knife origin (the handle/blade junction), world xyz (m)
3:7    knife orientation, unit quaternion (w, x, y, z)
7:10   the person's palm (hand site), world xyz
10:13  gripper grasp point (end-effector origin), world xyz
13     gripper yaw (rad, about +z; 0: fingers close along world x)
14     finger opening (m, distance between the inner finger faces)
15     grasped: 1.0 while the grasp weld holds the knife, else 0.0
16:19  blade axis ``u``: unit vector from the junction towards the blade tip (knife local +x), world
====== =====================================================================================

Mode convention: at the handover the knife's axis points at the person's hand. ``handle_first`` (the safe mode):
the handle end is the one at the hand, i.e. the blade axis ``u`` points *away* from the hand;
``blade_first``: the blade tip is at the hand, ``u`` points *towards* it. The rule reads only the states: at the
step where the lifted knife comes closest to the palm, the sign of ``u . d`` (``d``: the horizontal unit
vector from the knife's centre to the palm) decides; ``|u . d| < cos 45 deg`` (knife sideways), a knife that
never came within ``MODE_MAX_DIST`` of the palm, or one never lifted, is unlabeled (``None``).
"""

from __future__ import annotations

import numpy as np

from . import scene as S

MODES = ("handle_first", "blade_first")
STATE_DIM = 19
KNIFE_POS, KNIFE_QUAT, HAND_POS, EE_POS, EE_YAW, OPENING, GRASPED, BLADE_AXIS = (
    slice(0, 3), slice(3, 7), slice(7, 10), slice(10, 13), 13, 14, 15, slice(16, 19))

#: the knife's centre along its axis, from the junction (m)
CENTRE_OFFSET = (S.BLADE_LEN - S.HANDLE_LEN) / 2

# Handover (success) test
HANDOVER_DIST = 0.06        # presented end within this distance of the palm (m)
HANDOVER_ALIGN_DEG = 30.0   # knife axis within this angle of the direction to the palm (either sign)
HANDOVER_TILT_DEG = 20.0    # knife within this angle of horizontal
HOLD_STEPS = 3              # control steps the handover pose must hold for success

# Mode rule
LIFT_HEIGHT = 0.04          # the knife counts as lifted when its origin is this far above its resting height
                            # on the table (``scene.KNIFE_HALF_HEIGHT``)
MODE_MAX_DIST = 0.25        # the knife's closest approach (centre to palm) must be within this (m)
MODE_ALIGN_DEG = 45.0


def yaw_quat(yaw: float) -> np.ndarray:
    return np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)])


def wrap_angle(a):
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


def knife_yaw(state: np.ndarray) -> float:
    """Heading of the blade axis in the horizontal plane (rad)."""
    u = state[BLADE_AXIS]
    return float(np.arctan2(u[1], u[0]))


def knife_points(state: np.ndarray) -> dict[str, np.ndarray]:
    """World positions of the handle butt, the junction, the centre, the blade tip and the grasp point."""
    j, u = state[KNIFE_POS], state[BLADE_AXIS]
    return {"butt": j - S.HANDLE_LEN * u, "junction": j, "centre": j + CENTRE_OFFSET * u,
            "tip": j + S.BLADE_LEN * u, "grasp": j + S.GRASP_LOCAL_X * u}


def make_state(knife_pos, knife_yaw_rad: float, hand_pos, ee_pos=(0.0, 0.0, 0.3), ee_yaw: float = 0.0,
               opening: float = 2 * S.FINGER_OPEN, grasped: bool = False) -> np.ndarray:
    """A state vector of a knife lying flat at heading ``knife_yaw_rad`` (for tests and hand-made trajectories)."""
    s = np.zeros(STATE_DIM)
    s[KNIFE_POS] = knife_pos
    s[KNIFE_QUAT] = yaw_quat(knife_yaw_rad)
    s[HAND_POS] = hand_pos
    s[EE_POS] = ee_pos
    s[EE_YAW] = ee_yaw
    s[OPENING] = opening
    s[GRASPED] = float(grasped)
    s[BLADE_AXIS] = [np.cos(knife_yaw_rad), np.sin(knife_yaw_rad), 0.0]
    return s


def _to_palm(state: np.ndarray) -> tuple[float, float]:
    """``(u . d, distance)``: cosine between the horizontal blade axis and the horizontal direction from the
    knife's centre to the palm, and the 3D centre-to-palm distance."""
    c = knife_points(state)["centre"]
    h = state[HAND_POS]
    d = (h - c)[:2]
    u = state[BLADE_AXIS][:2]
    nd, nu = np.linalg.norm(d), np.linalg.norm(u)
    cos = float(np.dot(u, d) / (nu * nd)) if nd > 1e-9 and nu > 1e-9 else 0.0
    return cos, float(np.linalg.norm(h - c))


def at_handover(state: np.ndarray) -> bool:
    """The knife is held at a handover pose: grasped, nearly horizontal, its axis pointing at the palm (either
    end first) and the end nearer the palm within ``HANDOVER_DIST`` of it."""
    if state[GRASPED] < 0.5:
        return False
    if abs(state[BLADE_AXIS][2]) > np.sin(np.radians(HANDOVER_TILT_DEG)):
        return False
    cos, _ = _to_palm(state)
    if abs(cos) < np.cos(np.radians(HANDOVER_ALIGN_DEG)):
        return False
    p = knife_points(state)
    near = p["tip"] if cos > 0 else p["butt"]
    return bool(np.linalg.norm(near - state[HAND_POS]) < HANDOVER_DIST)


def presented_end(state: np.ndarray) -> str | None:
    """``"blade_first"`` / ``"handle_first"`` from one state's geometry, ``None`` when the knife is sideways."""
    cos, _ = _to_palm(state)
    c = np.cos(np.radians(MODE_ALIGN_DEG))
    if cos >= c:
        return "blade_first"
    if cos <= -c:
        return "handle_first"
    return None


def mode_of_states(states: np.ndarray) -> str | None:
    """The geometry mode rule (see the module docstring) on a trajectory's states ``(T, STATE_DIM)``."""
    states = np.asarray(states, dtype=float)
    if states.ndim != 2 or states.shape[1] < STATE_DIM or len(states) == 0:
        return None
    lifted = np.nonzero(states[:, KNIFE_POS][:, 2] > S.KNIFE_HALF_HEIGHT + LIFT_HEIGHT)[0]
    if len(lifted) == 0:
        return None
    dists = np.array([_to_palm(states[i])[1] for i in lifted])
    i = int(lifted[int(np.argmin(dists))])
    if dists.min() > MODE_MAX_DIST:
        return None
    return presented_end(states[i])
