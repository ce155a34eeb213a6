"""The knife-handover task (MuJoCo): resets, observations, the rendered knife, the mode rule, the expert, the env."""

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np
import pytest

pytest.importorskip("mujoco")

from more_framework.data.demos import generate_demos
from more_framework.data.text import decode_instruction
from more_framework.eval.rollout import run_expert
from more_plugins.knife_handover import env as E
from more_plugins.knife_handover import geometry as G
from more_plugins.knife_handover import scene as S
from more_plugins.knife_handover.expert import ExpertStyle, KnifeHandoverExpert
from more_plugins.knife_handover.task import KnifeHandoverTask


@pytest.fixture(scope="module")
def task():
    return KnifeHandoverTask()


@pytest.fixture(scope="module")
def fast_task():
    """The same task without camera images (the expert and the mode rule only need states)."""
    return KnifeHandoverTask(observe_images=False)


def _knife_pixels(img):
    """Counts of handle-coloured (dark brown) and blade-coloured (near white) pixels, and the handle mask."""
    im = img.astype(int)
    r, g, b = im[..., 0], im[..., 1], im[..., 2]
    handle = (r < 90) & (r > b + 12) & (g < 70)
    blade = (r > 185) & (g > 185) & (b > 185)
    return int(handle.sum()), int(blade.sum()), handle


def test_reset_is_deterministic_in_seed_and_split():
    env = E.KnifeHandoverEnv("eval")
    obs, info = env.reset(seed=7)
    obs2, info2 = env.reset(seed=7)
    assert np.array_equal(info["state"], info2["state"])
    assert np.array_equal(obs["image"], obs2["image"]) and np.array_equal(obs["wrist_image"], obs2["wrist_image"])
    _, info3 = env.reset(seed=8)
    assert not np.allclose(info3["state"][G.KNIFE_POS], info["state"][G.KNIFE_POS])
    _, info_demo = E.KnifeHandoverEnv("demo", observe_images=False).reset(seed=7)
    assert not np.allclose(info_demo["state"][G.KNIFE_POS], info["state"][G.KNIFE_POS])
    # the knife lies flat inside the split's start region, blade towards +y; the hand near its nominal place
    r = E.RESETS["eval"]
    for seed in range(20):
        _, inf = env.reset(seed=seed)
        s = inf["state"]
        assert r["knife_x"][0] <= s[0] <= r["knife_x"][1] and r["knife_y"][0] <= s[1] <= r["knife_y"][1]
        assert abs(s[2] - S.KNIFE_HALF_HEIGHT) < 1e-3
        assert abs(G.wrap_angle(G.knife_yaw(s) - E.KNIFE_YAW_CENTRE)) <= r["yaw_half"] + 1e-6
        assert np.all(np.abs(s[G.HAND_POS] - E.HAND_NOMINAL) <= E.HAND_JITTER + 1e-9)
    with pytest.raises(ValueError, match="split"):
        E.KnifeHandoverEnv("train")


def test_observation_keys_shapes_and_dtypes(task):
    env = task.make_env("eval")
    obs, info = env.reset(seed=0)
    assert set(obs) == {"image", "wrist_image", "state", "instruction"}
    assert obs["image"].shape == (64, 64, 3) and obs["image"].dtype == np.uint8
    assert obs["wrist_image"].shape == (64, 64, 3) and obs["wrist_image"].dtype == np.uint8
    assert obs["state"].shape == (6,) and obs["state"].dtype == np.float32
    assert obs["instruction"].dtype == np.uint8 and decode_instruction(obs["instruction"]) == E.INSTRUCTION
    assert env.observation_space.contains(obs)
    assert info["state"].shape == (G.STATE_DIM,) and info["state"].dtype == np.float64
    assert info["is_success"] is False
    # the observed robot state is the privileged gripper state
    s = info["state"]
    assert np.allclose(obs["state"], np.r_[s[G.EE_POS], s[G.EE_YAW], s[G.OPENING], s[G.GRASPED]], atol=1e-6)
    obs, _, _, _, info = env.step(env.action_space.sample())
    assert env.observation_space.contains(obs)
    big = KnifeHandoverTask(image_size=96, wrist_camera=False).make_env()
    o, _ = big.reset(seed=0)
    assert set(o) == {"image", "state", "instruction"} and o["image"].shape == (96, 96, 3)
    o, _ = KnifeHandoverTask(observe_images=False).make_env().reset(seed=0)
    assert set(o) == {"state", "instruction"}


