"""The ManiSkill3 environments of the benchmark, registered with ManiSkill's ``register_env``.

Importing this module imports ManiSkill (and SAPIEN); :mod:`.push_wall_env` does so lazily, after pointing the
process at a Vulkan driver (:mod:`.vulkan`).

``MorePushWall-v1``: the Panda (base at x = -0.615, as in ManiSkill's PushCube) pushes a cube round a static wall
into a goal disc (see :mod:`.geometry`).

``MorePushPillars-v1``: the same robot and cube; the cube is pushed past a row of three thin static pillars
(vertical cylinders) across a finish line (see :mod:`.pillars_geometry`).

In both, the scene is built from collision shapes, with visual shapes added only
when the scene can render, so the physics is the same with ``render_backend="none"`` (no Vulkan driver needed)
as with a renderer. The table is a box with the collision geometry of ManiSkill's ``TableSceneBuilder`` (its top
at z = 0), drawn as a plain box instead of the table model.
"""

from __future__ import annotations

import numpy as np
import sapien
import torch
from mani_skill.agents.robots import Panda
from mani_skill.envs.sapien_env import BaseEnv
from mani_skill.sensors.camera import CameraConfig
from mani_skill.utils import sapien_utils
from mani_skill.utils.building import actors
from mani_skill.utils.building.ground import build_ground
from mani_skill.utils.registration import register_env
from mani_skill.utils.structs import Pose
from mani_skill.utils.structs.types import SimConfig

from . import geometry as G
from . import pillars_geometry as PG

PUSH_WALL_ENV_ID = "MorePushWall-v1"
PUSH_PILLARS_ENV_ID = "MorePushPillars-v1"

#: the Panda's rest configuration of ManiSkill's table scenes (7 arm joints, 2 fingers)
PANDA_REST_QPOS = np.array([0.0, np.pi / 8, 0.0, -np.pi * 5 / 8, 0.0, np.pi * 3 / 4, np.pi / 4, 0.04, 0.04])
#: added to panda_joint7 at reset: turns the hand so that the narrow side of the closed fingers faces forward
JOINT7_OFFSET = np.pi / 2

# ManiSkill's table: a box 2.418 x 1.209 (long side along y) and 0.9196429 high, its top at z = 0, centred at
# x = -0.12
TABLE_HALF_SIZES = np.array([1.209 / 2, 2.418 / 2, 0.9196429 / 2])
TABLE_CENTER = np.array([-0.12, 0.0, -0.9196429 / 2])

_CUBE_COLOR = np.array([12, 42, 160, 255]) / 255
_WALL_COLOR = np.array([150, 150, 150, 255]) / 255
_TABLE_COLOR = np.array([200, 170, 130, 255]) / 255
_FINISH_COLOR = np.array([40, 160, 60, 255]) / 255
#: turns a SAPIEN cylinder (axis along x) upright (axis along z): a quarter turn about y
_UPRIGHT = [float(np.cos(np.pi / 4)), 0.0, float(np.sin(np.pi / 4)), 0.0]


def _box(scene, half_sizes, color, name: str, body_type: str, pose: sapien.Pose, visual: bool):
    builder = scene.create_actor_builder()
    builder.add_box_collision(half_size=[float(h) for h in half_sizes])
    if visual:
        builder.add_box_visual(half_size=[float(h) for h in half_sizes],
                               material=sapien.render.RenderMaterial(base_color=color))
    return _build(builder, name, body_type, pose)


def _cylinder(scene, radius: float, half_length: float, color, name: str, pose: sapien.Pose, visual: bool):
    """A static cylinder; its axis is SAPIEN's x axis, so ``pose`` should turn it (see :data:`_UPRIGHT`)."""
    builder = scene.create_actor_builder()
    builder.add_cylinder_collision(radius=float(radius), half_length=float(half_length))
    if visual:
        builder.add_cylinder_visual(radius=float(radius), half_length=float(half_length),
                                    material=sapien.render.RenderMaterial(base_color=color))
    return _build(builder, name, "static", pose)


def _build(builder, name: str, body_type: str, pose: sapien.Pose):
    builder.initial_pose = pose
    if body_type == "dynamic":
        return builder.build(name=name)
    if body_type == "kinematic":
        return builder.build_kinematic(name=name)
    return builder.build_static(name=name)


