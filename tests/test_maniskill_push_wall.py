"""The ManiSkill3 Push-Wall task: the mode rule, resets, observations, the scripted expert in both modes, the
lavapipe install and rendering through it.

The simulation tests need ``mani-skill`` (skipped without it). They run without any Vulkan driver (the scene is
built from collision shapes, ``render_backend="none"``) or, when ``scripts/setup_lavapipe.sh`` has installed
lavapipe, with it; the rendering tests need lavapipe and are skipped, saying so, without its env file."""

import subprocess
from pathlib import Path

import numpy as np
import pytest
from more_plugins.maniskill_tasks import geometry as G
from more_plugins.maniskill_tasks.vulkan import lavapipe_env_file, lavapipe_installed

ROOT = Path(__file__).resolve().parents[1]

needs_maniskill = pytest.mark.skipif(
    not all(__import__("importlib").util.find_spec(m) for m in ("mani_skill", "sapien")),
    reason="mani-skill is not installed (pip install -c constraints/cpu.txt mani-skill==3.0.1)")
needs_lavapipe = pytest.mark.skipif(
    not lavapipe_installed(),
    reason=f"no lavapipe env file at {lavapipe_env_file()} (run: bash scripts/setup_lavapipe.sh)")


@pytest.fixture(scope="module")
def task():
    from more_plugins.maniskill_tasks.task import PushWallTask

    return PushWallTask()


# ------------------------------------------------------------------------------------------ no simulator
def test_mode_rule_is_the_side_where_the_cube_crosses_the_wall_plane():
    """The geometry rule: the sign of the cube's y where it first crosses x = 0; None if it never crosses or
    crosses where the wall stands."""
    xs = np.linspace(-0.12, 0.1, 30)
    bump = np.sin(np.linspace(0, np.pi, 30))
    assert G.mode_of_trajectory(np.stack([xs, -0.2 * bump], 1)) == "left"
    assert G.mode_of_trajectory(np.stack([xs, 0.2 * bump], 1)) == "right"
    assert G.mode_of_trajectory(np.stack([np.full(30, -0.12), np.linspace(0, 0.2, 30)], 1)) is None
    assert G.mode_of_trajectory(np.stack([xs, 0.01 * bump], 1)) is None
    # the first crossing counts, interpolated between samples
    y = G.crossing_y(np.array([[-0.01, -0.18], [0.01, -0.22], [-0.01, 0.2], [0.01, 0.2]]))
    assert y == pytest.approx(-0.20)


def test_plugin_registers_push_wall_without_importing_maniskill():
    """The task is found through the plugin hook by name, with its modes, and registering it does not pull in
    the simulator."""
    import sys

    from more_plugins.maniskill_tasks import plugin

    from more_framework.plugin_api.manager import Registry

    reg = Registry(load_entry_points=False, extra_plugins=[plugin])
    t = reg.create("task", "push_wall", {"max_episode_steps": 120})
    assert t.modes == ("left", "right") and t.max_episode_steps == 120
    code = ("import sys; from more_plugins.maniskill_tasks import plugin, task; task.PushWallTask(); "
            "sys.exit(int('mani_skill' in sys.modules or 'sapien' in sys.modules))")
    assert subprocess.run([sys.executable, "-c", code], check=False, timeout=120).returncode == 0


