"""The Push-T task: reset geometry, the mode rule and its sign convention, the scripted expert, the env API."""

import numpy as np
import pytest

from more_framework.eval.rollout import run_expert
from more_plugins.push_t import geometry as G
from more_plugins.push_t.task import PushTTask


@pytest.fixture(scope="module")
def task():
    return PushTTask()


def test_eval_reset_is_the_symmetric_reset_up_to_small_perturbations(task):
    env = task.make_env("eval")
    obs, info = env.reset(seed=123)
    s = obs["state"]
    assert np.all(np.abs(s[:2] - G.EVAL_AGENT) <= 10 + 1e-3)
    # the T is observed exactly at the symmetric pose, despite gym-pusht's rotation about the centre of gravity
    assert np.allclose(s[2:5], G.EVAL_BLOCK, atol=1e-3)
    wide = task.make_env("eval_wide").reset(seed=123)[0]["state"]
    assert np.all(np.abs(wide[2:4] - G.EVAL_BLOCK[:2]) <= 5 + 1e-3) and abs(wide[4] - G.EVAL_BLOCK[2]) <= 0.05 + 1e-6
    assert not np.allclose(wide[2:5], G.EVAL_BLOCK, atol=1e-3)
    obs2, _ = env.reset(seed=123)
    assert np.array_equal(obs2["state"], s)                             # deterministic in the seed
    assert not np.array_equal(env.reset(seed=124)[0]["state"], s)
    assert set(info) >= {"is_success", "state"}


def test_goal_pose_has_full_coverage(task):
    env = task.make_env("eval")
    env.reset(options={"agent": [400, 100], "block": G.GOAL_POSE})
    _, _, terminated, _, info = env.step(np.array([400.0, 100.0]))
    assert info["coverage"] > 0.99 and terminated and info["is_success"]


def test_mode_rule_sign_convention():
    pose = np.tile(G.EVAL_BLOCK, (20, 1))
    cog = G.cog_world(G.EVAL_BLOCK)
    r = 150.0
    start = np.arctan2(G.EVAL_AGENT[1] - cog[1], G.EVAL_AGENT[0] - cog[0])
    # raw y points down: decreasing raw angle is counter-clockwise on the image ("left")
    ang = start - np.linspace(0, np.pi / 2, 20)
    agent = cog + r * np.stack([np.cos(ang), np.sin(ang)], 1)
    assert G.mode_of_trajectory(agent, pose) == "left"
    assert G.mode_of_trajectory(cog + r * np.stack([np.cos(2 * start - ang), np.sin(2 * start - ang)], 1), pose) \
        == "right"
    small = start - np.linspace(0, np.radians(20), 20)
    assert G.mode_of_trajectory(cog + r * np.stack([np.cos(small), np.sin(small)], 1), pose) is None


def test_left_goes_round_the_upper_left_of_the_image(task):
    e = run_expert(task, "left", seed=5, split="eval")
    assert e.success and task.geometry_mode(e) == "left"
    # at some point the agent is up-left of the T's centre on the image (smaller x, smaller raw y)
    cog = G.cog_world(G.EVAL_BLOCK)
    assert np.any((e.states[:, 0] < cog[0] - 60) & (e.states[:, 1] < cog[1]))


@pytest.mark.parametrize("mode", ["left", "right"])
def test_expert_solves_both_modes(task, mode):
    eps = [run_expert(task, mode, seed=s, split="demo") for s in range(8)]
    assert all(e.success for e in eps)
    assert all(task.geometry_mode(e) == mode for e in eps)
    assert all(30 <= len(e) <= 150 for e in eps)
    # realistic variation: no two demonstrations are the same
    assert len({round(float(e.actions[10, 0]), 3) for e in eps}) == len(eps)
