"""Offline (open-loop) evaluation: on a toy whose answer is known, on a data-only task (``recorded``) edited from a
LeRobotDataset with no simulator at all, and the spec errors that keep closed-loop settings off a data-only task."""

import json
import os
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np
import pytest
from test_lerobot_diffusion import KEYS, rebuild
from test_more_synthetic import make_windows, up_fraction

from more_framework.data.editing import EditingData
from more_framework.data.episodes import Episode
from more_framework.engine import run_spec
from more_framework.eval.offline import offline_scores
from more_framework.method.classifier import train_classifier
from more_framework.method.edit import EditSettings, run_edit
from more_framework.method.losses import target_mask
from more_framework.method.more import cache_features
from more_framework.resolve import SpecError
from more_framework.spec.loader import load_spec
from more_framework.spec.schema import RolloutData
from more_framework.zoo.store import ZooStore
from more_plugins.diffusion_policy.features import DPActionReconstruction

ROOT = Path(__file__).resolve().parent.parent


def toy_data(tr, va) -> EditingData:
    """The toy's windows as editing data: every held-out window its own one-step episode."""
    n = len(va)
    eps = [Episode({"state": np.zeros((1, 2), np.float32)}, np.zeros((1, 1), np.float32), np.zeros((1, 0)), True)
           for _ in range(n)]
    labels = ["up" if m == 0 else "down" for m in va.mode.tolist()]
    return EditingData(eps, labels, ["up", "down"], [], list(range(n)), tr, va, {}, "toy")


def test_offline_scores_see_the_redirect_that_sampling_shows(bimodal_policy):
    """MoRE edits the bimodal toy toward 'up'; the open-loop view of the held-out windows says what sampling says."""
    fx = DPActionReconstruction()
    tr, va = make_windows(1024, 1), make_windows(256, 2)
    x, y = cache_features(fx, bimodal_policy, tr, draws=2, seed=0)
    xv, yv = cache_features(fx, bimodal_policy, va, draws=2, seed=1)
    clf = train_classifier(x, y, xv, yv, 2, max_epochs=15, seed=0)
    s = EditSettings(gamma=0.05, tau=0.5, steps=120, lr=1e-3, batch_size=128, val_every=20)
    res = run_edit(bimodal_policy, fx, clf.classifier, tr.subset(tr.mode == 0), tr.subset(tr.mode != 0),
                   va.subset(va.mode == 0), va.subset(va.mode != 0), target_mask([0], 2), s, seed=0)
    data = toy_data(tr, va)
    sc = offline_scores(res.policy, bimodal_policy, fx, clf.classifier, data, ("up",), seed=0)
    assert sc["views"] == ["sampled", "features"] and sc["open_loop"]
    sampled = sc["sampled"]
    n_down = int((va.mode != 0).sum())
    assert sampled["edited"]["redirected_windows"]["n"] == n_down
    # the base samples either mode: about half of the 'down' windows' chunks already go up; the edit sends most up
    assert 25 < sampled["base"]["redirected_windows"]["rate"] < 75
    assert sampled["edited"]["redirected_windows"]["rate"] > 85
    assert sampled["edited"]["kept_windows"]["rate"] > 85
    # the share of sampled chunks the classifier puts in S is the share that goes up when sampled
    in_s = (sampled["edited"]["redirected_windows"]["k"] + sampled["edited"]["kept_windows"]["k"]) / len(va)
    assert abs(in_s - up_fraction(res.policy, n=256, seed=2)) < 0.1
    lo, hi = sampled["edited"]["redirected_windows"]["ci95"]
    assert lo < sampled["edited"]["redirected_windows"]["rate"] < hi or hi == 100.0
    rt = sc["retain"]
    assert rt["ratio"] == pytest.approx(rt["edited"] / rt["base"]) and rt["ratio_ci95"][0] <= rt["ratio"]
    assert len(sc["per_episode"]) == len(va)
    # every toy episode is one window: the initial-state view samples each 16 times; the base goes up about half of
    # the time from any state, the edited policy from most
    ini = sc["initial"]
    assert ini["draws"] == 16 and ini["episodes"] == len(va) and ini["view"] == "sampled"
    assert ini["edited"]["draws_in_s"]["n"] == 16 * len(va)
    assert 25 < ini["base"]["share"] < 75 and ini["edited"]["share"] > 85
    assert ini["edited"]["share_ci95"][0] <= ini["edited"]["share"] <= ini["edited"]["share_ci95"][1]
    assert abs(ini["edited"]["share"] / 100 - up_fraction(res.policy, n=256, seed=3)) < 0.1
    assert sc["per_episode"][0]["initial_in_s"]["edited"] == ini["edited"]["per_episode"][0]
    # the base against itself: the same noise, so exactly the same numbers
    same = offline_scores(bimodal_policy, bimodal_policy, fx, clf.classifier, data, ("up",), seed=0)
    assert same["sampled"]["edited"] == same["sampled"]["base"] and same["retain"]["ratio"] == pytest.approx(1.0)
    assert same["initial"]["edited"] == same["initial"]["base"]


