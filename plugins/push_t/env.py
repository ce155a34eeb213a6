"""The Push-T environment of the benchmark: gym-pusht with the paper's symmetric reset and seeded perturbations.

``PushTBenchmarkEnv`` wraps ``gym_pusht``'s ``PushTEnv`` (pymunk physics, 10 Hz PD target-position control,
success at coverage > 0.95) and draws the initial state of ``reset(seed=s)`` from a split:

* ``eval``: the symmetric reset (agent (328, 191), T (185, 327, pi/4): the T only needs translating and the agent
  must go round it); the seed perturbs the agent's start, the T stays at the symmetric pose;
* ``eval_wide``: a harder variant that also perturbs the T (+-5 px, +-0.05 rad), for robustness checks;
* ``demo``: the same reset with the wider perturbations of the demonstration set.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from . import geometry as G

# half-widths of the uniform perturbations: agent xy (px), T xy (px), T angle (rad)
PERTURBATIONS = {
    "eval": (10.0, 0.0, 0.0),
    "eval_wide": (10.0, 5.0, 0.05),
    "demo": (20.0, 10.0, 0.1),
}


def sample_reset(split: str, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Agent position and observed block pose for one reset of ``split``."""
    if split not in PERTURBATIONS:
        raise ValueError(f"unknown Push-T reset split {split!r}; expected one of {sorted(PERTURBATIONS)}")
    da, db, dth = PERTURBATIONS[split]
    agent = G.EVAL_AGENT + rng.uniform(-da, da, 2)
    block = G.EVAL_BLOCK + np.r_[rng.uniform(-db, db, 2), rng.uniform(-dth, dth)]
    return agent, block


class PushTBenchmarkEnv(gym.Env):
    """Observations: ``{"state": [agent_x, agent_y, block_x, block_y, block_angle]}`` (float32)."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(self, split: str = "eval", render_mode: str | None = None, max_episode_steps: int = 300):
        import gym_pusht.envs  # noqa: F401  (pymunk, pygame)
        from gym_pusht.envs.pusht import PushTEnv

        if split not in PERTURBATIONS:
            raise ValueError(f"unknown Push-T reset split {split!r}; expected one of {sorted(PERTURBATIONS)}")
        self.split = split
        self.render_mode = render_mode
        self._env = PushTEnv(obs_type="state", render_mode="rgb_array", visualization_width=256,
                             visualization_height=256)
        self.max_episode_steps = max_episode_steps
        self.observation_space = spaces.Dict({
            "state": spaces.Box(low=np.zeros(5, np.float32), high=np.array([512, 512, 512, 512, 2 * np.pi],
                                np.float32), dtype=np.float32)
        })
        self.action_space = self._env.action_space
        self._t = 0

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        if options and "agent" in options and "block" in options:
            agent, block = np.asarray(options["agent"], float), np.asarray(options["block"], float)
        else:
            agent, block = sample_reset(self.split, self.np_random)
        raw, info = self._env.reset(options={"reset_to_state": G.reset_to_state(agent, block)})
        self._t = 0
        return self._obs(raw), self._info(raw, info)

    def step(self, action):
        raw, reward, terminated, truncated, info = self._env.step(np.asarray(action, dtype=np.float64))
        self._t += 1
        truncated = truncated or (self._t >= self.max_episode_steps and not terminated)
        return self._obs(raw), reward, terminated, truncated, self._info(raw, info)

    def render(self):
        return self._env.render()

    def coverage(self) -> float:
        """The share of the goal the T covers now (gym-pusht's measure; success is more than 0.95)."""
        return float(self._env._get_coverage())

    def close(self):
        self._env.close()

    @staticmethod
    def _obs(raw) -> dict:
        return {"state": np.asarray(raw, dtype=np.float32)}

    @staticmethod
    def _info(raw, info) -> dict:
        return {"is_success": bool(info.get("is_success", False)), "coverage": float(info.get("coverage", 0.0)),
                "state": np.asarray(raw, dtype=np.float64)}
