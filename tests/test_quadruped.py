"""The quadruped task: a Brax-PPO gait exported by our code (the tiny one of tests/fixtures/quadruped, trained for a
few steps by the real Brax in Playground) against its Brax/Playground references, its publishing to the zoo, the
environment's resets, observations and endings, and the mode rule."""

from __future__ import annotations

import json
import os
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np
import pytest

from more_plugins.quadruped import geometry as G
from more_plugins.quadruped.env import QuadrupedEnv, build_model
from more_plugins.quadruped.gait.controller import GaitController, load_gait
from more_plugins.quadruped.gait.publish import check_export
from more_plugins.quadruped.task import QuadrupedTask

FIXTURE = Path(__file__).resolve().parent / "fixtures" / "quadruped"


@pytest.fixture(scope="module")
def gait():
    return load_gait(FIXTURE / "tiny_gait")


def test_exported_gait_replays_brax_and_playground(gait):
    """The numpy policy gives Brax's deterministic actions, and the exported robot model (and the task's, with the
    course added) steps exactly as Playground's own model did on the reference control sequence."""
    import mujoco
    from safetensors.numpy import load_file

    diffs = check_export(FIXTURE / "tiny_gait")
    assert diffs["policy_max_abs_diff"] < 1e-5 and diffs["open_loop_max_abs_state_diff"] == 0.0
    assert diffs["closed_loop_max_abs_obs_diff"] < 1e-5
    ref = load_file(str(FIXTURE / "tiny_gait" / "reference.safetensors"))
    assert np.abs(ref["actions"]).max() > 0.05  # a policy that does something: the comparison can fail
    model = build_model(gait.robot_xml)
    data = mujoco.MjData(model)
    data.qpos[:] = ref["qpos0"]
    data.ctrl[:] = ref["qpos0"][7:]
    mujoco.mj_forward(model, data)
    for k, ctrl in enumerate(ref["ctrls"]):
        data.ctrl[:] = ctrl
        for _ in range(gait.config.n_substeps):
            mujoco.mj_step(model, data)
        np.testing.assert_array_equal(np.concatenate([data.qpos, data.qvel]), ref["states"][k])


def test_observations_are_built_as_playground_builds_them(gait):
    """Rebuilt from the data of Playground's own closed loop, every observation equals the one its policy saw; the
    check tells the last-action semantics apart (the action before the latest one, not the latest)."""
    import mujoco
    from safetensors.numpy import load_file

    from more_plugins.quadruped.gait.publish import observation_diff

    ref = load_file(str(FIXTURE / "tiny_gait" / "reference.safetensors"))
    model = mujoco.MjModel.from_xml_string(gait.robot_xml)
    assert observation_diff(gait, model, ref) < 1e-5
    shifted = dict(ref, loop_action=np.roll(ref["loop_action"], -1, axis=0))  # as if the latest action were seen
    assert observation_diff(gait, model, shifted) > 1e-2


def test_a_changed_export_is_refused(tmp_path):
    import shutil

    from safetensors.numpy import load_file, save_file

    bad = tmp_path / "gait"
    shutil.copytree(FIXTURE / "tiny_gait", bad)
    tensors = load_file(str(bad / "model.safetensors"))
    tensors["layers.0.bias"] = tensors["layers.0.bias"] + 0.5
    save_file(tensors, str(bad / "model.safetensors"))
    with pytest.raises(SystemExit, match="does not replay its references"):
        check_export(bad)


def test_publish_writes_a_verified_gait_entry_with_its_training_record(tmp_path, monkeypatch):
    """`gait/publish.py` on the fixture: an entry of kind gait whose provenance holds the chunks' code states, the
    curve, the export's checks and the measured tracking; the task loads it from the zoo, verified."""
    from more_framework.zoo.store import ZooStore
    from more_plugins.quadruped.gait import publish

    publish.main(["--export", str(FIXTURE / "tiny_gait"), "--run", str(FIXTURE / "tiny_gait_run"),
                  "--zoo", str(tmp_path / "zoo"), "--commands", "2"])
    entry = ZooStore(tmp_path / "zoo").resolve("quadruped/go1-gait")
    prov = entry.provenance
    assert prov["kind"] == "gait" and prov["task"] == "quadruped" and prov["parent"] is None
    assert prov["training"]["env_steps"] == 2560 and prov["training"]["chunks"][0]["code"]["git_commit"]
    assert prov["export"]["replayed"]["open_loop_max_abs_state_diff"] == 0.0
    assert set(prov["metrics"]["tracking"]) == {"uniform", "task"}
    assert prov["metrics"]["tracking"]["task"]["n"] == 2 and len(prov["tracking"]["sets"]["task"]["commands"]) == 2
    assert {p.name for p in entry.path.iterdir()} == {"config.json", "model.safetensors", "robot.xml",
                                                      "reference.safetensors", "export_check.json", "provenance.json",
                                                      "MANIFEST.json"}
    loaded = load_gait("zoo:quadruped/go1-gait", zoo_root=tmp_path / "zoo")
    assert loaded.digest == entry.digest
    task = QuadrupedTask(gait="zoo:quadruped/go1-gait", observe_images=False)
    monkeypatch.setenv("MORE_ZOO", str(tmp_path / "zoo"))
    assert task.gait.digest == entry.digest
    # an export taken at another point of the training is refused
    import shutil

    stale = tmp_path / "stale"
    shutil.copytree(FIXTURE / "tiny_gait", stale)
    cfg = json.loads((stale / "config.json").read_text())
    cfg["trained"]["env_steps"] = 1
    (stale / "config.json").write_text(json.dumps(cfg))
    with pytest.raises(SystemExit, match="export it again"):
        publish.main(["--export", str(stale), "--run", str(FIXTURE / "tiny_gait_run"), "--zoo", str(tmp_path / "z2")])
    assert not (tmp_path / "z2" / "quadruped").exists()


