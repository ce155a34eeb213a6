"""What both ManiSkill3 tasks (Push-Wall, Push-Pillars) share: plugin registration without the simulator, the
lavapipe install, deterministic resets with the documented observations, the scripted expert on every mode, and
rendering through lavapipe leaving the physics unchanged. Task-specific geometry is tested beside each task
(test_maniskill_push_wall.py, test_maniskill_push_pillars.py).

The simulation tests need ``mani-skill`` (skipped without it). They run without any Vulkan driver (the scene is
built from collision shapes, ``render_backend="none"``) or, when ``scripts/setup_lavapipe.sh`` has installed
lavapipe, with it; the rendering tests need lavapipe and are skipped, saying so, without its env file."""

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from more_plugins.maniskill_tasks import geometry as WG
from more_plugins.maniskill_tasks import pillars_geometry as PG
from more_plugins.maniskill_tasks.vulkan import lavapipe_env_file, lavapipe_installed

ROOT = Path(__file__).resolve().parents[1]

needs_lavapipe = pytest.mark.skipif(
    not lavapipe_installed(),
    reason=f"no lavapipe env file at {lavapipe_env_file()} (run: bash scripts/setup_lavapipe.sh)")

# task name -> (class name, geometry module, modes, a check that an expert path crossed where its mode says)
TASKS = {
    "push_wall": ("PushWallTask", WG, ("left", "right"),
                  lambda mode, xy: WG.MODE_SIGN[mode] * WG.crossing_y(xy) > WG.WALL_HALF_SIZES[1]),
    "push_pillars": ("PushPillarsTask", PG, ("L", "LG", "RG", "R"),
                     lambda mode, xy: abs(PG.crossing_y(xy, x=PG.PILLAR_X) - PG.ROUTE_Y[mode]) < 0.025),
}
TASK_MODES = [(name, mode) for name, (_, _, modes, _) in TASKS.items() for mode in modes]


def _make(name: str, **kwargs):
    from more_plugins.maniskill_tasks import task as T

    return getattr(T, TASKS[name][0])(**kwargs)


@pytest.fixture(scope="module", params=list(TASKS))
def task_name(request):
    return request.param


# ------------------------------------------------------------------------------------------ no simulator
def test_plugin_registers_both_tasks_without_importing_maniskill():
    """Both tasks are found through the plugin hook by name, with their modes and options, and creating them
    does not pull in the simulator."""
    from more_framework.plugin_api.manager import Registry
    from more_plugins.maniskill_tasks import plugin

    reg = Registry(load_entry_points=False, extra_plugins=[plugin])
    for name, (cls, _, modes, _) in TASKS.items():
        t = reg.create("task", name, {"max_episode_steps": 120})
        assert t.modes == modes and t.max_episode_steps == 120
        code = (f"import sys; from more_plugins.maniskill_tasks import plugin, task; task.{cls}(); "
                "sys.exit(int('mani_skill' in sys.modules or 'sapien' in sys.modules))")
        assert subprocess.run([sys.executable, "-c", code], check=False, timeout=120).returncode == 0, name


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


# ------------------------------------------------------------------------------------------- simulation
@pytest.mark.maniskill
def test_reset_is_deterministic_in_the_seed_and_observations_have_the_documented_shapes(task_name):
    """reset(seed=s) gives the same observation and privileged state every time, different seeds differ, the
    cube starts at the task's start (+- 0.01 in y), and obs / info / spaces follow the more env contract; the
    same steps from the same reset give the same states."""
    G = TASKS[task_name][1]
    env = _make(task_name).make_env("eval")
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
        a = np.array([0.1, -0.2, -0.3, -1.0], dtype=np.float32)
        runs = []
        for _ in range(2):
            env.reset(seed=7)
            runs.append(np.stack([env.step(a)[4]["state"] for _ in range(5)]))
        assert np.array_equal(runs[0], runs[1])
    finally:
        env.close()


@pytest.mark.maniskill
@pytest.mark.parametrize("task_name,mode", TASK_MODES)
def test_expert_succeeds_on_every_mode_with_the_right_geometry_mode(task_name, mode):
    """The scripted pusher completes the task by the intended side / route within the step limit on demo and
    eval seeds, the geometry labeler agrees, and demonstrations differ."""
    from more_framework.eval.rollout import run_expert

    task = _make(task_name)
    crossed_right = TASKS[task_name][3]
    eps = [run_expert(task, mode, seed=s, split=split) for s, split in [(0, "demo"), (1, "demo"), (2, "eval")]]
    assert all(e.success for e in eps)
    assert all(task.geometry_mode(e) == mode for e in eps)
    assert all(len(e) <= task.max_episode_steps for e in eps)
    assert all(crossed_right(mode, e.states[:, :2]) for e in eps)
    assert len({round(float(e.actions[5, 0]), 4) for e in eps}) == len(eps)


@pytest.mark.maniskill
@needs_lavapipe
def test_rendering_through_lavapipe_leaves_the_physics_unchanged(task_name):
    """With lavapipe the env renders RGB frames, and the states of the same steps are bit-identical to the
    simulation without a renderer."""
    mode = TASKS[task_name][2][1]
    states = {}
    for backend in ("cpu", "none"):
        t = _make(task_name, render_backend=backend)
        env = t.make_env("eval", render=backend == "cpu")
        try:
            obs, info = env.reset(seed=3)
            expert = t.make_expert(mode, np.random.default_rng(3))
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
