"""The quadruped navigation gymnasium environment: a Unitree Go1 walking past a pillar to a goal (MuJoCo).

The robot is the Go1 of MuJoCo Playground's joystick task, walked by the frozen Brax-PPO gait
(:mod:`.gait.controller`) at its 50 Hz control rate. The policy being edited is the high-level one:

* **Action** (float32, 3): a body-frame command ``(v_x, v_y, yaw rate)`` (m/s, m/s, rad/s), clipped to the range the
  gait was trained on. Each ``step`` holds it for ``DECIMATION`` (5) gait steps: the high level runs at 10 Hz.
* **Observations** (dict): ``"image"``, uint8 ``(H, W, 3)`` from the fixed ``overhead`` camera (the whole course,
  x right, y up; the pillar red, the goal green); ``"state"``, float32 ``[cos yaw, sin yaw, v_x, v_y, yaw rate]``
  (heading and body-frame velocities, what an IMU with a compass gives; the position comes from the image). With
  ``observe_images=False`` the image is left out.
* ``info``: ``"is_success"`` (base within ``SUCCESS_RADIUS`` of the goal point; the episode then terminates),
  ``"state"`` (``geometry.STATE_FIELDS``), ``"collided"`` (any robot geometry touched the pillar: the episode ends,
  a failure; the pillar itself is not simulated as a contact, the gait was never trained against obstacles),
  ``"fell"`` (trunk below 0.15 m or tipped past 60 degrees: failure), ``"left_arena"``.
* **Resets** (``reset(seed=s)``, deterministic in ``s`` and the split): the base at ``geometry.sample_reset``
  (Playground's standing ``home`` pose, turned to the start yaw), then ``SETTLE_STEPS`` gait steps at a zero command
  before the first observation.
"""

from __future__ import annotations

import os
from typing import ClassVar

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from . import geometry as G
from .gait.controller import Gait, GaitController

DECIMATION = 5
SETTLE_STEPS = 10
TRUNK_MIN_Z = 0.15
MIN_UP_Z = 0.5  # cos(60 degrees)
ROBOT_RGBA = {"trunk": (0.15, 0.25, 0.75, 1.0), "other": (0.25, 0.25, 0.25, 1.0)}


def build_model(robot_xml: str):
    """The gait's robot with the course added: pillar, goal marker (a mocap body), overhead camera, lights.

    Only visual elements and a massless mocap body are added; the robot's dynamics are those of ``robot_xml``
    (tests/test_quadruped.py replays the gait export's reference states on this model)."""
    import mujoco

    spec = mujoco.MjSpec.from_string(robot_xml)
    trunk = spec.body("trunk")
    robot_bodies = {trunk.name} | {b.name for b in _descendants(trunk)}
    for geom in spec.geoms:
        if geom.parent.name in robot_bodies:
            geom.group = 0  # the collision primitives are what is drawn (the visual meshes were left out)
            geom.rgba = ROBOT_RGBA["trunk"] if geom.parent.name == "trunk" else ROBOT_RGBA["other"]
    world = spec.worldbody
    spec.add_material(name="matte", specular=0.0, shininess=0.0)
    world.add_geom(name="pillar", type=mujoco.mjtGeom.mjGEOM_CYLINDER, material="matte",
                   size=[G.PILLAR_RADIUS, G.PILLAR_HEIGHT / 2, 0], pos=[*G.PILLAR_XY, G.PILLAR_HEIGHT / 2],
                   rgba=[0.85, 0.15, 0.1, 1], contype=0, conaffinity=0)
    goal = world.add_body(name="goal", mocap=True, pos=[G.GOAL_X, 0, 0.005])
    goal.add_geom(name="goal", type=mujoco.mjtGeom.mjGEOM_CYLINDER, size=[G.SUCCESS_RADIUS, 0.004, 0],
                  rgba=[0.1, 0.75, 0.2, 1], contype=0, conaffinity=0)
    centre_x = 2.45  # frames x in [0, 4.9] (the start region to beyond the goal) and y in [-1.23, 1.23]
    world.add_camera(name="overhead", pos=[centre_x, 0, 3.2], xyaxes=[1, 0, 0, 0, 1, 0], fovy=42.0)
    for light in spec.lights:
        light.castshadow = 0  # shadow maps dominate the cost of a frame rendered on the CPU
    spec.visual.quality.shadowsize = 0
    spec.visual.global_.offwidth = max(spec.visual.global_.offwidth, 640)
    spec.visual.global_.offheight = max(spec.visual.global_.offheight, 480)
    return spec.compile()


def _descendants(body):
    out = []
    for child in body.bodies:
        out.append(child)
        out.extend(_descendants(child))
    return out