def recorded_overrides(tmp_path, src) -> list[str]:
    keys = "{" + ", ".join(f"'{k}': {v}" for k, v in KEYS.items()) + "}"
    return ["task.name=recorded", "task.options={modes: [handle_first, blade_first], name: knife_handover}",
            "eval.mode=offline", "policy.backbone=lerobot_diffusion", f"policy.checkpoint={src}",
            f"policy.options={{observation_keys: {keys}}}", "features.name=dp_action_reconstruction",
            "classifier.max_epochs=2", "classifier.feature_draws=2", "edit.steps=4", "edit.val_every=2",
            "edit.batch_size=8", "eval.latency_repeats=2", f"zoo={tmp_path / 'zoo'}",
            "publish.name=knife_robot/lerobot-dp-{method}-{target}", f"output_dir={tmp_path / 'run'}"]


def test_a_data_only_task_is_edited_and_evaluated_without_a_simulator(tmp_path):
    src = rebuild("diffusion_v044", tmp_path)
    spec = load_spec(ROOT / "specs" / "knife_handover_lerobot.yaml", recorded_overrides(tmp_path, src))
    result = run_spec(spec)
    r = result.report
    assert r.kind == "offline" and r.task == "knife_handover" and "no rollout was run" in r.note
    md = result.report_md.read_text()
    assert "**Open-loop estimate: no rollout was run." in md and "SR" not in md
    (t,) = r.targets
    sc = t.per_seed[0]["scores"]
    assert sc["views"] == ["sampled", "features"]
    held_out = r.editing_data["val_episodes"]
    assert sc["sampled"]["edited"]["redirected_episodes"]["n"] == held_out["blade_first"]
    assert sc["sampled"]["edited"]["kept_episodes"]["n"] == held_out["handle_first"]
    assert {e["mode"] for e in sc["per_episode"]} == {"handle_first", "blade_first"}
    assert sc["initial"]["episodes"] == sum(held_out.values()) and "initial states" in md
    assert r.latency.architecture["same_network"]
    entry = ZooStore(tmp_path / "zoo").resolve(t.zoo_entry)
    assert entry.provenance["metrics"]["eval_mode"] == "offline"
    assert json.loads((entry.path / "config.json").read_text())["type"] == "diffusion"  # LeRobot's layout
    saved = json.loads(result.report_json.read_text())  # what a record keeps: everything above, from the file
    assert saved["kind"] == "offline" and saved["targets"][0]["zoo_entry"] == t.zoo_entry
    assert saved["targets"][0]["per_seed"][0]["scores"] == json.loads(json.dumps(sc))
    assert saved["classifier"]["0"]["val_accuracy"] == r.classifier["0"]["val_accuracy"] and "0" in saved["prepare"]


def test_a_data_only_task_refuses_what_needs_a_simulator(tmp_path):
    src = rebuild("diffusion_v044", tmp_path)
    base = recorded_overrides(tmp_path, src)
    with pytest.raises(SpecError, match="eval.mode: task 'knife_handover' has no simulator"):
        run_spec(load_spec(ROOT / "specs" / "knife_handover_lerobot.yaml", [*base, "eval.mode=closed_loop"]))
    spec = load_spec(ROOT / "specs" / "knife_handover_lerobot.yaml", base)
    rollouts = spec.model_copy(update={"data": RolloutData(source="rollouts", count=10)})
    with pytest.raises(SpecError, match="data.source: task 'knife_handover' has no simulator to roll out in"):
        run_spec(rollouts)
    assert not (tmp_path / "run" / "report.json").exists()


def test_more_apply_prints_and_records_an_offline_run_as_open_loop(tmp_path, monkeypatch):
    from typer.testing import CliRunner

    import more_framework.records as records_mod
    from more_framework.cli import app

    src = rebuild("diffusion_v044", tmp_path)
    records = tmp_path / "records"
    monkeypatch.setattr(records_mod, "records_dir", lambda root=None: records if root is None else Path(root))
    r = CliRunner().invoke(app, ["apply", str(ROOT / "specs" / "knife_handover_lerobot.yaml"),
                                 *recorded_overrides(tmp_path, src), "--record", "offline_cli"])
    assert r.exit_code == 0, r.output
    assert "OPEN-LOOP estimates" in r.output and "no rollout was run" in r.output
    rec = json.loads((records / "offline_cli.json").read_text())
    assert rec["kind"] == "offline" and rec["report"]["kind"] == "offline"
    assert rec["report"]["targets"][0]["per_seed"][0]["scores"]["views"] == ["sampled", "features"]


def test_the_shipped_data_only_spec_runs_on_the_shipped_vla(tmp_path):
    """specs/knife_handover_recorded.yaml as shipped (π0.5 base from the zoo, LeRobotDataset, task recorded), at a
    few steps: π0.5's prefix features do not depend on the action, so the only view is the window features."""
    spec = load_spec(ROOT / "specs" / "knife_handover_recorded.yaml", [
        "classifier.max_epochs=2", "edit.steps=2", "edit.val_every=1", "edit.batch_size=4", "eval.latency_repeats=1",
        f"output_dir={tmp_path / 'run'}", "publish.enabled=false"])
    r = run_spec(spec).report
    (t,) = r.targets
    assert t.per_seed[0]["scores"]["views"] == ["features"] and t.zoo_entry is None
    assert r.backbone == "pi05" and r.editing_data["dataset"]["format"] == "LeRobotDataset v3.0"


def test_spec_validate_checks_a_data_only_spec_on_recorded_windows():
    from typer.testing import CliRunner

    from more_framework.cli import app

    r = CliRunner().invoke(app, ["spec", "validate", str(ROOT / "specs" / "knife_handover_recorded.yaml")])
    assert r.exit_code == 0, r.output
    assert "contract: " in r.output and "ok " in r.output
