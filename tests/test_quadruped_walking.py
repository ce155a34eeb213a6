"""The shipped, walking gait `zoo:quadruped/go1-gait`: it tracks a forward command, and the scripted expert, walked by
it, goes round the pillar on its mode's side."""

from __future__ import annotations

import os
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np
import pytest

from more_plugins.quadruped import geometry as G
from more_plugins.quadruped.gait.controller import load_gait
from more_plugins.quadruped.gait.tracking import track
from more_plugins.quadruped.task import DEFAULT_GAIT, QuadrupedTask

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def gait():
    return load_gait(DEFAULT_GAIT, zoo_root=ROOT / "zoo")


@pytest.fixture(scope="module")
def task(gait):
    t = QuadrupedTask(observe_images=False)
    t._gait = gait
    return t


def test_gait_walks_forward_better_than_standing(gait):
    """A held forward command moves the robot: its velocity error is well below the command's own size."""
    result = track(gait, np.array([0.6, 0.0, 0.0]))
    assert not result["fell"]
    assert result["v_err"] < 0.5 * 0.6, result


@pytest.mark.parametrize("mode", G.MODES)
def test_expert_goes_round_the_pillar_on_its_side(task, mode):
    """The scripted expert, walked by the frozen gait, reaches the goal round the pillar on its mode's side."""
    env = task.make_env("demo")
    rng = np.random.default_rng(0)
    for seed in range(2):
        expert = task.make_expert(mode, rng)
        obs, info = env.reset(seed=seed)
        states = [info["state"]]
        for _ in range(task.max_episode_steps):
            obs, _, terminated, truncated, info = env.step(expert(obs, info))
            states.append(info["state"])
            if terminated or truncated:
                break
        assert info["is_success"], (mode, seed, info)
        assert G.mode_of_path(np.array(states)[:, :2]) == mode
