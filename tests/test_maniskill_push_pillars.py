"""The ManiSkill3 Push-Pillars task: the route rule, resets, observations, the pillars and the finish line in the
simulation, the scripted expert on all four routes, and rendering through lavapipe.

The simulation tests need ``mani-skill`` (skipped without it); they run without any Vulkan driver (collision
shapes only) or with lavapipe when ``scripts/setup_lavapipe.sh`` has installed it. The rendering test needs
lavapipe and is skipped, saying so, without its env file."""

import subprocess
import sys

import numpy as np
import pytest
from more_plugins.maniskill_tasks import pillars_geometry as PG
from more_plugins.maniskill_tasks.vulkan import lavapipe_env_file, lavapipe_installed

needs_maniskill = pytest.mark.skipif(
    not all(__import__("importlib").util.find_spec(m) for m in ("mani_skill", "sapien")),
    reason="mani-skill is not installed (pip install -c constraints/cpu.txt mani-skill==3.0.1)")
needs_lavapipe = pytest.mark.skipif(
    not lavapipe_installed(),
    reason=f"no lavapipe env file at {lavapipe_env_file()} (run: bash scripts/setup_lavapipe.sh)")


@pytest.fixture(scope="module")
def task():
    from more_plugins.maniskill_tasks.task import PushPillarsTask

    return PushPillarsTask()