# ------------------------------------------------------------------------------------------- simulation
@needs_maniskill
def test_reset_is_deterministic_in_the_seed_and_observations_have_the_documented_shapes(task):
    """reset(seed=s) gives the same observation and privileged state every time, different seeds differ, the
    cube starts at (-0.12, 0 +- 0.01), and obs / info / spaces follow the more env contract."""
    env = task.make_env("eval")
    try:
        obs, info = env.reset(seed=7)
        s = obs["state"]
        assert s.shape == (G.OBS_DIM,) and s.dtype == np.float32
        assert env.observation_space["state"].shape == (G.OBS_DIM,)
        assert env.action_space.shape == (4,)
        assert set(info) >= {"is_success", "state"} and info["is_success"] is False
        st = info["state"]
        assert st.shape == (G.STATE_DIM,) and st.dtype == np.float64
        assert st[0] == pytest.approx(G.CUBE_START[0], abs=1e-4)
        assert abs(st[1]) <= 0.01 + 1e-4 and st[2] == pytest.approx(G.CUBE_HALF_SIZE, abs=1e-3)
        np.testing.assert_allclose(s[25:28], st[:3], atol=1e-5)  # the cube pose is also in the observation
        np.testing.assert_allclose(s[18:21], st[7:10], atol=1e-5)  # and the TCP
        obs2, info2 = env.reset(seed=7)
        assert np.array_equal(obs2["state"], s) and np.array_equal(info2["state"], st)
        obs3, _ = env.reset(seed=8)
        assert not np.array_equal(obs3["state"], s)
        # the same steps from the same reset give the same states
        a = np.array([0.1, -0.2, -0.3, -1.0], dtype=np.float32)
        runs = []
        for _ in range(2):
            env.reset(seed=7)
            runs.append(np.stack([env.step(a)[4]["state"] for _ in range(5)]))
        assert np.array_equal(runs[0], runs[1])
    finally:
        env.close()


@needs_maniskill
@pytest.mark.parametrize("mode", ["left", "right"])
def test_expert_succeeds_in_both_modes_with_the_right_geometry_mode(task, mode):
    """The scripted pusher gets the cube into the goal round the intended side of the wall, within the step
    limit, on a few demo seeds; demonstrations differ."""
    from more_framework.eval.rollout import run_expert

    eps = [run_expert(task, mode, seed=s, split="demo") for s in range(3)]
    assert all(e.success for e in eps)
    assert all(task.geometry_mode(e) == mode for e in eps)
    assert all(len(e) <= task.max_episode_steps for e in eps)
    ys = [G.crossing_y(e.states[:, :2]) for e in eps]
    assert all(G.MODE_SIGN[mode] * y > G.WALL_HALF_SIZES[1] for y in ys)
    assert len({round(float(e.actions[5, 0]), 4) for e in eps}) == len(eps)


# --------------------------------------------------------------------------------------------- lavapipe
@needs_lavapipe
def test_lavapipe_install_is_complete_and_a_rerun_is_a_quick_no_op():
    """setup_lavapipe.sh --check passes, the ICD manifest names the unpacked driver, env.sh exports the
    variables, and running the script again does nothing."""
    d = lavapipe_env_file().parent
    subprocess.run(["bash", str(ROOT / "scripts/setup_lavapipe.sh"), "--check"], check=True, capture_output=True)
    assert (d / "lvp_icd.json").read_text().count(str(d)) == 1
    env_sh = (d / "env.sh").read_text()
    assert "VK_ICD_FILENAMES" in env_sh and "LD_LIBRARY_PATH" in env_sh
    out = subprocess.run(["bash", str(ROOT / "scripts/setup_lavapipe.sh")], check=True, capture_output=True,
                         text=True, timeout=30, env={"PATH": "/usr/bin:/bin", "LAVAPIPE_DIR": str(d)})
    assert "already installed" in out.stdout


@needs_maniskill
@needs_lavapipe
def test_rendering_through_lavapipe_leaves_the_physics_unchanged(task):
    """With lavapipe the env renders RGB frames, and the states of the same steps are bit-identical to the
    simulation without a renderer."""
    from more_plugins.maniskill_tasks.task import PushWallTask

    states = {}
    for backend in ("cpu", "none"):
        t = PushWallTask(render_backend=backend)
        env = t.make_env("eval", render=backend == "cpu")
        try:
            obs, info = env.reset(seed=3)
            expert = t.make_expert("right", np.random.default_rng(3))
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
