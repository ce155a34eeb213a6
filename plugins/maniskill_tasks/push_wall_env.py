"""The Push-Wall environment of the benchmark: ManiSkill3's CPU simulation behind the ``more`` env contract.

``PushWallBenchmarkEnv`` wraps ``MorePushWall-v1`` (:mod:`.maniskill_envs`; one environment, PhysX on the CPU,
``pd_ee_delta_pos`` control at 20 Hz, state observations) and turns its batched torch tensors into numpy:

* observation ``{"state": float32 (32,)}``: Panda qpos (9), qvel (9), TCP pose (7: xyz, wxyz), cube pose (7);
* action: float32 (4,) in [-1, 1]: the TCP's target displacement (x, y, z) from its current position in units of
  0.1 m (it moves about 40 % of that per step), gripper (-1 closed);
* ``info["is_success"]`` (the cube in the goal disc, on the table) and ``info["state"]``, the privileged float64
  vector of :mod:`.geometry` (cube position, cube quaternion, TCP position).

``reset(seed=s)`` draws the cube pose of split ``split`` from ``s`` and seeds ManiSkill's episode RNG (robot
joint noise) with ``s``, so the initial state is a function of ``s``. ``options={"cube_pose": (x, y, yaw)}``
places the cube explicitly.

The SAPIEN scenes take ~0.15-0.2 s to build (a first one in a process ~2 s with the imports), so environments
closed by ``close()`` are kept in a per-process pool and reused by the next ``PushWallBenchmarkEnv`` with the same
settings; a reused one gives bit-identical episodes (every reset sets the whole scene state).

:mod:`.push_pillars_env` reuses this wrapper for ``MorePushPillars-v1`` (same robot, cube, observations and
privileged state).
"""

from __future__ import annotations

import importlib.util
import os
import threading
import warnings
from typing import ClassVar

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from . import geometry as G
from .vulkan import activate_lavapipe, lavapipe_active

#: ``render_backend`` values: ``"auto"`` (lavapipe's CPU renderer when installed, ManiSkill's GPU renderer when
#: CUDA is there, else none), ``"none"`` (no renderer: collision shapes only, needs no Vulkan driver), ``"cpu"``,
#: ``"gpu"`` (ManiSkill's own names)
RENDER_BACKENDS = ("auto", "none", "cpu", "gpu")
_POOL_SIZE = 64
_pool: dict[tuple, list] = {}
_pool_lock = threading.Lock()


def resolve_render_backend(render_backend: str = "auto") -> str:
    """The ManiSkill ``render_backend`` for a choice of :data:`RENDER_BACKENDS`; ``MORE_MANISKILL_RENDER``
    overrides ``"auto"``."""
    if render_backend == "auto":
        render_backend = os.environ.get("MORE_MANISKILL_RENDER", "auto")
    if render_backend not in RENDER_BACKENDS:
        raise ValueError(f"unknown render_backend {render_backend!r}; expected one of {RENDER_BACKENDS}")
    if render_backend != "auto":
        if render_backend == "cpu":
            activate_lavapipe()
        return render_backend
    if lavapipe_active():
        return "cpu"
    try:
        import torch

        if torch.cuda.is_available():
            return "gpu"
    except ImportError:  # pragma: no cover
        pass
    return "none"


def maniskill_available() -> bool:
    """Whether ManiSkill3 and SAPIEN are installed (without importing them: SAPIEN must be imported after
    :func:`.vulkan.activate_lavapipe`)."""
    return all(importlib.util.find_spec(m) is not None for m in ("mani_skill", "sapien"))


def _make_inner(env_id: str, render_mode, render_backend: str, robot_init_qpos_noise: float,
                max_episode_steps: int):
    activate_lavapipe()  # before SAPIEN creates a Vulkan instance
    from . import maniskill_envs  # noqa: F401  (registers the environments with ManiSkill)

    return gym.make(env_id, num_envs=1, obs_mode="state_dict",
                    control_mode="pd_ee_delta_pos", sim_backend="cpu", render_mode=render_mode,
                    render_backend=render_backend, reward_mode="sparse",
                    robot_init_qpos_noise=robot_init_qpos_noise, max_episode_steps=max_episode_steps,
                    disable_env_checker=True)


def _np(x) -> np.ndarray:
    if hasattr(x, "detach"):
        x = x.detach().cpu().numpy()
    return np.asarray(x)