def test_gait_observation_layout(gait):
    import mujoco

    model = mujoco.MjModel.from_xml_string(gait.robot_xml)
    data = mujoco.MjData(model)
    home = model.keyframe("home")
    data.qpos[:], data.ctrl[:] = home.qpos, home.ctrl
    mujoco.mj_forward(model, data)
    ctl = GaitController(gait, model, data)
    obs = ctl.observation(np.array([0.4, -0.2, 0.3]))
    assert obs.shape == (gait.config.obs_size,) == (48,)
    np.testing.assert_allclose(obs[6:9], [0, 0, -1], atol=1e-6)      # gravity in the IMU frame, standing level
    np.testing.assert_allclose(obs[9:21], 0, atol=1e-9)              # at the default pose
    np.testing.assert_allclose(obs[45:48], [0.4, -0.2, 0.3], rtol=1e-6)


def test_geometry_mode_rule():
    xs = np.linspace(0.5, 4.5, 50)
    left = np.stack([xs, 0.45 * np.sin(np.pi * (xs - 0.5) / 4.0)], axis=1)
    assert G.mode_of_path(left) == "left"
    assert G.mode_of_path(left * [1, -1]) == "right"
    assert G.mode_of_path(left * [1, 0.3]) is None                    # crosses x = 2.5 within the pillar's radius
    assert G.mode_of_path(left[:20]) is None                          # never gets to the pillar
    assert G.crossing_y(np.array([[2.0, 0.0], [3.0, 1.0]])) == pytest.approx(0.5)


def test_resets_are_deterministic_and_inside_their_split(gait):
    env = QuadrupedEnv(gait, split="eval", observe_images=False)
    _, info_a = env.reset(seed=3)
    _, info_b = env.reset(seed=3)
    np.testing.assert_array_equal(info_a["state"], info_b["state"])
    _, info_c = env.reset(seed=4)
    assert not np.array_equal(info_a["state"][6:8], info_c["state"][6:8])
    r = G.RESETS["eval"]
    for seed in range(8):
        start = G.sample_reset("eval", seed)
        assert r["x"][0] <= start["x"] <= r["x"][1] and r["y"][0] <= start["y"] <= r["y"][1]
        assert r["goal_y"][0] <= start["goal"][1] <= r["goal_y"][1]
    assert G.sample_reset("demo", 0)["x"] != G.sample_reset("eval", 0)["x"]  # each split its own stream
    with pytest.raises(ValueError, match="unknown quadruped reset split"):
        QuadrupedEnv(gait, split="nope")


def test_observation_image_shows_the_course(gait):
    env = QuadrupedEnv(gait, split="eval", image_size=(48, 96))
    obs, info = env.reset(seed=0)
    assert obs["image"].shape == (48, 96, 3) and obs["image"].dtype == np.uint8
    assert obs["state"].shape == (5,)
    np.testing.assert_allclose(obs["state"][:2], [np.cos(info["state"][2]), np.sin(info["state"][2])], rtol=1e-5)
    img = obs["image"].astype(int)
    red = (img[..., 0] > 150) & (img[..., 1] < 90)
    green = (img[..., 1] > 150) & (img[..., 0] < 90)
    blue = (img[..., 2] > 120) & (img[..., 0] < 90)
    # the pillar at x = 2.5 about half way across, the goal at the right, the robot at the left
    assert red.any() and green.any() and blue.any()
    assert 0.4 < np.nonzero(red)[1].mean() / 96 < 0.6
    assert np.nonzero(green)[1].mean() / 96 > 0.8
    assert np.nonzero(blue)[1].mean() / 96 < 0.25


def test_episode_endings(gait):
    env = QuadrupedEnv(gait, split="eval", observe_images=False)
    _, info = env.reset(seed=0, options={"x": 2.5, "y": 0.3, "yaw": 0.0})  # trunk overlapping the pillar
    assert info["collided"]
    _, _, terminated, _, info = env.step([0, 0, 0])
    assert terminated and info["collided"] and not info["is_success"]
    _, info = env.reset(seed=0, options={"x": 4.4, "y": 0.0, "goal": [4.5, 0.05]})
    assert info["is_success"] and not info["collided"]
    _, reward, terminated, _, info = env.step([0, 0, 0])
    assert terminated and reward == 1.0
    _, info = env.reset(seed=0)
    assert not (info["is_success"] or info["collided"] or info["fell"] or info["left_arena"])
    env.max_episode_steps = 2
    env.step([0, 0, 0])
    _, _, terminated, truncated, _ = env.step([0, 0, 0])
    assert truncated and not terminated
    with pytest.raises(ValueError, match="v_x, v_y, yaw_rate"):
        env.step([0.1, 0.2])


def test_the_tracking_command_writes_its_report_once(tmp_path, capsys):
    """`python -m more_plugins.quadruped.gait.tracking`: the report (code fingerprint, the gait's digest, both
    command sets) is written whole; an existing file is never replaced."""
    from more_plugins.quadruped.gait import tracking

    out = tmp_path / "t" / "tracking.json"
    tracking.main(["--gait", str(FIXTURE / "tiny_gait"), "--out", str(out), "--commands", "2"])
    rep = json.loads(out.read_text())
    assert rep["code"]["sha256"] and rep["digest"] == load_gait(FIXTURE / "tiny_gait").digest
    assert set(rep["tracking"]["sets"]) == {"uniform", "task"}
    assert all(len(s["commands"]) == 2 for s in rep["tracking"]["sets"].values())
    with pytest.raises(SystemExit, match="exists"):
        tracking.main(["--gait", str(FIXTURE / "tiny_gait"), "--out", str(out), "--commands", "2"])