class QuadrupedEnv(gym.Env):
    """Go1 navigation past a pillar (see the module docstring)."""

    metadata: ClassVar[dict] = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(self, gait: Gait, split: str = "eval", render_mode: str | None = None,
                 max_episode_steps: int = 100, image_size: tuple[int, int] = (48, 96), observe_images: bool = True,
                 render_size: tuple[int, int] = (240, 480)):
        if "MUJOCO_GL" not in os.environ and not os.environ.get("DISPLAY"):
            os.environ["MUJOCO_GL"] = "egl"  # headless: render offscreen (read when mujoco is first imported)
        import mujoco

        if split not in G.RESETS:
            raise ValueError(f"unknown quadruped reset split {split!r}; expected one of {sorted(G.RESETS)}")
        self._mj = mujoco
        self.gait = gait
        self.split = split
        self.render_mode = render_mode
        self.max_episode_steps = int(max_episode_steps)
        self.image_size = tuple(int(v) for v in image_size)
        self.observe_images = bool(observe_images)
        self.render_size = tuple(render_size)
        self.model = build_model(gait.robot_xml)
        self.data = mujoco.MjData(self.model)
        self.controller = GaitController(gait, self.model, self.data)
        m = self.model
        self._trunk = m.body("trunk").id
        self._goal_mocap = m.body_mocapid[m.body("goal").id]
        self._pillar = m.geom("pillar").id
        self._robot_geoms = [g for g in range(m.ngeom) if m.body_rootid[m.geom_bodyid[g]] == self._trunk]
        self._home = np.asarray(m.keyframe("home").qpos, float)
        self._renderer = None
        self._view_renderer = None
        limit = np.asarray(gait.config.command_a, np.float32)
        self.action_space = spaces.Box(-limit, limit, dtype=np.float32)
        obs = {"state": spaces.Box(-np.inf, np.inf, shape=(5,), dtype=np.float32)}
        if self.observe_images:
            obs["image"] = spaces.Box(0, 255, shape=(*self.image_size, 3), dtype=np.uint8)
        self.observation_space = spaces.Dict(obs)
        self._goal = np.array([G.GOAL_X, 0.0])
        self._t = 0

    # ------------------------------------------------------------------------------------------ gym API
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        mj, m, d = self._mj, self.model, self.data
        # reset(seed=s) is the split's start s; without a seed, the next start of the generator gym seeded
        start = G.sample_reset(self.split, int(self.np_random.integers(2 ** 31)) if seed is None else seed)
        if options:
            for key in ("x", "y", "yaw"):
                if key in options:
                    start[key] = float(options[key])
            if "goal" in options:
                start["goal"] = np.asarray(options["goal"], float)
        mj.mj_resetData(m, d)
        d.qpos[:] = self._home
        d.qpos[0:2] = start["x"], start["y"]
        d.qpos[3:7] = [np.cos(start["yaw"] / 2), 0.0, 0.0, np.sin(start["yaw"] / 2)]
        d.ctrl[:12] = self._home[7:19]
        self._goal = np.asarray(start["goal"], float)
        d.mocap_pos[self._goal_mocap] = [*self._goal, 0.005]
        mj.mj_forward(m, d)
        self.controller.reset()
        for _ in range(SETTLE_STEPS):
            self.controller.step(np.zeros(3))
        self._t = 0
        state = self._state()
        return self._obs(state), self._info(state)

    def step(self, action):
        a = np.asarray(action, dtype=np.float64).reshape(-1)
        if a.size != 3:
            raise ValueError(f"a quadruped action is a body-frame command [v_x, v_y, yaw_rate], got {a.size} numbers")
        a = np.clip(np.nan_to_num(a), self.action_space.low, self.action_space.high)
        for _ in range(DECIMATION):
            self.controller.step(a)
        self._t += 1
        state = self._state()
        info = self._info(state)
        terminated = info["is_success"] or info["collided"] or info["fell"] or info["left_arena"]
        truncated = (not terminated) and self._t >= self.max_episode_steps
        return self._obs(state), float(info["is_success"]), bool(terminated), bool(truncated), info

    def render(self):
        if self._view_renderer is None:
            h, w = self.render_size
            self._view_renderer = self._mj.Renderer(self.model, h, w)
        self._view_renderer.update_scene(self.data, camera="overhead")
        return self._view_renderer.render().copy()

    def close(self):
        for r in (self._renderer, self._view_renderer):
            if r is not None:
                r.close()
        self._renderer = self._view_renderer = None

    # ------------------------------------------------------------------------------------------ internals
    def _yaw(self) -> float:
        w, x, y, z = self.data.qpos[3:7]
        return float(np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z)))

    def _state(self) -> np.ndarray:
        d = self.data
        yaw = self._yaw()
        c, s = np.cos(yaw), np.sin(yaw)
        vx, vy = c * d.qvel[0] + s * d.qvel[1], -s * d.qvel[0] + c * d.qvel[1]  # world -> heading frame
        return np.array([d.qpos[0], d.qpos[1], yaw, vx, vy, d.qvel[5], *self._goal])

    def _collided(self) -> bool:
        m, d = self.model, self.data
        for g in self._robot_geoms:
            if self._mj.mj_geomDistance(m, d, g, self._pillar, 0.05, None) < 0.0:
                return True
        return False

    def _obs(self, state: np.ndarray) -> dict:
        obs = {"state": np.array([np.cos(state[2]), np.sin(state[2]), *state[3:6]], np.float32)}
        if self.observe_images:
            if self._renderer is None:
                self._renderer = self._mj.Renderer(self.model, *self.image_size)
            self._renderer.update_scene(self.data, camera="overhead")
            obs["image"] = self._renderer.render().copy()
        return obs

    def _info(self, state: np.ndarray) -> dict:
        d = self.data
        up_z = float(d.xmat[self._trunk].reshape(3, 3)[2, 2])
        fell = bool(d.xpos[self._trunk][2] < TRUNK_MIN_Z or up_z < MIN_UP_Z)
        x, y = state[0], state[1]
        left = bool(not (G.ARENA_X[0] <= x <= G.ARENA_X[1] and G.ARENA_Y[0] <= y <= G.ARENA_Y[1]))
        success = bool(np.hypot(x - self._goal[0], y - self._goal[1]) < G.SUCCESS_RADIUS)
        return {"is_success": success, "state": state, "collided": self._collided(), "fell": fell,
                "left_arena": left}
