"""Tiny policies on the real ManiSkill3 tasks (CPU simulation): `more train` on the shipped demonstrations, a
MoRE edit through the engine (Push-Wall 2 -> 1, Push-Pillars 4 -> 2 over all six pairs), and rollouts whose
environments step in worker processes."""

import json
from pathlib import Path

import numpy as np
import pytest

from more_framework.engine import run_spec
from more_framework.eval.rollout import rollout_policy
from more_framework.spec.loader import load_spec
from more_framework.zoo.store import ZooStore
from more_plugins.diffusion_policy.backbone import DiffusionPolicyBackbone

ROOT = Path(__file__).resolve().parent.parent
TINY_DP = "{down_dims: [16, 32], diffusion_step_embed_dim: 16, n_groups: 4}"
STEPS = 24  # episode step limit in these tests: a few policy chunks

pytestmark = pytest.mark.maniskill


@pytest.fixture(scope="module")
def zoo(tmp_path_factory, train_tiny_base):
    ws = tmp_path_factory.mktemp("maniskill")
    tiny = (f"backbone.config={TINY_DP}", "training.steps=30", "training.warmup_steps=5", "training.checkpoint_every=30",
            "eval.seeds=2", f"task.options.max_episode_steps={STEPS}")
    reports = {t: train_tiny_base(f"{t}_dp_base", ws, *tiny) for t in ("push_wall", "push_pillars")}
    return ws, reports


def _edit_overrides(ws: Path, name: str) -> list[str]:
    return [f"zoo={ws / 'zoo'}", "classifier.max_epochs=2", "classifier.feature_draws=1", "edit.steps=4",
            "edit.val_every=2", "edit.batch_size=16", "eval.seeds=2", "eval.latency_repeats=2",
            "eval.record_rerun=false", f"task.options.max_episode_steps={STEPS}", "publish.enabled=false",
            f"output_dir={ws / name}"]


def test_more_train_publishes_maniskill_base_policies(zoo):
    ws, reports = zoo
    store = ZooStore(ws / "zoo")
    wall = store.resolve("push_wall/dp-base").provenance
    assert wall["data"]["episodes"] == {"left": 30, "right": 30}
    assert set(wall["metrics"]["targets"]) == {"left", "right"}
    pillars = store.resolve("push_pillars/dp-base").provenance
    assert pillars["data"]["episodes"] == {"L": 30, "LG": 30, "RG": 30, "R": 30}
    assert reports["push_pillars"]["zoo_entry"] == "push_pillars/dp-base@1"


def test_push_wall_edit_end_to_end(zoo):
    ws, _ = zoo
    res = run_spec(load_spec(ROOT / "specs/push_wall.yaml", _edit_overrides(ws, "wall_edit")))
    rep = json.loads(res.report_json.read_text())
    assert [t["label"] for t in rep["targets"]] == ["left", "right"]
    assert rep["editing_data"]["episodes"] == {"left": 30, "right": 30}
    for t in rep["targets"]:
        assert t["edited"]["n"] == 2 and 0.0 <= t["edited"]["sr"] <= t["edited"]["tcr"] <= 100.0
        assert [h["step"] for h in t["edited"]["per_seed"][0]["edit"]["history"]] == [0, 2, 4]


def test_push_pillars_every_pair_of_routes_in_one_run(zoo):
    """4 -> 2: `targets: {size: 2}` expands to the six pairs; each is edited and evaluated, and a rollout counts
    toward SR when its route is either member of the pair."""
    ws, _ = zoo
    res = run_spec(load_spec(ROOT / "specs/push_pillars.yaml",
                             _edit_overrides(ws, "pillars_pairs") + ["targets={size: 2}"]))
    rep = json.loads(res.report_json.read_text())
    pairs = [tuple(t["target"]) for t in rep["targets"]]
    assert len(pairs) == 6 and len(set(pairs)) == 6 and all(len(p) == 2 for p in pairs)
    for t in rep["targets"]:
        modes = t["edited"]["per_seed"][0]["modes_completed"]
        in_s = sum(n for m, n in modes.items() if m in t["target"])
        assert t["edited"]["sr"] == pytest.approx(100.0 * in_s / t["edited"]["n"])


def test_rollouts_in_worker_processes_equal_rollouts_in_process(zoo):
    ws, _ = zoo
    from more_plugins.maniskill_tasks.task import PushPillarsTask

    policy = DiffusionPolicyBackbone().load(ZooStore(ws / "zoo").resolve("push_pillars/dp-base").path)
    task = PushPillarsTask(max_episode_steps=STEPS, render_backend="none")
    seeds = [100000, 100001, 100002]
    local = rollout_policy(task, policy, seeds, sample_seed=5, workers=0)
    parallel = rollout_policy(task, policy, seeds, sample_seed=5, workers=2)
    assert [e.meta["seed"] for e in parallel] == seeds
    for a, b in zip(local, parallel):
        assert len(a) == len(b) == STEPS
        assert np.array_equal(a.actions, b.actions)
        assert np.array_equal(a.states, b.states)
        assert np.array_equal(a.observations["state"], b.observations["state"])
    # different initial states really give different episodes
    assert not np.array_equal(local[0].states, local[1].states)


def test_a_failing_worker_is_reported():
    from more_framework.eval.env_workers import EnvGroup
    from more_plugins.maniskill_tasks.task import PushWallTask

    with pytest.raises(RuntimeError, match="environment worker: ValueError: unknown Push-Wall reset split"):
        EnvGroup(PushWallTask(render_backend="none"), [1, 2], split="nope", workers=2).reset()


@pytest.mark.parametrize("labeler", ["geometry", "learned"])
def test_push_wall_edit_from_rollouts_of_the_shipped_base(tmp_path, labeler):
    """Editing data from closed-loop rollouts of the shipped Push-Wall base (zoo/push_wall/dp-base), labeled by
    the geometry rule or by the learned labeler trained on 10 annotated demonstrations per side; both sides are
    found among the rollouts and the edit runs through the engine."""
    over = [f"output_dir={tmp_path / 'run'}", "data.count=12", "classifier.max_epochs=2", "classifier.feature_draws=1",
            "edit.steps=2", "edit.val_every=2", "edit.batch_size=16", "eval.seeds=2", "eval.latency_repeats=2",
            "eval.record_rerun=false", "publish.enabled=false", "targets=[[left]]"]
    if labeler == "learned":
        over += ["labeler.name=learned", f"labeler.options={{dataset: {ROOT / 'datasets/push_wall/demos'}}}"]
    res = run_spec(load_spec(ROOT / "specs/push_wall_rollouts.yaml", over))
    rep = json.loads(res.report_json.read_text())
    eps = rep["editing_data"]["episodes"]
    assert set(eps) == {"left", "right"} and all(n >= 2 for n in eps.values()) and sum(eps.values()) <= 12
    assert rep["labeler"] == labeler
    (t,) = rep["targets"]
    assert t["edited"]["n"] == 2