@register_env(PUSH_WALL_ENV_ID, max_episode_steps=150)
class PushWallEnv(BaseEnv):
    """Push a cube round a wall into the goal disc beyond it (Panda, ``pd_ee_delta_pos`` recommended).

    Reset options: ``cube_pose = (x, y, yaw)`` places the cube (default: the ``eval`` distribution of
    :data:`.geometry.PERTURBATIONS`, drawn from ManiSkill's episode RNG). The robot's joints get Gaussian noise
    of ``robot_init_qpos_noise`` (from the episode RNG, so seeded by ``reset(seed=...)``) and ``panda_joint7`` is
    turned by :data:`JOINT7_OFFSET`. Success: the cube's centre is inside the goal disc and the cube lies on the
    table."""

    SUPPORTED_ROBOTS = ("panda",)
    SUPPORTED_REWARD_MODES = ("normalized_dense", "dense", "sparse", "none")
    agent: Panda
    #: the cube's nominal start (x, y) and the perturbation of resets without a ``cube_pose`` option
    CUBE_START = G.CUBE_START
    DEFAULT_PERTURBATION = G.PERTURBATIONS["eval"]

    def __init__(self, *args, robot_uids="panda", robot_init_qpos_noise: float = 0.02, **kwargs):
        self.robot_init_qpos_noise = float(robot_init_qpos_noise)
        super().__init__(*args, robot_uids=robot_uids, **kwargs)

    @property
    def _default_sim_config(self):
        return SimConfig(sim_freq=100, control_freq=20)

    @property
    def _default_sensor_configs(self):
        return []

    @property
    def _default_human_render_camera_configs(self):
        pose = sapien_utils.look_at(eye=[0.45, 0.55, 0.55], target=[0.0, 0.0, 0.0])
        return CameraConfig("render_camera", pose=pose, width=384, height=384, fov=1.0, near=0.01, far=100)

    def _load_agent(self, options: dict):
        super()._load_agent(options, sapien.Pose(p=[float(v) for v in G.ROBOT_ROOT]))

    def _load_scene(self, options: dict):
        visual = self.scene.can_render()
        self.table = _box(self.scene, TABLE_HALF_SIZES, _TABLE_COLOR, "table", "static",
                          sapien.Pose(p=[float(v) for v in TABLE_CENTER]), visual)
        self.ground = build_ground(self.scene, altitude=-2 * float(TABLE_HALF_SIZES[2]))
        self._load_obstacles(visual)
        h = G.CUBE_HALF_SIZE
        self.cube = _box(self.scene, [h, h, h], _CUBE_COLOR, "cube", "dynamic",
                         sapien.Pose(p=[float(self.CUBE_START[0]), float(self.CUBE_START[1]), h]), visual)
        self._load_markers(visual)

    def _load_obstacles(self, visual: bool):
        """The task's static obstacles (built before the cube)."""
        self.wall = _box(self.scene, G.WALL_HALF_SIZES, _WALL_COLOR, "wall", "static",
                         sapien.Pose(p=[float(v) for v in G.WALL_CENTER]), visual)

    def _load_markers(self, visual: bool):
        """The task's goal markers: visual only, built only when the scene can render."""
        self.goal_region = None
        if visual:
            self.goal_region = actors.build_red_white_target(
                self.scene, radius=G.GOAL_RADIUS, thickness=1e-5, name="goal_region", add_collision=False,
                body_type="kinematic",
                initial_pose=sapien.Pose(p=[float(G.GOAL_CENTER[0]), float(G.GOAL_CENTER[1]), 1e-3],
                                         q=[np.cos(np.pi / 4), 0.0, np.sin(np.pi / 4), 0.0]))

    def _initialize_episode(self, env_idx: torch.Tensor, options: dict):
        with torch.device(self.device):
            b = len(env_idx)
            rng = self._episode_rng
            qpos = PANDA_REST_QPOS[None] + rng.normal(0.0, self.robot_init_qpos_noise, (b, len(PANDA_REST_QPOS)))
            qpos[:, 6] += JOINT7_OFFSET
            qpos[:, -2:] = 0.04
            self.agent.reset(qpos)
            self.agent.robot.set_pose(sapien.Pose(p=[float(v) for v in G.ROBOT_ROOT]))

            if options.get("cube_pose") is not None:
                poses = np.array(np.broadcast_to(np.asarray(options["cube_pose"], dtype=np.float64), (b, 3)))
            else:
                dx, dy, dyaw = self.DEFAULT_PERTURBATION
                x0, y0 = (float(v) for v in self.CUBE_START)
                poses = np.stack([x0 + rng.uniform(-dx, dx, b), y0 + rng.uniform(-dy, dy, b),
                                  rng.uniform(-dyaw, dyaw, b)], 1)
            p = torch.zeros((b, 3))
            p[:, :2] = torch.as_tensor(poses[:, :2], dtype=torch.float32)
            p[:, 2] = G.CUBE_HALF_SIZE
            q = torch.as_tensor(np.stack([G.yaw_quat(y) for y in poses[:, 2]]), dtype=torch.float32)
            self.cube.set_pose(Pose.create_from_pq(p=p, q=q))

    def evaluate(self):
        xy = self.cube.pose.p[..., :2]
        goal = torch.as_tensor(G.GOAL_CENTER, dtype=xy.dtype, device=xy.device)
        dist = torch.linalg.norm(xy - goal, axis=-1)
        on_table = self.cube.pose.p[..., 2] < G.CUBE_HALF_SIZE + 5e-3
        return {"success": (dist < G.GOAL_RADIUS) & on_table, "goal_dist": dist}

    def _get_obs_extra(self, info: dict):
        obs = {"tcp_pose": self.agent.tcp.pose.raw_pose}
        if self.obs_mode_struct.use_state:
            obs.update(obj_pose=self.cube.pose.raw_pose)
        return obs

    def compute_dense_reward(self, obs, action, info: dict):
        # approach the cube, then bring it to the goal (not used by the benchmark; for completeness)
        tcp_to_cube = torch.linalg.norm(self.agent.tcp.pose.p - self.cube.pose.p, axis=-1)
        reward = (1 - torch.tanh(5 * tcp_to_cube)) + 2 * (1 - torch.tanh(5 * info["goal_dist"]))
        reward[info["success"]] = 4.0
        return reward

    def compute_normalized_dense_reward(self, obs, action, info: dict):
        return self.compute_dense_reward(obs=obs, action=action, info=info) / 4.0