def test_rendered_images_show_the_knife():
    env = E.KnifeHandoverEnv("eval")
    obs, info = env.reset(seed=0)
    nh, nb, mask = _knife_pixels(obs["image"])
    assert nh >= 5 and nb >= 5, (nh, nb)
    nh_w, nb_w, _ = _knife_pixels(obs["wrist_image"])
    assert nh_w >= 5 and nb_w >= 5, (nh_w, nb_w)
    # those pixels are the knife's: hide its geoms and they are gone
    m = env.model
    ids = [m.geom("handle").id, m.geom("blade").id]
    saved = m.geom_rgba[ids].copy()
    m.geom_rgba[ids, 3] = 0.0
    hidden = env._obs(env._state())
    m.geom_rgba[ids] = saved
    h0, b0, _ = _knife_pixels(hidden["image"])
    assert h0 == 0 and b0 <= nb // 4, (h0, b0)
    # the picture changes where the knife moves
    obs2, _ = env.reset(seed=0, options={"knife": (info["state"][0] + 0.08, info["state"][1] - 0.06, 1.3)})
    _, _, mask2 = _knife_pixels(obs2["image"])
    assert np.abs(obs2["image"].astype(int) - obs["image"]).sum() > 1000
    c1 = np.argwhere(mask).mean(0)
    c2 = np.argwhere(mask2).mean(0)
    assert np.linalg.norm(c1 - c2) > 2.0


def _traj(yaws, xs, z=0.2, hand=(0.52, 0.0, 0.2)):
    """A hand-made trajectory: the knife (junction) moving along ``xs`` at height ``z`` with headings ``yaws``."""
    return np.stack([G.make_state((x, 0.0, zz), yaw, hand, grasped=True)
                     for x, yaw, zz in zip(xs, yaws, np.broadcast_to(z, len(xs)))])


def test_geometry_rule_on_hand_made_trajectories():
    n = 20
    xs = np.linspace(0.0, 0.40, n)
    yaws = np.linspace(np.pi / 2, np.pi, n)      # turn blade-away-from-the-hand: the handle ends up first
    z = np.r_[np.full(3, S.KNIFE_HALF_HEIGHT), np.full(n - 3, 0.2)]  # starts on the table, then lifted
    assert G.mode_of_states(_traj(yaws, xs, z)) == "handle_first"
    assert G.mode_of_states(_traj(np.linspace(np.pi / 2, 0.0, n), np.linspace(0.0, 0.35, n), z)) == "blade_first"
    # ambiguous: carried to the hand but held sideways
    assert G.mode_of_states(_traj(np.full(n, np.pi / 2), xs, z)) is None
    # never lifted, or never brought near the hand
    assert G.mode_of_states(_traj(np.full(n, np.pi), xs, S.KNIFE_HALF_HEIGHT)) is None
    assert G.mode_of_states(_traj(np.full(n, np.pi), np.full(n, -0.2), z)) is None
    # the handover test: either end first counts as a completed handover
    hand = np.array([0.52, 0.0, 0.2])
    # handle first: the butt (junction - 0.10 u, u = -x) 3 cm before the palm
    s = G.make_state(hand - [0.03 + S.HANDLE_LEN, 0, 0], np.pi, hand, grasped=True)
    assert G.at_handover(s) and G.presented_end(s) == "handle_first"
    s = G.make_state(hand - [0.03 + S.BLADE_LEN, 0, 0], 0.0, hand, grasped=True)
    assert G.at_handover(s) and G.presented_end(s) == "blade_first"
    assert not G.at_handover(G.make_state(hand - [0.03 + S.BLADE_LEN, 0, 0], 0.0, hand, grasped=False))
    assert not G.at_handover(G.make_state(hand - [0.20 + S.BLADE_LEN, 0, 0], 0.0, hand, grasped=True))
    # sideways in front of the palm (centre 4 cm before it, axis across the direction to it)
    assert not G.at_handover(G.make_state(hand - [0.04, G.CENTRE_OFFSET, 0], np.pi / 2, hand, grasped=True))


