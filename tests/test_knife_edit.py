"""The headline path at tiny scale: `more demos` -> `more train` a tiny π0.5-architecture VLA on knife handovers
(MuJoCo, rendered camera images) -> `more apply specs/knife_handover.yaml` (vla_prefix_pool features, annotation
labels, gated edit toward handle-first) -> evaluation and a published edited checkpoint with provenance. The
shipped specs are used as they are, with only sizes and paths overridden."""

import json
import os
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import pytest

pytest.importorskip("mujoco")

from more_framework.data.demos import generate_demos
from more_framework.data.episodes import save_episodes
from more_framework.engine import run_spec
from more_framework.spec.loader import load_spec
from more_framework.zoo.store import ZooStore
from more_plugins.knife_handover.task import KnifeHandoverTask

ROOT = Path(__file__).resolve().parent.parent
TINY = ("{image_keys: [image, wrist_image], image_size: 32, patch_size: 16, vision_width: 16, vision_depth: 1, "
        "vision_heads: 2, vision_mlp_dim: 32, vocab_size: 259, tokenizer_max_length: 76, max_state_dim: null, "
        "width: 32, depth: 1, mlp_dim: 64, num_heads: 2, num_kv_heads: 1, head_dim: 16, expert_width: 16, "
        "expert_depth: 1, expert_mlp_dim: 32, expert_num_heads: 2, expert_num_kv_heads: 1, expert_head_dim: 16, "
        "chunk_size: 10, n_action_steps: 5, max_action_dim: 8, num_inference_steps: 2}")
STEPS = 20  # episode step limit here: a few chunks, not a whole handover


@pytest.fixture(scope="module")
def ws(tmp_path_factory, train_tiny_base):
    ws = tmp_path_factory.mktemp("knife")
    task = KnifeHandoverTask()
    eps, _ = generate_demos(task, {"handle_first": 3, "blade_first": 3}, seed=0)
    save_episodes(eps, ws / "demos", task="knife_handover", modes=list(task.modes), info={})
    report = train_tiny_base(
        "knife_handover_pi05_base", ws, f"dataset={ws / 'demos'}", f"backbone.config={TINY}", "training.steps=6",
        "training.batch_size=4", "training.warmup_steps=2", "training.checkpoint_every=6", "eval.seeds=2",
        f"task.options.max_episode_steps={STEPS}")
    return ws, report


def test_more_train_publishes_a_tiny_vla_base(ws):
    ws, rep = ws
    entry = ZooStore(ws / "zoo").resolve("knife_handover/pi05-base")
    prov = entry.provenance
    assert rep["zoo_entry"] == "knife_handover/pi05-base@1"
    assert prov["data"]["episodes"] == {"handle_first": 3, "blade_first": 3}
    assert set(prov["metrics"]["targets"]) == {"handle_first", "blade_first"}
    cfg = json.loads((entry.path / "config.json").read_text())
    assert cfg["width"] == 32 and cfg["image_keys"] == ["image", "wrist_image"]


def test_knife_handover_spec_edits_the_vla_end_to_end(ws):
    ws, _ = ws
    spec = load_spec(ROOT / "specs/knife_handover.yaml", [
        f"zoo={ws / 'zoo'}", f"data.dataset={ws / 'demos'}", "classifier.max_epochs=2", "edit.steps=4", "edit.val_every=2", "edit.batch_size=4",
        "eval.seeds=2", "eval.latency_repeats=2", "eval.record_rerun=false",
        f"task.options.max_episode_steps={STEPS}", f"output_dir={ws / 'apply'}"])
    res = run_spec(spec)
    rep = json.loads(res.report_json.read_text())
    # the editing data, labeled by their annotation
    assert rep["editing_data"]["episodes"] == {"handle_first": 3, "blade_first": 3}
    (t,) = rep["targets"]
    assert t["target"] == ["handle_first"] and t["edited"]["n"] == 2 and t["base"]["n"] == 2
    assert [h["step"] for h in t["edited"]["per_seed"][0]["edit"]["history"]] == [0, 2, 4]
    # zero added inference cost: the same FLOPs per chunk
    assert rep["latency"]["flops"]["edited"] == rep["latency"]["flops"]["base"] > 0
    assert "FLOPs of one action chunk" in res.report_md.read_text()
    # the edited VLA is in the zoo, child of the base, and loads as a π0.5 policy whose vision tower is unchanged
    store = ZooStore(ws / "zoo")
    edited = store.resolve("knife_handover/pi05-more-handle_first")
    assert edited.provenance["parent"]["ref"] == "knife_handover/pi05-base@1"
    from more_plugins.pi05.backbone import Pi05Backbone

    base = Pi05Backbone().load(store.resolve("knife_handover/pi05-base").path)
    new = Pi05Backbone().load(edited.path)
    b, n = base.state_dict(), new.state_dict()
    vision = [k for k in b if "vision" in k or "siglip" in k]
    assert vision and all((b[k] == n[k]).all() for k in vision)
    assert any(not (b[k] == n[k]).all() for k in b if k not in vision)


def test_compare_runs_cpl_and_dynaguide_on_the_vla(ws):
    """The baselines on the π0.5 backbone: CPL's flow-matching surrogate and DynaGuide's guided Euler sampler."""
    from more_framework.compare import compare_methods

    ws, _ = ws
    spec = load_spec(ROOT / "specs/knife_handover.yaml", [
        f"zoo={ws / 'zoo'}", f"data.dataset={ws / 'demos'}", "edit.steps=2", "edit.val_every=2",
        "edit.batch_size=4", "eval.seeds=2", "eval.latency_repeats=2", "eval.record_rerun=false",
        f"task.options.max_episode_steps={STEPS}", f"output_dir={ws / 'compare'}"])
    rep = compare_methods(spec, ["cpl", "dynaguide"], method_options={
        "cpl": {"val_every": 2, "pairs": 2}, "dynaguide": {"train_steps": 20, "iterations": 2}})
    rows = {r["method"]: r for r in rep["rows"]}
    assert rows["cpl"]["kind"] == "edited" and rows["dynaguide"]["kind"] == "steered"
    for name in ("cpl", "dynaguide"):
        assert rows[name]["per_target"]["handle_first"]["n"] == 2
    # its latency was measured (a timing is not asserted on a shared machine: benchmarks/ measure it)
    assert rows["dynaguide"]["latency_ratio"] > 0
