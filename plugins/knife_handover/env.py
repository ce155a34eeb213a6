"""The knife-handover gymnasium environment (MuJoCo): pick a knife up from the table and hand it to a person.

Control runs at 10 Hz: each ``step`` is ``scene.SUBSTEPS`` (25) physics steps of 4 ms.

Action (float32, 5): absolute end-effector targets ``[x, y, z, yaw, grip]``. ``x, y, z`` (m, world) are the
gripper's grasp point, clipped to ``WORKSPACE``; ``yaw`` (rad, clipped to ``[-pi, pi]``, not wrapped) turns the
gripper about +z; ``grip > 0`` closes the gripper, ``<= 0`` opens it. The gripper moves towards the target by
at most ``MAX_STEP_POS`` (m) and ``MAX_STEP_YAW`` (rad) per step, linearly over the substeps.

Grasping: when the gripper *closes* (the grip command switches from open to closed), the knife is grasped if
the grasp point is between the fingers: within ``GRASP_TOL_ALONG`` of the knife's grasp point along the knife,
``GRASP_TOL_ACROSS`` across it, ``GRASP_TOL_Z`` in height, and the knife axis within ``GRASP_TOL_YAW_DEG`` of
the gripper's local y axis (across the closing direction). The tolerances are those of a parallel-jaw gripper:
the fingers open to ``FINGER_OPEN`` either side of the centre line, so a handle (half width
``HANDLE_HALF_WIDTH``) up to 3 cm off the centre line or turned up to 30 degrees is caught, and closing pushes it
onto the centre line and squares it up (its offset along the knife is kept). Then a weld holds the knife in that
pose relative to the gripper until the gripper opens. A missed close leaves the fingers shut on nothing (the
opening goes to 0); only reopening and closing again can grasp.

Observations (dict):

* ``"image"``: uint8 ``(H, W, 3)`` from the fixed ``front`` camera (above the table's -y side, framing the knife's
  start region and the hand);
* ``"wrist_image"``: uint8 ``(H, W, 3)`` from the gripper's ``wrist`` camera (if ``wrist_camera``);
* ``"state"``: float32 ``[x, y, z, yaw, opening, grasped]`` of the gripper (``opening``: m between the fingers);
* ``"instruction"``: ``encode_instruction(INSTRUCTION)`` (uint8, 128).

With ``observe_images=False`` the image keys are left out (state-only, and much faster).

``info``: ``"is_success"`` (the handover pose of ``geometry.at_handover`` held for ``geometry.HOLD_STEPS``
steps; the episode then terminates), ``"state"`` (the privileged float64 vector of ``geometry``),
``"grasped"``, ``"at_handover"``, ``"grasp_attempts"``. A knife that falls off the table ends the episode as a
failure.

Resets (``reset(seed=s)`` is deterministic in ``s`` and the split): the knife lies flat with its origin at
``(x, y)`` uniform in ``RESETS[split]["knife_x"] x ["knife_y"]`` and its blade pointing to ``+y`` (towards the
robot's left) within ``+-yaw_half`` of ``KNIFE_YAW_CENTRE``, so the blade tip is on the left and presenting
either end to the hand (at ``+x``) takes a turn of about 90 degrees, one way or the other. The hand's palm is
at ``HAND_NOMINAL`` plus a uniform offset within ``HAND_JITTER``; the gripper starts open at ``EE_HOME`` (plus
``EE_JITTER``) with yaw 0. ``options={"knife": (x, y, yaw), "hand": (x, y, z)}`` sets them explicitly.
"""

from __future__ import annotations

import os
from typing import ClassVar

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from more_framework.plugin_api import INSTRUCTION_BYTES, encode_instruction

from . import geometry as G
from . import scene as S

INSTRUCTION = "hand the knife to the person"

KNIFE_YAW_CENTRE = np.pi / 2
RESETS = {
    "eval": {"knife_x": (-0.10, 0.06), "knife_y": (-0.08, 0.08), "yaw_half": 0.45},
    # wider starts for robustness checks: halfway from the evaluation's ranges to the demonstrations'
    "eval_wide": {"knife_x": (-0.11, 0.07), "knife_y": (-0.09, 0.09), "yaw_half": 0.50},
    "demo": {"knife_x": (-0.12, 0.08), "knife_y": (-0.10, 0.10), "yaw_half": 0.55},
}
HAND_NOMINAL = np.array([0.52, 0.0, 0.20])
HAND_JITTER = np.array([0.02, 0.04, 0.02])
EE_HOME = np.array([-0.15, 0.0, 0.28])
EE_JITTER = np.array([0.01, 0.01, 0.01])