def _route(y_route: float, y0: float = 0.0, n: int = 40) -> np.ndarray:
    """A hand-made cube path like the expert's: sideways to ``y_route`` behind the pillars, then forward."""
    a = np.stack([np.linspace(-0.18, -0.13, n // 4), np.linspace(y0, y_route, n // 4)], 1)
    b = np.stack([np.linspace(-0.13, 0.10, n - n // 4), np.full(n - n // 4, y_route)], 1)
    return np.vstack([a, b])


# ------------------------------------------------------------------------------------------ no simulator
def test_route_rule_reads_the_first_crossing_of_the_pillar_line_by_intervals():
    """The geometry rule: the interval of the cube's y where it first crosses x = -0.06 going forward gives the
    route; None if it never crosses or crosses where a pillar stands; the boundaries are the pillar surfaces."""
    assert PG.MODES == ("L", "LG", "RG", "R")
    for mode, y in [("L", -0.18), ("LG", -0.051), ("RG", 0.051), ("R", 0.19), ("L", -0.25), ("R", 0.12),
                    ("LG", -0.09), ("RG", 0.01)]:
        assert PG.mode_of_trajectory(_route(y)) == mode, (mode, y)
    # a z column (the privileged states' cube position) is ignored
    xyz = np.hstack([_route(0.051), np.full((40, 1), 0.02)])
    assert PG.mode_of_trajectory(xyz) == "RG"
    # never reaches the pillar line: unlabeled (also a path that only moves sideways, or one sample)
    assert PG.mode_of_trajectory(_route(-0.18)[:12]) is None
    assert PG.mode_of_trajectory(np.stack([np.full(20, -0.18), np.linspace(0, 0.2, 20)], 1)) is None
    assert PG.mode_of_trajectory(np.array([[-0.18, 0.0]])) is None
    # over a pillar (within its radius of its centre): unlabeled
    for y in PG.PILLAR_YS:
        assert PG.mode_of_trajectory(_route(y + 0.005)) is None
    # the interval boundaries
    r = PG.PILLAR_RADIUS
    assert PG.mode_of_crossing(-0.102 - r - 1e-4) == "L" and PG.mode_of_crossing(-0.102 + r + 1e-4) == "LG"
    assert PG.mode_of_crossing(-r - 1e-4) == "LG" and PG.mode_of_crossing(r + 1e-4) == "RG"
    assert PG.mode_of_crossing(0.102 - r - 1e-4) == "RG" and PG.mode_of_crossing(0.102 + r + 1e-4) == "R"
    # the first forward crossing counts, interpolated between samples (a later crossing elsewhere does not)
    xy = np.array([[-0.07, -0.04], [-0.05, -0.06], [-0.07, 0.19], [-0.05, 0.19]])
    assert PG.crossing_y(xy, x=PG.PILLAR_X) == pytest.approx(-0.05)
    assert PG.mode_of_trajectory(xy) == "LG"


def test_plugin_registers_push_pillars_without_importing_maniskill():
    """The task is found through the plugin hook by name next to push_wall, with its four modes, and creating
    it does not pull in the simulator."""
    from more_plugins.maniskill_tasks import plugin

    from more_framework.plugin_api.manager import Registry

    reg = Registry(load_entry_points=False, extra_plugins=[plugin])
    t = reg.create("task", "push_pillars", {"max_episode_steps": 120})
    assert t.modes == ("L", "LG", "RG", "R") and t.max_episode_steps == 120
    assert reg.create("task", "push_wall", {}).modes == ("left", "right")
    code = ("import sys; from more_plugins.maniskill_tasks import plugin, task; task.PushPillarsTask(); "
            "sys.exit(int('mani_skill' in sys.modules or 'sapien' in sys.modules))")
    assert subprocess.run([sys.executable, "-c", code], check=False, timeout=120).returncode == 0


# ------------------------------------------------------------------------------------------- simulation
@needs_maniskill
def test_reset_is_deterministic_in_the_seed_and_observations_have_the_documented_shapes(task):
    """reset(seed=s) gives the same observation and privileged state every time, different seeds differ, the
    cube starts at (-0.18, 0 +- 0.01) (eval) or within the demo perturbation, and obs / info / spaces follow the
    more env contract."""
    env = task.make_env("eval")
    try:
        obs, info = env.reset(seed=7)
        s = obs["state"]
        assert s.shape == (PG.OBS_DIM,) and s.dtype == np.float32
        assert env.observation_space["state"].shape == (PG.OBS_DIM,)
        assert env.action_space.shape == (4,)
        assert set(info) >= {"is_success", "state"} and info["is_success"] is False
        st = info["state"]
        assert st.shape == (PG.STATE_DIM,) and st.dtype == np.float64
        assert st[0] == pytest.approx(PG.CUBE_START[0], abs=1e-4)
        assert abs(st[1]) <= 0.01 + 1e-4 and st[2] == pytest.approx(PG.CUBE_HALF_SIZE, abs=1e-3)
        np.testing.assert_allclose(s[25:28], st[:3], atol=1e-5)
        np.testing.assert_allclose(s[18:21], st[7:10], atol=1e-5)
        obs2, info2 = env.reset(seed=7)
        assert np.array_equal(obs2["state"], s) and np.array_equal(info2["state"], st)
        obs3, _ = env.reset(seed=8)
        assert not np.array_equal(obs3["state"], s)
        a = np.array([0.1, -0.2, -0.3, -1.0], dtype=np.float32)
        runs = []
        for _ in range(2):
            env.reset(seed=7)
            runs.append(np.stack([env.step(a)[4]["state"] for _ in range(5)]))
        assert np.array_equal(runs[0], runs[1])
    finally:
        env.close()
    env = task.make_env("demo")
    try:
        starts = np.stack([env.reset(seed=s)[1]["state"][:2] for s in range(5)])
        assert np.all(np.abs(starts - PG.CUBE_START) <= [0.005 + 1e-4, 0.01 + 1e-4])
        assert len({round(float(x), 5) for x in starts[:, 0]}) == 5
    finally:
        env.close()
    with pytest.raises(ValueError, match="Push-Pillars reset split"):
        task.make_env("train")


@needs_maniskill
def test_the_pillars_block_the_cube_and_success_is_the_finish_line(task):
    """A cube pushed straight at the centre pillar stops against it (until the pusher gives up the push);
    a cube put down just beyond the finish line succeeds (and ends the episode), one just before it does not."""
    from more_plugins.maniskill_tasks.expert import PolylinePusher, PusherStyle, push_pillars_obstacles

    env = task.make_env("eval")
    try:
        _, info = env.reset(seed=0, options={"cube_pose": (-0.18, 0.0, 0.0)})
        pusher = PolylinePusher([[-0.18, 0.0], [0.10, 0.0]], push_pillars_obstacles(), PusherStyle())
        xs, pushed = [], False
        for _ in range(80):
            _, _, terminated, _, info = env.step(pusher(info["state"]))
            assert not terminated
            pushed = pushed or pusher.phase == "push"
            if pushed and pusher.phase != "push":  # the push along the centre line ended: the cube is stuck
                break
            xs.append(info["state"][0])
        touching = PG.PILLAR_X - PG.PILLAR_RADIUS - PG.CUBE_HALF_SIZE  # the cube's centre when it touches it
        assert pushed and touching - 0.01 < max(xs) < touching + 0.003
        idle = np.array([0.0, 0.0, 0.0, -1.0], dtype=np.float32)
        env.reset(seed=0, options={"cube_pose": (PG.FINISH_X - 0.01, 0.0, 0.0)})
        _, _, terminated, _, info = env.step(idle)
        assert not terminated and info["is_success"] is False
        assert info["goal_dist"] == pytest.approx(0.01, abs=2e-3)
        env.reset(seed=0, options={"cube_pose": (PG.FINISH_X + 0.01, 0.2, 0.3)})
        _, _, terminated, _, info = env.step(idle)
        assert terminated and info["is_success"] is True and info["goal_dist"] == 0.0
    finally:
        env.close()


@needs_maniskill
@pytest.mark.parametrize("mode", ["L", "LG", "RG", "R"])
def test_expert_succeeds_on_every_route_with_the_right_geometry_mode(task, mode):
    """The scripted pusher gets the cube across the finish line by the intended route within the step limit on
    demo and eval seeds; demonstrations differ."""
    from more_framework.eval.rollout import run_expert

    eps = [run_expert(task, mode, seed=s, split=split) for s, split in [(0, "demo"), (1, "demo"), (2, "eval")]]
    assert all(e.success for e in eps)
    assert all(task.geometry_mode(e) == mode for e in eps)
    assert all(len(e) <= task.max_episode_steps for e in eps)
    ys = [PG.crossing_y(e.states[:, :2], x=PG.PILLAR_X) for e in eps]
    assert all(abs(y - PG.ROUTE_Y[mode]) < 0.025 for y in ys), ys
    assert len({round(float(e.actions[5, 0]), 4) for e in eps}) == len(eps)


# --------------------------------------------------------------------------------------------- lavapipe
@needs_maniskill
@needs_lavapipe
def test_rendering_through_lavapipe_leaves_the_physics_unchanged():
    """With lavapipe the env renders RGB frames (pillars and finish line as visual shapes), and the states of
    the same steps are bit-identical to the simulation without a renderer."""
    from more_plugins.maniskill_tasks.task import PushPillarsTask

    states = {}
    for backend in ("cpu", "none"):
        t = PushPillarsTask(render_backend=backend)
        env = t.make_env("eval", render=backend == "cpu")
        try:
            obs, info = env.reset(seed=3)
            expert = t.make_expert("LG", np.random.default_rng(3))
            S = []
            for _ in range(30):
                obs, _, _, _, info = env.step(expert(obs, info))
                S.append(info["state"])
            states[backend] = np.stack(S)
            if backend == "cpu":
                frame = env.render()
                assert frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape[2] == 3
                assert frame.std() > 5
        finally:
            env.close()
    assert np.array_equal(states["cpu"], states["none"])
