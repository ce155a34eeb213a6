"""Tiny end-to-end runs on the real Push-T simulator: demos -> `more train` -> `more apply` -> zoo -> report."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from more_framework.data.demos import generate_demos
from more_framework.data.episodes import save_episodes
from more_framework.engine import run_spec
from more_framework.eval.latency import count_flops
from more_framework.spec.loader import load_spec
from more_framework.zoo.store import ZooStore
from more_plugins.diffusion_policy.backbone import DiffusionPolicyBackbone
from more_plugins.push_t.task import PushTTask

#: the tiny base these tests train into their own zoo (the shipped spec names the repository zoo's version)
TINY_BASE = "policy.checkpoint=zoo:push_t/dp-base@1"

ROOT = Path(__file__).resolve().parent.parent
TINY_DP = "{down_dims: [16, 32], diffusion_step_embed_dim: 16, n_groups: 4}"


@pytest.fixture(scope="module")
def workspace(tmp_path_factory, train_tiny_base):
    ws = tmp_path_factory.mktemp("ws")
    task = PushTTask()
    eps, _ = generate_demos(task, {"left": 5, "right": 5}, seed=3)
    save_episodes(eps, ws / "demos", task="push_t", modes=list(task.modes))
    report = train_tiny_base(
        "push_t_dp_base", ws, f"dataset={ws / 'demos'}", f"backbone.config={TINY_DP}", "training.steps=60",
        "training.warmup_steps=5", "training.checkpoint_every=30", "eval.seeds=2", "task.options.max_episode_steps=24")
    return ws, report


def test_more_train_publishes_a_base_policy_with_provenance(workspace):
    ws, report = workspace
    assert report["zoo_entry"] == "push_t/dp-base@1"
    entry = ZooStore(ws / "zoo").resolve("push_t/dp-base")
    prov = entry.provenance
    assert prov["kind"] == "base" and prov["backbone"] == "diffusion_policy"
    assert prov["data"]["episodes"] == {"left": 5, "right": 5}
    assert len(prov["data"]["fingerprint"]) == 64 and len(prov["code"]["sha256"]) == 64
    assert prov["training"]["steps"] == 60
    assert set(prov["metrics"]["targets"]) == {"left", "right"}
    # a snapshot was written for resuming
    assert (ws / "push_t_dp_base" / "state" / "state.safetensors").exists()


def test_tiny_edit_end_to_end(workspace):
    ws, _ = workspace
    spec = load_spec(ROOT / "specs/push_t.yaml", [
        f"zoo={ws / 'zoo'}", TINY_BASE, f"data.dataset={ws / 'demos'}", "data.per_mode={left: 5, right: 5}",
        "classifier.max_epochs=3", "classifier.feature_draws=1", "edit.steps=8", "edit.val_every=4",
        "edit.gamma=1.0", "eval.seeds=3", "eval.latency_repeats=3", "task.options.max_episode_steps=24",
        f"output_dir={ws / 'run'}"])
    res = run_spec(spec)
    rep = json.loads(res.report_json.read_text())
    assert [t["label"] for t in rep["targets"]] == ["left", "right"]
    for t in rep["targets"]:
        for side in ("base", "edited"):
            assert t[side]["n"] == 3
            assert 0.0 <= t[side]["sr"] <= t[side]["tcr"] <= 100.0
        hist = t["edited"]["per_seed"][0]["edit"]["history"]
        assert [h["step"] for h in hist] == [0, 4, 8]
    assert rep["editing_data"]["episodes"] == {"left": 5, "right": 5}
    assert rep["latency"]["ratio"] > 0
    # the evidence a record needs: the code as the run started, what it loaded, intervals and counts
    assert len(rep["code"]["files"]) > 50 and "more_framework/engine.py" in rep["code"]["files"]
    assert {p["name"] for p in rep["code"]["plugins"]} >= {"push_t", "diffusion_policy", "more"}
    assert rep["loaded"] == {"push_t/dp-base@1": ZooStore(ws / "zoo").resolve("push_t/dp-base@1").digest}
    for t in rep["targets"]:
        lo, hi = t["edited"]["sr_ci95"]
        assert lo - 1e-9 <= t["edited"]["sr"] <= hi + 1e-9 and t["edited"]["completed"] <= t["edited"]["n"]
    pooled = rep["summary"]["edited"]["pooled"]
    assert pooled["n"] == 6 and pooled["completed"] == sum(t["edited"]["completed"] for t in rep["targets"])
    assert rep["latency"]["architecture"]["same_network"] is True
    assert "the same FLOPs per action chunk (compared in this run)" in res.report_md.read_text()
    for art in ("plot", "rerun", "json"):
        assert Path(rep["artifacts"][art]).stat().st_size > 0
    assert "| left |" in res.report_md.read_text()
    # the edited policies are in the zoo, verified, with their parent and the spec that made them
    zoo = ZooStore(ws / "zoo")
    base = DiffusionPolicyBackbone().load(zoo.resolve("push_t/dp-base").path)
    for t in ("left", "right"):
        e = zoo.resolve(f"push_t/dp-more-{t}")
        prov = e.provenance
        assert prov["kind"] == "edited" and prov["target"] == [t]
        assert prov["parent"]["ref"] == "push_t/dp-base@1"
        assert prov["spec"]["edit"]["gamma"] == 1.0
        edited = DiffusionPolicyBackbone().load(e.path)
        # same architecture and inference path, different weights
        assert edited.state_dict().keys() == base.state_dict().keys()
        assert any(not torch.equal(a, b) for a, b in zip(edited.model.parameters(), base.model.parameters()))
        assert torch.equal(edited.obs_normalizer.low, base.obs_normalizer.low)
        # zero added inference cost, counted exactly
        obs = {"state": torch.zeros(1, base.n_obs_steps, 5)}
        assert count_flops(edited, obs) == count_flops(base, obs) > 0


def test_cli_apply_prints_report_paths(workspace):
    ws, _ = workspace
    env = dict(os.environ, MORE_PROGRESS="0")
    # the editing demonstrations do not exist yet: the spec says how to generate them
    r = subprocess.run([sys.executable, "-m", "more_framework.cli", "apply", str(ROOT / "specs/push_t.yaml"),
                        f"zoo={ws / 'zoo'}", TINY_BASE, f"data.dataset={ws / 'generated'}", "data.per_mode=null",
                        "data.generate={per_mode: {left: 3, right: 3}, seed: 7}",
                        "targets=[[left]]", "classifier.max_epochs=2", "classifier.feature_draws=1",
                        "edit.steps=2", "edit.ema=0.9", "eval.seeds=2", "eval.latency_repeats=2", "eval.record_rerun=false",
                        "task.options.max_episode_steps=100", "publish.enabled=false", f"output_dir={ws / 'cli'}"],
                       capture_output=True, text=True, env=env, cwd=ROOT)
    assert r.returncode == 0, r.stderr[-3000:]
    assert f"REPORT_MD={ws / 'cli' / 'report.md'}" in r.stdout
    assert f"REPORT_JSON={ws / 'cli' / 'report.json'}" in r.stdout
    assert not (ws / "cli" / "rollouts.rrd").exists()
    rep = json.loads((ws / "cli" / "report.json").read_text())
    assert rep["editing_data"]["episodes"] == {"left": 3, "right": 3}
    assert (ws / "generated" / "meta.json").exists()


def test_zoo_evaluate_records_a_checksummed_evaluation_beside_the_entry(workspace, tmp_path):
    from more_framework.eval.zoo_evaluate import evaluate_entry
    from more_framework.records import load_record, write_record
    from more_framework.zoo.store import ZooError

    ws, _ = workspace
    store = ZooStore(ws / "zoo")
    entry = store.resolve("push_t/dp-base@1")
    digest, files = entry.digest, sorted(p.name for p in entry.path.iterdir())
    rep = evaluate_entry(store, "push_t/dp-base@1", seeds=2, seed_start=500, split="eval")
    assert rep["n"] == 2 and set(rep["targets"]) == {"left", "right"} and rep["entry_digest"] == digest
    assert rep["code"]["git_commit"] and "files" in rep["code"]
    # the entry is untouched; the evaluation lies beside it and checks out
    assert entry.digest == digest and sorted(p.name for p in entry.path.iterdir()) == files
    store.verify(entry)
    (ev,) = store.evaluations(entry)
    assert ev["ok"] and ev["evaluation"]["targets"]["left"]["n"] == 2
    with pytest.raises(ZooError, match="never replaced"):
        evaluate_entry(store, "push_t/dp-base@1", seeds=2, seed_start=500, split="eval")
    # a record of it goes where the tables read it, and is never overwritten unless asked
    path = write_record(rep, "zoo_evaluate", "t_eval", root=tmp_path)
    assert load_record("t_eval", root=tmp_path)["report"]["entry"] == "push_t/dp-base@1"
    with pytest.raises(ValueError, match="exists"):
        write_record(rep, "zoo_evaluate", "t_eval", root=tmp_path)
    assert path.stat().st_mode & 0o044 == 0o044  # readable by others (a shared checkout)
    # tampering with an evaluation is seen
    f = Path(ev["path"])
    f.write_text(f.read_text().replace('"n": 2', '"n": 3', 1))
    (bad,) = store.evaluations(entry)
    assert not bad["ok"] and bad["problem"] == "checksum mismatch"


def test_more_train_is_bit_identical_for_a_seed_and_refuses_another_runs_state(workspace, tmp_path,
                                                                                 train_tiny_base):
    from safetensors.torch import load_file

    ws, first = workspace
    again = train_tiny_base(
        "push_t_dp_base", tmp_path, f"dataset={ws / 'demos'}", f"backbone.config={TINY_DP}", "training.steps=60",
        "training.warmup_steps=5", "training.checkpoint_every=30", "eval.seeds=2", "task.options.max_episode_steps=24")
    a = load_file(str(ZooStore(ws / "zoo").resolve("push_t/dp-base@1").path / "model.safetensors"))
    b = load_file(str(ZooStore(tmp_path / "zoo").resolve("push_t/dp-base@1").path / "model.safetensors"))
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    # the total wall time and the code of every segment are recorded
    assert again["training"]["wall_s"] == pytest.approx(sum(s["wall_s"] for s in again["training"]["segments"]))
    assert again["code"]["git_commit"] and again["started"]
    # the same state directory with another data filter is another run's state: refused, not resumed
    with pytest.raises(ValueError, match="another run"):
        train_tiny_base(
            "push_t_dp_base", tmp_path, f"dataset={ws / 'demos'}", f"backbone.config={TINY_DP}", "training.steps=60",
            "training.warmup_steps=5", "training.checkpoint_every=30", "eval.seeds=2",
            "task.options.max_episode_steps=24", "keep_modes=[left]", "publish.name=push_t/dp-filtered-left")


def test_fetch_exports_a_deployable_policy(workspace, tmp_path):
    ws, _ = workspace
    out = ZooStore(ws / "zoo").fetch("push_t/dp-base", tmp_path / "deploy")
    pol = DiffusionPolicyBackbone().load(out)
    a = pol.predict_action_chunk({"state": torch.full((1, 2, 5), 250.0)}, generator=torch.Generator().manual_seed(0))
    assert a.shape == (1, 8, 2)


def test_compare_methods_end_to_end(workspace):
    from more_framework.compare import compare_methods

    ws, _ = workspace
    spec = load_spec(ROOT / "specs/push_t.yaml", [
        f"zoo={ws / 'zoo'}", TINY_BASE, f"data.dataset={ws / 'demos'}", "data.per_mode={left: 5, right: 5}",
        "targets=[[left]]", "classifier.max_epochs=2", "classifier.feature_draws=1", "edit.steps=4",
        "edit.val_every=2", "eval.seeds=3", "eval.latency_repeats=3", "task.options.max_episode_steps=16",
        f"output_dir={ws / 'cmp'}"])
    rep = compare_methods(spec, ["more", "cpl", "dynaguide", "filtered_retrain"], method_options={
        "cpl": {"val_every": 2, "pairs": 4}, "dynaguide": {"train_steps": 50, "iterations": 2},
        "filtered_retrain": {"steps": 10}})
    rows = {r["method"]: r for r in rep["rows"]}
    assert list(rows) == ["original policy", "more", "cpl", "dynaguide", "filtered_retrain"]
    assert rows["dynaguide"]["kind"] == "steered" and rows["more"]["kind"] == "edited"
    for name in ("more", "cpl", "dynaguide", "filtered_retrain"):
        assert rows[name]["per_target"]["left"]["n"] == 3
        assert 0 <= rows[name]["sr"]["avg"] <= rows[name]["tcr"]["avg"] <= 100
    for name in rows:  # the spec's eval.robustness: every row also has the wider starts (as many as eval.seeds)
        assert rows[name]["per_target_robust"]["left"]["n"] == 3
    # its latency was measured (how much more guided sampling computes is checked by counting denoiser calls in
    # tests/test_baselines.py: timings belong in benchmarks/, not in assertions on a shared machine)
    assert rows["dynaguide"]["latency_ratio"] > 0
    for k in ("json", "markdown", "plot", "rollouts"):
        assert Path(rep["paths"][k]).stat().st_size > 0
    assert "| dynaguide | steered |" in Path(rep["paths"]["markdown"]).read_text()
    # compare does not publish by default
    assert not list((ws / "zoo" / "push_t").glob("dp-more-left/v2"))


def test_wider_starts_are_evaluated_for_base_and_edited_policy(workspace):
    """eval.robustness: the base and each edited policy also run from the task's wider starts; the report pools
    them per target over the training seeds, and the wider split's resets are other starts than the evaluation's."""
    ws, _ = workspace
    spec = load_spec(ROOT / "specs/push_t.yaml", [
        f"zoo={ws / 'zoo'}", TINY_BASE, f"data.dataset={ws / 'demos'}", "data.per_mode={left: 5, right: 5}",
        "targets=[[left]]", "classifier.max_epochs=2", "classifier.feature_draws=1", "edit.steps=2",
        "edit.val_every=2", "eval.seeds=2", "eval.training_seeds=[0,1]", "eval.latency_repeats=1",
        "eval.record_rerun=false", "eval.robustness={split: eval_wide, seeds: 3}", "publish.enabled=false",
        "task.options.max_episode_steps=16", f"output_dir={ws / 'wide'}"])
    res = run_spec(spec)
    rep = json.loads(res.report_json.read_text())
    t = rep["targets"][0]
    assert t["base_robust"]["n"] == t["edited_robust"]["n"] == 6  # 3 starts x 2 training seeds
    assert [s["robustness"]["n"] for s in t["edited"]["per_seed"]] == [3, 3]
    assert t["edited_robust"]["completed"] == sum(s["robustness"]["completed"] for s in t["edited"]["per_seed"])
    assert t["base"]["n"] == 4 and rep["eval"]["robustness"] == {"split": "eval_wide", "seeds": 3,
                                                                 "seed_start": 300_000}
    assert "## Wider starts (`eval_wide`)" in res.report_md.read_text()
    env = PushTTask().make_env(split="eval_wide")
    wide = env.reset(seed=300_000)[0]["state"]
    env.close()
    env = PushTTask().make_env(split="eval")
    narrow = env.reset(seed=300_000)[0]["state"]
    env.close()
    assert not np.allclose(wide[2:], narrow[2:])  # the wider split also moves the T


def test_a_reset_split_the_task_does_not_have_is_refused_naming_the_field():
    from more_framework.resolve import resolve_spec
    from more_framework.spec.loader import SpecError

    spec = load_spec(ROOT / "specs/push_t.yaml", ["eval.robustness={split: eval_wider}"])
    with pytest.raises(SpecError, match=r"eval.robustness.split: task 'push_t' has no reset split 'eval_wider'; "
                                        r"its splits: eval, eval_wide, demo"):
        resolve_spec(spec)


def test_the_anchors_rollouts_are_refused_on_an_evaluation_split_or_without_an_anchor():
    from more_framework.resolve import resolve_spec
    from more_framework.spec.loader import SpecError

    spec = load_spec(ROOT / "specs/push_t.yaml", ["edit.anchor=1", "edit.anchor_rollouts={split: eval_wide}"])
    with pytest.raises(SpecError, match=r"edit.anchor_rollouts.split: 'eval_wide' is a split the evaluation uses"):
        resolve_spec(spec)
    spec = load_spec(ROOT / "specs/push_t.yaml", ["edit.anchor=1", "edit.anchor_rollouts={split: demo_wide}"])
    with pytest.raises(SpecError, match=r"edit.anchor_rollouts.split: task 'push_t' has no reset split 'demo_wide'"):
        resolve_spec(spec)
    with pytest.raises(SpecError, match=r"edit.anchor_rollouts sets where the anchor is computed; it needs "
                                        r"edit.anchor > 0"):
        load_spec(ROOT / "specs/push_t.yaml", ["edit.anchor_rollouts={count: 10}"])
    spec = load_spec(ROOT / "specs/push_t.yaml", ["edit.anchor=1", "edit.anchor_rollouts={count: 10}"])
    assert resolve_spec(spec).spec.edit.anchor_rollouts.split == "demo"


def test_the_anchor_on_the_bases_rollouts_runs_through_the_engine(tiny_push_t_ws, tmp_path):
    """edit.anchor_rollouts end to end: the base's rollouts from the demonstrations' split are collected once per
    training seed, labeled by the labeler named there (the spec's own, annotation, labels no rollout), reported,
    and the anchor term is in the edit's history; an unknown labeler is refused before any work."""
    from test_sweep import TINY_EDIT

    from more_framework.resolve import resolve_spec
    from more_framework.spec.loader import SpecError

    ws = tiny_push_t_ws
    over = [f"zoo={ws / 'zoo'}", f"data.dataset={ws / 'demos'}", *TINY_EDIT, f"output_dir={tmp_path / 'out'}",
            "edit.anchor=1", "edit.anchor_rollouts={count: 6, only_successful: false, labeler: geometry}",
            "targets=[[right]]"]  # the tiny base's rollouts (these seeds) go round on the right
    with pytest.raises(SpecError, match=r"edit.anchor_rollouts.labeler: .*'nope'.*annotation"):
        resolve_spec(load_spec(ROOT / "specs/push_t.yaml", over + ["edit.anchor_rollouts.labeler=nope"]))
    res = run_spec(load_spec(ROOT / "specs/push_t.yaml", over))
    rep = json.loads(res.report_json.read_text())
    a = rep["prepare"]["0"]["anchor_rollouts"]
    assert a["source"] == "rollouts" and 0 < sum(a["episodes"].values()) <= 6 and a["fingerprint"]
    assert a["train_windows"] > 0
    hist = rep["targets"][0]["edited"]["per_seed"][0]["edit"]["history"]
    assert all("anchor" in h for h in hist[1:]) and "val_anchor" in hist[0]
    assert "base rollouts from split 'demo'" in res.report_md.read_text()
