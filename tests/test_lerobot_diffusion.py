"""The lerobot_diffusion backbone against LeRobot's own Diffusion Policy: tiny checkpoints saved by lerobot 0.4.4
(statistics in processor files) and 0.3.3 (statistics in the weights; one encoder per camera, FiLM bias only, DDIM),
with what LeRobot computed on them (tests/fixtures/lerobot/make_diffusion_checkpoint.py, README.md there)."""

import importlib.util
import json
import os
import shutil
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import pytest
import torch
from safetensors.torch import load_file, save_file

from more_framework.engine import run_spec
from more_framework.resolve import SpecError
from more_framework.spec.loader import load_spec
from more_framework.zoo.store import ZooStore
from more_plugins.lerobot_diffusion.backbone import LeRobotDiffusionBackbone
from more_plugins.lerobot_diffusion.checkpoint_io import lerobot_key
from more_plugins.lerobot_diffusion.config import LeRobotDiffusionConfig
from more_plugins.lerobot_diffusion.policy import LeRobotDiffusionPolicy

ROOT = Path(__file__).resolve().parent.parent
FIXTURES = ROOT / "tests" / "fixtures" / "lerobot"
KEYS = {"observation.state": "state", "observation.images.front": "image", "observation.images.wrist": "wrist_image"}
_spec = importlib.util.spec_from_file_location("generated_weights", FIXTURES / "generated_weights.py")
gw = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(gw)


def rebuild(name: str, out: Path) -> Path:
    """The fixture's checkpoint as LeRobot saved it: the committed files plus the generated ResNet weights."""
    d = out / name
    shutil.copytree(FIXTURES / name / "checkpoint", d)
    part = load_file(str(d / "model.without_backbone.safetensors"))
    (d / "model.without_backbone.safetensors").unlink()
    cfg = LeRobotDiffusionConfig.from_lerobot(json.loads((d / "config.json").read_text()))
    for k, v in LeRobotDiffusionPolicy(cfg).state_dict().items():
        if gw.is_backbone(lerobot_key(k)):
            part[lerobot_key(k)] = torch.from_numpy(gw.generated_weight(lerobot_key(k), tuple(v.shape)))
    save_file(part, str(d / "model.safetensors"), metadata={"format": "pt"})
    return d


def reference(name: str):
    ref = load_file(str(FIXTURES / name / "reference.safetensors"))
    obs = {"state": ref["raw.state"], "image": ref["raw.observation.images.front"],
           "wrist_image": ref["raw.observation.images.wrist"]}
    return ref, obs


NAMES = ["diffusion_v044", "diffusion_v033"]


@pytest.mark.parametrize("name", NAMES)
def test_outputs_equal_lerobots_own_code(name, tmp_path):
    policy = LeRobotDiffusionBackbone(observation_keys=KEYS).load(rebuild(name, tmp_path))
    ref, obs = reference(name)
    tol = {"atol": 1e-5, "rtol": 1e-5}
    with torch.no_grad():
        torch.testing.assert_close(policy.condition(obs), ref["global_cond"], **tol)  # images, encoder, stats
        torch.testing.assert_close(policy.model(ref["noisy"], ref["timesteps"], ref["global_cond"]), ref["eps"], **tol)
        sample = policy.sample_actions(obs, generator=torch.Generator().manual_seed(7))
        torch.testing.assert_close(policy.action_normalizer.normalize(sample), ref["sample_seed7"], **tol)
        actions = policy.predict_action_chunk(obs, generator=torch.Generator().manual_seed(7))
    torch.testing.assert_close(actions, ref["actions_seed7"], **tol)
    assert actions.shape == (3, 8, 5)
    layout = "processor files" if name == "diffusion_v044" else "weights"
    assert bool(policy.side_files) == (layout == "processor files") and bool(policy.legacy_buffers) != bool(
        policy.side_files)


@pytest.mark.parametrize("name", NAMES)
def test_saved_checkpoint_is_lerobots_layout_and_loads_back_identical(name, tmp_path):
    src = rebuild(name, tmp_path)
    backbone = LeRobotDiffusionBackbone(observation_keys=KEYS)
    policy = backbone.load(src)
    out = tmp_path / "saved"
    written = backbone.save(policy, out)
    assert set(load_file(str(out / "model.safetensors"))) == set(load_file(str(src / "model.safetensors")))
    assert json.loads((out / "config.json").read_text()) == json.loads((src / "config.json").read_text())
    for f in src.iterdir():  # processor files, as they were
        if f.name not in ("model.safetensors", "config.json"):
            assert (out / f.name).read_bytes() == f.read_bytes() and f.name in written
    again = LeRobotDiffusionBackbone().load(out)  # the observation keys were saved beside it
    assert again.config.observation_keys == KEYS
    _, obs = reference(name)
    g1, g2 = torch.Generator().manual_seed(1), torch.Generator().manual_seed(1)
    assert torch.equal(policy.predict_action_chunk(obs, generator=g1), again.predict_action_chunk(obs, generator=g2))
    assert backbone.checkpoint_dtypes(out)["model.final_conv.1.weight"] == "F32"