@pytest.mark.parametrize("mode", ["handle_first", "blade_first"])
def test_expert_succeeds_in_both_modes(fast_task, mode):
    eps = [run_expert(fast_task, mode, seed=s, split="demo") for s in range(6)]
    assert all(e.success for e in eps)
    assert all(fast_task.geometry_mode(e) == mode for e in eps)
    assert all(20 <= len(e) < fast_task.max_episode_steps for e in eps)
    # at the end the presented end is at the hand: blade axis away from the hand (-x) or towards it (+x)
    ux = [e.states[-1, G.BLADE_AXIS][0] for e in eps]
    assert all((u < -0.9) if mode == "handle_first" else (u > 0.9) for u in ux)
    # realistic variation: no two demonstrations are the same
    assert len({round(float(e.actions[3, 0]), 4) for e in eps}) == len(eps)


def test_eval_split_expert_succeeds(fast_task):
    for mode in fast_task.modes:
        for s in (100, 101):
            e = run_expert(fast_task, mode, seed=s, split="eval")
            assert e.success and fast_task.geometry_mode(e) == mode


def test_mode_is_decided_after_the_grasp(fast_task):
    for seed in (0, 1, 2):
        a = run_expert(fast_task, "handle_first", seed)
        b = run_expert(fast_task, "blade_first", seed)
        grasp = int(np.argmax(a.states[:, G.GRASPED] > 0.5))
        assert grasp > 5 and b.states[grasp, G.GRASPED] > 0.5
        # identical through the reach, the grasp and the start of the lift ...
        n = grasp + 2
        assert np.array_equal(a.states[:n], b.states[:n]) and np.array_equal(a.actions[:n], b.actions[:n])
        assert G.mode_of_states(a.states[:n]) is None
        # ... then the knife turns the other way
        assert a.states[-1, G.BLADE_AXIS][0] < -0.9 < 0.9 < b.states[-1, G.BLADE_AXIS][0]
        assert not np.allclose(a.states[n + 10, G.EE_YAW], b.states[n + 10, G.EE_YAW])


def test_expert_recovers_from_a_missed_grasp(fast_task):
    for style in (ExpertStyle(miss_across=0.04), ExpertStyle(miss_yaw=-0.65)):
        env = fast_task.make_env("demo")
        expert = KnifeHandoverExpert("handle_first", style=style)
        _, info = env.reset(seed=3)
        closes, grasped_at_first_close = 0, None
        closed = False
        for _ in range(fast_task.max_episode_steps):
            a = expert(info["state"])
            if a[4] > 0 and not closed:
                closes += 1
            closed = a[4] > 0
            _, _, terminated, truncated, info = env.step(a)
            if closes == 1 and grasped_at_first_close is None and closed:
                grasped_at_first_close = info["grasped"]
            if terminated or truncated:
                break
        assert grasped_at_first_close is False
        assert closes >= 2 and info["is_success"] and info["grasp_attempts"] >= 2