@register_env(PUSH_PILLARS_ENV_ID, max_episode_steps=150)
class PushPillarsEnv(PushWallEnv):
    """Push a cube past a row of three thin pillars across the finish line (Panda, ``pd_ee_delta_pos``
    recommended).

    The pillars are static vertical cylinders (SAPIEN cylinder collision shapes, radius
    :data:`.pillars_geometry.PILLAR_RADIUS`, :data:`.pillars_geometry.PILLAR_HEIGHT` high) on the pillar line
    ``x = -0.06``. Resets as in ``MorePushWall-v1`` (``cube_pose`` option; default: the ``eval`` distribution of
    :data:`.pillars_geometry.PERTURBATIONS` round ``(-0.18, 0)``; robot joint noise, ``panda_joint7`` turned).
    Success: the cube's centre is at or beyond the finish line ``x = 0.06`` and the cube lies on the table.
    ``info["goal_dist"]`` is how far the cube's centre still is behind the finish line (0 beyond it)."""

    CUBE_START = PG.CUBE_START
    DEFAULT_PERTURBATION = PG.PERTURBATIONS["eval"]

    def _load_obstacles(self, visual: bool):
        half = PG.PILLAR_HEIGHT / 2
        self.pillars = [
            _cylinder(self.scene, PG.PILLAR_RADIUS, half, _WALL_COLOR, f"pillar_{i}",
                      sapien.Pose(p=[float(x), float(y), half], q=_UPRIGHT), visual)
            for i, (x, y) in enumerate(PG.PILLAR_CENTERS)]

    def _load_markers(self, visual: bool):
        self.finish_line = None
        if visual:  # a thin green strip on the table, no collision
            builder = self.scene.create_actor_builder()
            builder.add_box_visual(half_size=[0.002, 0.3, 5e-4],
                                   material=sapien.render.RenderMaterial(base_color=_FINISH_COLOR))
            self.finish_line = _build(builder, "finish_line", "kinematic",
                                      sapien.Pose(p=[float(PG.FINISH_X), 0.0, 5e-4]))

    def evaluate(self):
        p = self.cube.pose.p
        to_go = torch.clamp(PG.FINISH_X - p[..., 0], min=0.0)
        on_table = p[..., 2] < G.CUBE_HALF_SIZE + 5e-3
        return {"success": (p[..., 0] >= PG.FINISH_X) & on_table, "goal_dist": to_go}