class PushWallBenchmarkEnv(gym.Env):
    """Push-Wall for ``more``: dict observations, seeded resets per split, ``is_success`` and ``state`` in info.

    Subclasses for other scenes with the same robot, cube and observations set :attr:`ENV_ID`, :attr:`TITLE`,
    :attr:`PERTURBATIONS` and :meth:`sample_cube_pose` (see :mod:`.push_pillars_env`)."""

    metadata: ClassVar[dict] = {"render_modes": ["rgb_array"], "render_fps": 20}
    #: the registered ManiSkill environment (:mod:`.maniskill_envs`)
    ENV_ID: ClassVar[str] = "MorePushWall-v1"
    TITLE: ClassVar[str] = "Push-Wall"
    #: the reset splits and their perturbations
    PERTURBATIONS: ClassVar[dict] = G.PERTURBATIONS

    @staticmethod
    def sample_cube_pose(split: str, rng: np.random.Generator) -> np.ndarray:
        return G.sample_cube_pose(split, rng)

    def __init__(self, split: str = "eval", render_mode: str | None = None, max_episode_steps: int = 150,
                 render_backend: str = "auto", robot_init_qpos_noise: float = 0.02):
        if split not in self.PERTURBATIONS:
            raise ValueError(f"unknown {self.TITLE} reset split {split!r}; expected one of "
                             f"{sorted(self.PERTURBATIONS)}")
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"unsupported render_mode {render_mode!r}; expected None or 'rgb_array'")
        backend = resolve_render_backend(render_backend)
        if render_mode is not None and backend == "none":
            raise RuntimeError(f"rendering {self.TITLE} needs a Vulkan driver: run `bash scripts/setup_lavapipe.sh` "
                               "(Mesa's software renderer) or use a GPU machine")
        self.split = split
        self.render_mode = render_mode
        self.render_backend = backend
        self.max_episode_steps = int(max_episode_steps)
        self._key = (self.ENV_ID, render_mode, backend, float(robot_init_qpos_noise), self.max_episode_steps)
        with _pool_lock:
            idle = _pool.get(self._key, [])
            self._env = idle.pop() if idle else None
        if self._env is None:
            self._env = _make_inner(self.ENV_ID, render_mode, backend, float(robot_init_qpos_noise),
                                    self.max_episode_steps)
        self.observation_space = spaces.Dict({
            "state": spaces.Box(-np.inf, np.inf, shape=(G.OBS_DIM,), dtype=np.float32)})
        self.action_space = spaces.Box(-1.0, 1.0, shape=(4,), dtype=np.float32)
        self._t = 0

    @property
    def unwrapped_maniskill(self):
        """The ManiSkill ``BaseEnv`` (for scripts that need the simulator itself)."""
        return self._env.unwrapped

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        if self._env is None:
            raise RuntimeError("the environment is closed")
        options = dict(options or {})
        cube = options.pop("cube_pose", None)
        if cube is None:
            cube = self.sample_cube_pose(self.split, self.np_random)
        inner_seed = None if seed is None else int(seed) % (2 ** 31)
        raw, info = self._env.reset(seed=inner_seed, options={"cube_pose": [float(v) for v in cube]})
        self._t = 0
        return self._obs(raw), self._info(info)

    def step(self, action):
        a = np.clip(np.asarray(action, dtype=np.float32).reshape(4), -1.0, 1.0)
        with warnings.catch_warnings():
            # ManiSkill 3.0.1 calls np.isnan on a torch tensor (a NumPy 2 deprecation, once per step)
            warnings.filterwarnings("ignore", message=".*__array_wrap__.*", category=DeprecationWarning)
            raw, reward, terminated, truncated, info = self._env.step(a[None])
        self._t += 1
        terminated = bool(_np(terminated).reshape(-1)[0])
        truncated = bool(_np(truncated).reshape(-1)[0]) or (self._t >= self.max_episode_steps and not terminated)
        return self._obs(raw), float(_np(reward).reshape(-1)[0]), terminated, truncated, self._info(info)

    def render(self):
        if self.render_mode is None:
            return None
        return _np(self._env.render())[0].astype(np.uint8)

    def close(self):
        if self._env is None:
            return
        env, self._env = self._env, None
        with _pool_lock:
            idle = _pool.setdefault(self._key, [])
            if len(idle) < _POOL_SIZE:
                idle.append(env)
                return
        env.close()

    # ---------------------------------------------------------------------------------------------- helpers
    @staticmethod
    def _obs(raw) -> dict:
        agent, extra = raw["agent"], raw["extra"]
        state = np.concatenate([_np(agent["qpos"])[0], _np(agent["qvel"])[0], _np(extra["tcp_pose"])[0],
                                _np(extra["obj_pose"])[0]]).astype(np.float32)
        return {"state": state}

    def _info(self, info) -> dict:
        base = self._env.unwrapped
        cube = _np(base.cube.pose.raw_pose)[0].astype(np.float64)
        tcp = _np(base.agent.tcp.pose.p)[0].astype(np.float64)
        return {"is_success": bool(_np(info["success"]).reshape(-1)[0]),
                "goal_dist": float(_np(info["goal_dist"]).reshape(-1)[0]),
                "state": np.concatenate([cube, tcp])}