def test_closing_jaws_catch_an_offset_handle_and_centre_and_square_it(fast_task):
    """A close 2.5 cm off the handle's centre line and turned 25 degrees still grasps (the fingers open to
    4.5 cm either side), and the weld then holds the knife centred on the gripper's axis, squared to it, with
    the offset along the knife kept; 3.5 cm off is a miss."""
    for across, yaw_err, caught in [(0.025, 0.44, True), (-0.025, -0.44, True), (0.035, 0.0, False)]:
        env = fast_task.make_env("eval")
        expert = KnifeHandoverExpert("handle_first", style=ExpertStyle(across=across, yaw_err=yaw_err,
                                                                       along=0.01))
        _, info = env.reset(seed=5)
        closed = False
        for _ in range(fast_task.max_episode_steps):
            a = expert(info["state"])
            _, _, _, _, info = env.step(a)
            if a[4] > 0 and not closed:
                break
            closed = a[4] > 0
        assert info["grasped"] is caught, (across, yaw_err)
        if not caught:
            continue
        st = info["state"]
        u = st[G.BLADE_AXIS][:2] / np.linalg.norm(st[G.BLADE_AXIS][:2])
        yaw = float(st[G.EE_YAW])
        assert abs(float(np.dot(u, [np.cos(yaw), np.sin(yaw)]))) < 1e-6  # squared onto the gripper's y axis
        grasp = st[G.KNIFE_POS][:2] + S.GRASP_LOCAL_X * u
        r = env.unwrapped._cmd_pos[:2] - grasp
        assert abs(float(r[0] * -u[1] + r[1] * u[0])) < 1e-6  # on the centre line
        assert abs(abs(float(np.dot(r, u))) - 0.01) < 0.004  # the offset along the knife is kept
        # and it stays so while the gripper lifts
        for _ in range(3):
            _, _, _, _, info = env.step(np.r_[env.unwrapped._cmd_pos + [0, 0, 0.03], yaw, 1.0].astype(np.float32))
        assert info["grasped"] and info["state"][G.KNIFE_POS][2] > st[G.KNIFE_POS][2] + 0.05


def test_random_actions_never_crash(task):
    env = task.make_env("eval")
    env.action_space.seed(0)
    rng = np.random.default_rng(0)
    obs, info = env.reset(seed=0)
    for t in range(60):
        s = info["state"]
        if rng.random() < 0.5:
            # aim at the knife with noise, to provoke grasps, lifts and drops
            g = G.knife_points(s)["grasp"]
            a = np.r_[g[:2] + rng.normal(0, 0.01, 2), g[2] + rng.normal(0, 0.05),
                      G.knife_yaw(s) - np.pi / 2 + rng.normal(0, 0.2), rng.choice([-1.0, 1.0])]
        else:
            a = env.action_space.sample()
        obs, _, terminated, truncated, info = env.step(a)
        assert np.all(np.isfinite(info["state"]))
        assert env.observation_space.contains(obs)
        if terminated or truncated:
            obs, info = env.reset(seed=t)
    # out-of-range and malformed actions are clipped, not fatal
    env.step(np.array([10.0, -10.0, 5.0, 99.0, np.nan]))
    env.step(np.full(5, np.inf))
    assert np.all(np.isfinite(env.step(np.zeros(5))[4]["state"]))
    env.close()


def test_generate_demos_and_pictures(task, tmp_path):
    eps, stats = generate_demos(task, {"handle_first": 2, "blade_first": 1})
    assert [e.annotation for e in eps] == ["handle_first", "handle_first", "blade_first"]
    assert all(s["failed"] == 0 and s["wrong_mode"] == 0 for s in stats.values())
    e = eps[0]
    assert e.observations["image"].shape[1:] == (64, 64, 3) and e.actions.shape[1] == 5
    assert e.states.shape[1] == G.STATE_DIM

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots()
    task.draw_scene(ax)
    for ep in eps:
        task.draw_episode(ax, ep, "#1f77b4", linestyle="--")
    fig.savefig(tmp_path / "scene.png")
    plt.close(fig)
    assert (tmp_path / "scene.png").stat().st_size > 1000

    import rerun as rr

    rec = rr.RecordingStream(application_id="test_knife", recording_id="t")
    rec.save(str(tmp_path / "k.rrd"))
    task.log_episode_rerun(rec, "eval/seed_0", eps[0], [31, 119, 180])
    rec.flush()
    del rec
    assert (tmp_path / "k.rrd").stat().st_size > 0


def test_plugin_registers_the_task():
    from more_plugins.knife_handover import plugin

    (cls,) = plugin.more_register_tasks()
    assert cls is KnifeHandoverTask and cls.name == "knife_handover"
    assert cls.modes == ("handle_first", "blade_first") and cls.max_episode_steps == 100
