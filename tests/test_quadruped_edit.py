"""The quadruped task end to end at CI scale, on the real simulator with the shipped gait: scripted demonstrations ->
an image Diffusion Policy trained by `more train` -> a MoRE edit per target -> closed-loop evaluation -> zoo."""

from __future__ import annotations

import json
import os
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import pytest
import torch

from more_framework.data.demos import generate_demos
from more_framework.data.episodes import save_episodes
from more_framework.engine import run_spec
from more_framework.eval.latency import count_flops
from more_framework.spec.loader import load_spec, load_yaml_model
from more_framework.spec.train_schema import TrainSpec
from more_framework.training.run import run_training
from more_framework.zoo.store import ZooStore
from more_plugins.diffusion_policy.backbone import DiffusionPolicyBackbone
from more_plugins.quadruped.task import QuadrupedTask

ROOT = Path(__file__).resolve().parent.parent
# a small image Diffusion Policy (the encoder is the full ResNet-18: what the task's base uses)
TINY = {"down_dims": [16, 32], "diffusion_step_embed_dim": 16, "n_groups": 4, "spatial_softmax_num_keypoints": 8}
OPTIONS = {"image_size": [32, 64], "max_episode_steps": 100}

TRAIN_SPEC = f"""
name: quadruped_tiny_base
description: tiny image Diffusion Policy on a few quadruped navigations (tests)
task: {{name: quadruped, options: {json.dumps(OPTIONS)}}}
backbone: {{name: diffusion_policy, config: {json.dumps(TINY)}}}
labeler: {{name: annotation}}
training: {{steps: 12, batch_size: 8, lr: 3.0e-4, warmup_steps: 2, checkpoint_every: 6}}
seed: 0
eval: {{seeds: 1}}
publish: {{name: quadruped/dp-base}}
"""

EDIT_SPEC = f"""
name: quadruped_tiny_edit
description: tiny MoRE edit of a quadruped image Diffusion Policy (tests)
modes: [left, right]
task: {{name: quadruped, options: {json.dumps({**OPTIONS, "max_episode_steps": 12})}}}
policy: {{backbone: diffusion_policy, checkpoint: "zoo:quadruped/dp-base@1"}}
features: {{name: dp_action_reconstruction}}
labeler: {{name: geometry}}
data: {{source: demos}}
targets: [[left], [right]]
classifier: {{max_epochs: 2, feature_draws: 1, batch_size: 16}}
edit: {{gamma: 0.005, tau: 0.5, steps: 4, val_every: 2, batch_size: 8}}
eval: {{seeds: 2, latency_repeats: 2, record_rerun: false}}
publish: {{name: "quadruped/dp-{{method}}-{{target}}"}}
"""


@pytest.fixture(scope="module")
def workspace(tmp_path_factory):
    ws = tmp_path_factory.mktemp("quadruped")
    task = QuadrupedTask(**OPTIONS)
    eps, stats = generate_demos(task, {"left": 2, "right": 2}, seed=0)
    save_episodes(eps, ws / "demos", task="quadruped", modes=list(task.modes))
    (ws / "train.yaml").write_text(TRAIN_SPEC)
    spec = load_yaml_model(ws / "train.yaml", TrainSpec, [
        f"zoo={ws / 'zoo'}", f"dataset={ws / 'demos'}", f"state_dir={ws / 'train' / 'state'}",
        f"output_dir={ws / 'train' / 'out'}", "eval.seeds=1"])
    report = run_training(spec)
    return ws, eps, report


def test_demonstrations_are_image_episodes_of_both_modes(workspace):
    _, eps, _ = workspace
    task = QuadrupedTask(**OPTIONS)
    assert sorted(e.annotation for e in eps) == ["left", "left", "right", "right"]
    for e in eps:
        assert e.success and task.geometry_mode(e) == e.annotation
        assert e.observations["image"].shape[1:] == (32, 64, 3) and e.observations["image"].dtype.name == "uint8"
        assert e.observations["state"].shape[1:] == (5,) and e.actions.shape[1:] == (3,)


def test_more_train_publishes_an_image_base(workspace):
    ws, _, report = workspace
    assert report["zoo_entry"] == "quadruped/dp-base@1"
    prov = ZooStore(ws / "zoo").resolve("quadruped/dp-base").provenance
    assert prov["kind"] == "base" and prov["task"] == "quadruped"
    assert prov["spec"]["backbone"]["config"]["spatial_softmax_num_keypoints"] == 8
    policy = DiffusionPolicyBackbone().load(ZooStore(ws / "zoo").resolve("quadruped/dp-base").path)
    assert policy.config.image_keys == ("image",) and policy.config.image_shape == (3, 32, 64)


def test_tiny_edit_end_to_end(workspace):
    ws, _, _ = workspace
    (ws / "edit.yaml").write_text(EDIT_SPEC)
    spec = load_spec(ws / "edit.yaml", [f"zoo={ws / 'zoo'}", f"data.dataset={ws / 'demos'}",
                                         f"output_dir={ws / 'run'}"])
    res = run_spec(spec)
    rep = json.loads(res.report_json.read_text())
    assert [t["label"] for t in rep["targets"]] == ["left", "right"]
    for t in rep["targets"]:
        for side in ("base", "edited"):
            assert t[side]["n"] == 2 and 0.0 <= t[side]["sr"] <= t[side]["tcr"] <= 100.0
        assert [h["step"] for h in t["edited"]["per_seed"][0]["edit"]["history"]] == [0, 2, 4]
    zoo = ZooStore(ws / "zoo")
    base = DiffusionPolicyBackbone().load(zoo.resolve("quadruped/dp-base").path)
    for target in ("left", "right"):
        entry = zoo.resolve(f"quadruped/dp-more-{target}")
        assert entry.provenance["parent"]["ref"] == "quadruped/dp-base@1"
        edited = DiffusionPolicyBackbone().load(entry.path)
        # the UNet moved; the image encoder is frozen during the edit, as in the paper
        assert any(not torch.equal(a, b) for a, b in zip(edited.model.parameters(), base.model.parameters()))
        for a, b in zip(edited.image_encoder.parameters(), base.image_encoder.parameters()):
            assert torch.equal(a, b)
        obs = {"image": torch.zeros(1, base.n_obs_steps, 32, 64, 3, dtype=torch.uint8),
               "state": torch.zeros(1, base.n_obs_steps, 5)}
        assert count_flops(edited, obs) == count_flops(base, obs) > 0