WORKSPACE_LOW = np.array([-0.30, -0.35, 0.005, -np.pi, -1.0])
WORKSPACE_HIGH = np.array([0.60, 0.35, 0.45, np.pi, 1.0])
MAX_STEP_POS = 0.04
MAX_STEP_YAW = 0.30

GRASP_TOL_ALONG = 0.03
GRASP_TOL_ACROSS = 0.03    # < FINGER_OPEN - HANDLE_HALF_WIDTH (0.032): a finger does not land on it
GRASP_TOL_Z = 0.012
GRASP_TOL_YAW_DEG = 30.0   # closing fingers square a handle turned this far


def sample_reset(split: str, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Knife ``(x, y, yaw)``, palm ``(x, y, z)`` and gripper start ``(x, y, z)`` for one reset of ``split``."""
    if split not in RESETS:
        raise ValueError(f"unknown knife-handover reset split {split!r}; expected one of {sorted(RESETS)}")
    r = RESETS[split]
    knife = np.array([rng.uniform(*r["knife_x"]), rng.uniform(*r["knife_y"]),
                      KNIFE_YAW_CENTRE + rng.uniform(-r["yaw_half"], r["yaw_half"])])
    hand = HAND_NOMINAL + rng.uniform(-HAND_JITTER, HAND_JITTER)
    ee = EE_HOME + rng.uniform(-EE_JITTER, EE_JITTER)
    return knife, hand, ee


class KnifeHandoverEnv(gym.Env):
    """The knife handover in MuJoCo (see the module docstring for actions, observations and resets)."""

    metadata: ClassVar[dict] = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(self, split: str = "eval", render_mode: str | None = None, max_episode_steps: int = 100,
                 image_size: int = 64, wrist_camera: bool = True, observe_images: bool = True,
                 render_size: tuple[int, int] = (240, 320)):
        if "MUJOCO_GL" not in os.environ and not os.environ.get("DISPLAY"):
            os.environ["MUJOCO_GL"] = "egl"  # headless: render offscreen (read when mujoco is first imported)
        import mujoco

        if split not in RESETS:
            raise ValueError(f"unknown knife-handover reset split {split!r}; expected one of {sorted(RESETS)}")
        self._mj = mujoco
        self.split = split
        self.render_mode = render_mode
        self.max_episode_steps = int(max_episode_steps)
        self.image_size = int(image_size)
        self.wrist_camera = bool(wrist_camera)
        self.observe_images = bool(observe_images)
        self.render_size = tuple(render_size)
        self.model = mujoco.MjModel.from_xml_string(S.build_mjcf())
        self.data = mujoco.MjData(self.model)
        m = self.model
        self._knife_body = m.body("knife").id
        self._ee_mocap = m.body_mocapid[m.body("ee").id]
        self._hand_mocap = m.body_mocapid[m.body("hand").id]
        self._palm_site = m.site("palm").id
        self._knife_qadr = m.jnt_qposadr[m.joint("knife").id]
        self._knife_dadr = m.jnt_dofadr[m.joint("knife").id]
        self._finger_qadr = [m.jnt_qposadr[m.joint(n).id] for n in ("finger_l", "finger_r")]
        self._weld = m.equality("grasp").id
        self._renderer = None
        self._view_renderer = None
        self._instruction = encode_instruction(INSTRUCTION)

        n = self.image_size
        obs = {
            "state": spaces.Box(-np.inf, np.inf, shape=(6,), dtype=np.float32),
            "instruction": spaces.Box(0, 255, shape=(INSTRUCTION_BYTES,), dtype=np.uint8),
        }
        if self.observe_images:
            obs["image"] = spaces.Box(0, 255, shape=(n, n, 3), dtype=np.uint8)
            if self.wrist_camera:
                obs["wrist_image"] = spaces.Box(0, 255, shape=(n, n, 3), dtype=np.uint8)
        self.observation_space = spaces.Dict(obs)
        self.action_space = spaces.Box(WORKSPACE_LOW.astype(np.float32), WORKSPACE_HIGH.astype(np.float32),
                                       dtype=np.float32)
        self._cmd_pos = EE_HOME.copy()
        self._cmd_yaw = 0.0
        self._closed = False
        self._t = 0
        self._hold = 0
        self._attempts = 0

    # ------------------------------------------------------------------------------------------ gym API
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        mj, m, d = self._mj, self.model, self.data
        knife, hand, ee = sample_reset(self.split, self.np_random)
        if options:
            if "knife" in options:
                knife = np.asarray(options["knife"], float)
            if "hand" in options:
                hand = np.asarray(options["hand"], float)
            if "ee" in options:
                ee = np.asarray(options["ee"], float)
        mj.mj_resetData(m, d)
        a = self._knife_qadr
        d.qpos[a:a + 3] = [knife[0], knife[1], S.KNIFE_HALF_HEIGHT]
        d.qpos[a + 3:a + 7] = G.yaw_quat(knife[2])
        for q in self._finger_qadr:
            d.qpos[q] = S.FINGER_OPEN
        d.ctrl[:] = S.FINGER_OPEN
        d.eq_active[self._weld] = 0
        d.mocap_pos[self._hand_mocap] = hand
        self._cmd_pos = np.clip(ee, WORKSPACE_LOW[:3], WORKSPACE_HIGH[:3])
        self._cmd_yaw = 0.0
        self._set_ee(self._cmd_pos, self._cmd_yaw)
        mj.mj_forward(m, d)
        self._closed = False
        self._t = 0
        self._hold = 0
        self._attempts = 0
        state = self._state()
        return self._obs(state), self._info(state, False)

    def step(self, action):
        mj, m, d = self._mj, self.model, self.data
        a = np.asarray(action, dtype=np.float64).reshape(-1)
        if a.size != 5:
            raise ValueError(f"a knife-handover action is [x, y, z, yaw, grip] (5 numbers), got {a.size}")
        a = np.nan_to_num(a)
        a = np.clip(a, WORKSPACE_LOW, WORKSPACE_HIGH)
        delta = a[:3] - self._cmd_pos
        norm = np.linalg.norm(delta)
        if norm > MAX_STEP_POS:
            delta *= MAX_STEP_POS / norm
        dyaw = float(np.clip(a[3] - self._cmd_yaw, -MAX_STEP_YAW, MAX_STEP_YAW))
        close = bool(a[4] > 0.0)
        closing = close and not self._closed
        grasped = bool(d.eq_active[self._weld])
        if not close:
            if grasped:
                d.eq_active[self._weld] = 0
                grasped = False
            d.ctrl[:] = S.FINGER_OPEN
        elif closing or grasped:
            d.ctrl[:] = S.FINGER_HELD  # closing on the knife, if it is there (decided after the motion)
        start_pos, start_yaw = self._cmd_pos.copy(), self._cmd_yaw
        for k in range(1, S.SUBSTEPS + 1):
            f = k / S.SUBSTEPS
            self._set_ee(start_pos + f * delta, start_yaw + f * dyaw)
            mj.mj_step(m, d)
        self._cmd_pos = start_pos + delta
        self._cmd_yaw = start_yaw + dyaw
        if closing:
            self._attempts += 1
            if self._grasp_ok():
                self._weld_now()
            else:
                d.ctrl[:] = 0.0  # missed: the fingers close on nothing
        self._closed = close
        self._t += 1
        state = self._state()
        at = G.at_handover(state)
        self._hold = self._hold + 1 if at else 0
        success = self._hold >= G.HOLD_STEPS
        fell = bool(state[G.KNIFE_POS][2] < -0.1)
        terminated = success or fell
        truncated = (not terminated) and self._t >= self.max_episode_steps
        info = self._info(state, success)
        info["at_handover"] = at
        return self._obs(state), float(success), terminated, truncated, info

    def render(self):
        if self._view_renderer is None:
            h, w = self.render_size
            self._view_renderer = self._mj.Renderer(self.model, h, w)
        self._view_renderer.update_scene(self.data, camera="overview")
        return self._view_renderer.render().copy()

    def close(self):
        for r in (self._renderer, self._view_renderer):
            if r is not None:
                r.close()
        self._renderer = self._view_renderer = None

    # ------------------------------------------------------------------------------------------ internals
    def _set_ee(self, pos: np.ndarray, yaw: float) -> None:
        self.data.mocap_pos[self._ee_mocap] = pos
        self.data.mocap_quat[self._ee_mocap] = G.yaw_quat(yaw)

    def _grasp_frame(self) -> tuple[np.ndarray, np.ndarray]:
        """-> (the knife's horizontal axis, the gripper's offset from the knife's grasp point)."""
        d = self.data
        u = d.xmat[self._knife_body].reshape(3, 3)[:, 0]
        r = self._cmd_pos - (d.xpos[self._knife_body] + S.GRASP_LOCAL_X * u)
        return u[:2] / max(np.linalg.norm(u[:2]), 1e-9), r

    def _grasp_ok(self) -> bool:
        """Is the knife's grasp point between the closing fingers (the tolerances of the module docstring)?"""
        uh, r = self._grasp_frame()
        along = abs(float(np.dot(r[:2], uh)))
        across = abs(float(r[0] * -uh[1] + r[1] * uh[0]))
        closing_dir = np.array([np.cos(self._cmd_yaw), np.sin(self._cmd_yaw)])
        misalign = abs(float(np.dot(uh, closing_dir)))  # sin of the angle to the gripper's local y
        return (along < GRASP_TOL_ALONG and across < GRASP_TOL_ACROSS and abs(r[2]) < GRASP_TOL_Z
                and misalign < np.sin(np.radians(GRASP_TOL_YAW_DEG)))

    def _centre_knife(self) -> None:
        """What closing parallel jaws do to a caught handle: turn the knife flat onto the gripper's local y axis
        (the nearer of its two directions) about the grasp point and push it onto the centre line; the offset
        along the knife and the height are kept."""
        mj, d = self._mj, self.data
        uh, r = self._grasp_frame()
        y_axis = np.array([-np.sin(self._cmd_yaw), np.cos(self._cmd_yaw)])
        new_u = y_axis if float(np.dot(uh, y_axis)) >= 0 else -y_axis
        along = float(np.dot(r[:2], uh))
        origin = self._cmd_pos[:2] - along * new_u - S.GRASP_LOCAL_X * new_u
        a = self._knife_qadr
        d.qpos[a:a + 2] = origin
        d.qpos[a + 3:a + 7] = G.yaw_quat(float(np.arctan2(new_u[1], new_u[0])))
        d.qvel[self._knife_dadr:self._knife_dadr + 6] = 0.0
        mj.mj_forward(self.model, d)

    def _weld_now(self) -> None:
        """Centre the caught knife between the fingers and switch the grasp weld on, keeping that pose relative
        to the gripper."""
        self._centre_knife()
        mj, m, d = self._mj, self.model, self.data
        ee_body = m.body("ee").id
        R = d.xmat[ee_body].reshape(3, 3)
        relpos = R.T @ (d.xpos[self._knife_body] - d.xpos[ee_body])
        qinv, relq = np.zeros(4), np.zeros(4)
        mj.mju_negQuat(qinv, d.xquat[ee_body])
        mj.mju_mulQuat(relq, qinv, d.xquat[self._knife_body])
        m.eq_data[self._weld, 3:6] = relpos
        m.eq_data[self._weld, 6:10] = relq
        d.eq_active[self._weld] = 1
        d.ctrl[:] = S.FINGER_HELD

    def _state(self) -> np.ndarray:
        d = self.data
        s = np.zeros(G.STATE_DIM)
        s[G.KNIFE_POS] = d.xpos[self._knife_body]
        s[G.KNIFE_QUAT] = d.xquat[self._knife_body]
        s[G.HAND_POS] = d.site_xpos[self._palm_site]
        s[G.EE_POS] = self._cmd_pos
        s[G.EE_YAW] = self._cmd_yaw
        s[G.OPENING] = sum(d.qpos[q] for q in self._finger_qadr)
        s[G.GRASPED] = float(d.eq_active[self._weld])
        s[G.BLADE_AXIS] = d.xmat[self._knife_body].reshape(3, 3)[:, 0]
        return s

    def _obs(self, state: np.ndarray) -> dict:
        obs = {
            "state": np.r_[state[G.EE_POS], state[G.EE_YAW], state[G.OPENING], state[G.GRASPED]].astype(np.float32),
            "instruction": self._instruction.copy(),
        }
        if self.observe_images:
            if self._renderer is None:
                self._renderer = self._mj.Renderer(self.model, self.image_size, self.image_size)
            self._renderer.update_scene(self.data, camera="front")
            obs["image"] = self._renderer.render().copy()
            if self.wrist_camera:
                self._renderer.update_scene(self.data, camera="wrist")
                obs["wrist_image"] = self._renderer.render().copy()
        return obs

    def _info(self, state: np.ndarray, success: bool) -> dict:
        return {"is_success": bool(success), "state": state, "grasped": bool(state[G.GRASPED] > 0.5),
                "at_handover": False, "grasp_attempts": int(self._attempts)}