def test_refusals_name_what_is_wrong(tmp_path):
    src = rebuild("diffusion_v044", tmp_path)
    cfg = json.loads((src / "config.json").read_text())
    bad = tmp_path / "bad"
    shutil.copytree(src, bad)
    (bad / "config.json").write_text(json.dumps({**cfg, "prediction_type": "sample"}))
    with pytest.raises(ValueError, match="prediction_type 'sample' is not supported"):
        LeRobotDiffusionBackbone().load(bad)
    (bad / "config.json").write_text(json.dumps({**cfg, "type": "act"}))
    with pytest.raises(ValueError, match="type 'act', not LeRobot's 'diffusion'"):
        LeRobotDiffusionBackbone().load(bad)
    (bad / "config.json").write_text(json.dumps(cfg))
    w = load_file(str(bad / "model.safetensors"))
    w.pop("diffusion.unet.final_conv.1.bias")
    save_file(w, str(bad / "model.safetensors"))
    with pytest.raises(ValueError, match="missing \\['diffusion.unet.final_conv.1.bias'\\]"):
        LeRobotDiffusionBackbone().load(bad)
    shutil.copy(src / "model.safetensors", bad / "model.safetensors")
    for f in bad.glob("policy_*processor*"):
        f.unlink()
    with pytest.raises(ValueError, match="no normalisation statistics for"):
        LeRobotDiffusionBackbone().load(bad)
    shapes = {"state": (6,), "image": (64, 64, 3), "wrist_image": (48, 48, 3)}
    problems = LeRobotDiffusionBackbone(observation_keys={**KEYS, "observation.images.front": "top"}) \
        .check_against_task(src, shapes, 7)
    assert any("'observation.images.front' is read from the task's observation 'top'" in p for p in problems)
    assert any("'observation.images.wrist' is [3, 64, 64], the task's 'wrist_image' is [48, 48, 3]" in p
               for p in problems)
    assert any("actions have 5 dimensions, the task's 7" in p for p in problems)
    assert LeRobotDiffusionBackbone(observation_keys=KEYS).check_against_task(
        src, {**shapes, "wrist_image": (64, 64, 3)}, 5) == []


def test_more_edits_a_lerobot_diffusion_policy_from_a_lerobot_dataset(tmp_path):
    """The whole LeRobot path: a LeRobot checkpoint, editing data from a LeRobotDataset, the MoRE edit, and an edited
    checkpoint in LeRobot's layout whose image encoder is the base's (frozen) and whose UNet changed."""
    src = rebuild("diffusion_v044", tmp_path)
    keys = "{" + ", ".join(f"'{k}': {v}" for k, v in KEYS.items()) + "}"
    spec = load_spec(ROOT / "specs" / "knife_handover_lerobot.yaml", [
        "policy.backbone=lerobot_diffusion", f"policy.checkpoint={src}", f"policy.options={{observation_keys: {keys}}}",
        "features.name=dp_action_reconstruction", "classifier.max_epochs=2", "classifier.feature_draws=2",
        "edit.steps=4", "edit.val_every=2", "edit.batch_size=8", "eval.seeds=2", "eval.latency_repeats=2",
        "eval.record_rerun=false", "task.options.max_episode_steps=10", f"zoo={tmp_path / 'zoo'}",
        "publish.name=knife_handover/lerobot-dp-{method}-{target}", f"output_dir={tmp_path / 'run'}"])
    report = run_spec(spec).report
    assert report.backbone == "lerobot_diffusion" and report.editing_data["dataset"]["format"] == "LeRobotDataset v3.0"
    entry = ZooStore(tmp_path / "zoo").resolve("knife_handover/lerobot-dp-more-handle_first")
    assert json.loads((entry.path / "config.json").read_text())["type"] == "diffusion"
    assert (entry.path / "policy_preprocessor.json").read_bytes() == (src / "policy_preprocessor.json").read_bytes()
    base, edited = load_file(str(src / "model.safetensors")), load_file(str(entry.path / "model.safetensors"))
    assert set(base) == set(edited)
    enc = [k for k in base if k.startswith("diffusion.rgb_encoder.")]
    unet = [k for k in base if k.startswith("diffusion.unet.")]
    assert all(torch.equal(base[k], edited[k]) for k in enc)
    assert any(not torch.equal(base[k], edited[k]) for k in unet)
    assert LeRobotDiffusionBackbone().load(entry.path).config.observation_keys == KEYS
    # `more zoo export --format lerobot`: LeRobot's files only (without our manifest, provenance and key map)
    from more_framework.zoo.export import export_entry

    dest, files = export_entry(ZooStore(tmp_path / "zoo"), entry.ref, tmp_path / "exported", "lerobot")
    assert sorted(files) == sorted(p.name for p in src.iterdir())
    assert (dest / "model.safetensors").read_bytes() == (entry.path / "model.safetensors").read_bytes()


def test_a_checkpoint_that_does_not_fit_the_task_fails_before_any_work(tmp_path):
    src = rebuild("diffusion_v044", tmp_path)
    spec = load_spec(ROOT / "specs" / "knife_handover_lerobot.yaml", [
        "policy.backbone=lerobot_diffusion", f"policy.checkpoint={src}", "features.name=dp_action_reconstruction",
        f"output_dir={tmp_path / 'run'}"])
    with pytest.raises(SpecError, match="observation 'images.front', which the task does not have"):
        run_spec(spec)


@pytest.mark.parametrize("name, release, where", [
    ("diffusion_v044", "LeRobot >= 0.4", "preprocessor normaliser file (MIN_MAX)"),
    ("diffusion_v033", "LeRobot < 0.4", "normalize_inputs buffers in model.safetensors (MIN_MAX)")])
def test_more_inspect_recognises_a_lerobot_diffusion_checkpoint_without_reading_its_weights(name, release, where,
                                                                                            tmp_path, monkeypatch):
    """`more inspect DIR` finds the lerobot_diffusion backbone from the checkpoint alone (its config names LeRobot's
    `diffusion`, which is no backbone of ours), reads its layout, release, dimensions and statistics from the
    config, the header and the processor files, never the weights, and counts the UNet as what an edit trains."""
    from typer.testing import CliRunner

    import more_plugins.lerobot_diffusion.backbone as bb
    from more_framework.cli import app

    d = rebuild(name, tmp_path)
    policy = LeRobotDiffusionBackbone(observation_keys=KEYS).load(d)
    with monkeypatch.context() as m:
        m.setattr(bb, "load_file", lambda *a, **k: pytest.fail("inspect read the weights"))
        r = CliRunner().invoke(app, ["inspect", str(d), "--device", "cpu", "--dtype", "float32", "--json"])
    assert r.exit_code == 0, r.output
    s = json.loads(r.output)
    assert (s["backbone"], s["layout"], s["state_dim"], s["action_dim"]) == ("lerobot_diffusion", "lerobot", 6, 5)
    assert s["details"]["release"] == release and s["stats"]["observation.state"] == where and s["loadable"]
    assert s["trainable_parameters"] == sum(p.numel() for p in policy.editable_parameters())
    assert s["parameters"] == sum(v.numel() for v in policy.state_dict().values())
    # the spec's observation mapping, given as a backbone option, is what the summary shows
    r = CliRunner().invoke(app, ["inspect", str(d), "--device", "cpu", "-o",
                                 "observation_keys={observation.state: state, observation.images.front: image, "
                                 "observation.images.wrist: wrist_image}"])
    assert r.exit_code == 0 and "observation.images.front [3, 64, 64] -> obs 'image'" in r.output, r.output
    from more_framework.cli import backbone_options

    assert backbone_options(["overrides.discrete_state_input=false", "norm_stats=assets/a"]) == \
        {"overrides": {"discrete_state_input": False}, "norm_stats": "assets/a"}
    r = CliRunner().invoke(app, ["inspect", str(d), "-o", "observation_keys"])
    assert r.exit_code != 0 and "is not KEY=VALUE" in r.output
    # without statistics the summary says what the loader would refuse, and the command fails
    for f in d.glob("policy_*processor*"):
        f.unlink()
    if name == "diffusion_v033":
        from safetensors.torch import load_file, save_file

        w = load_file(str(d / "model.safetensors"))
        save_file({k: v for k, v in w.items() if not k.startswith(("normalize", "unnormalize"))},
                  str(d / "model.safetensors"), metadata={"format": "pt"})
    r = CliRunner().invoke(app, ["inspect", str(d), "--device", "cpu"])
    assert r.exit_code == 1 and "ERROR" in r.output and "no normalisation statistics for 'observation.state'" in r.output
