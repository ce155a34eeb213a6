"""`more zoo export REF DIR --format lerobot`: our Diffusion Policy written as LeRobot's `diffusion` checkpoint, read
back by the lerobot_diffusion backbone (whose outputs equal LeRobot's own, tests/test_lerobot_diffusion.py) with
the same actions. A one-time check with LeRobot 0.4.4 itself is in tests/fixtures/lerobot/export_check_push_t.json."""

import json
from pathlib import Path

import pytest
import torch
from typer.testing import CliRunner

from more_framework.cli import app
from more_framework.zoo.export import export_entry
from more_framework.zoo.store import ZooError, ZooStore
from more_plugins.diffusion_policy.backbone import DiffusionPolicyBackbone
from more_plugins.lerobot_diffusion.backbone import LeRobotDiffusionBackbone

ROOT = Path(__file__).resolve().parent.parent
ZOO = ZooStore(ROOT / "zoo")
PUSH_T = "push_t/dp-base@2"
SPLIT = {"observation.state": "agent", "observation.environment_state": "block"}


def push_t_obs(n: int = 6) -> torch.Tensor:
    """Observation windows inside the base's normalisation range (agent and block in the workspace)."""
    x = torch.rand(n, 2, 5, generator=torch.Generator().manual_seed(11))
    return torch.cat([x[..., :4] * 300 + 100, x[..., 4:] * 6.0], dim=-1)


def test_our_diffusion_policy_exports_as_a_lerobot_checkpoint_with_the_same_actions(tmp_path):
    dest, files = export_entry(ZOO, PUSH_T, tmp_path / "out", "lerobot", {"state_dims": "2"})
    assert sorted(files) == sorted(p.name for p in dest.iterdir())
    assert "MANIFEST.json" not in files and "policy_preprocessor.json" in files
    cfg = json.loads((dest / "config.json").read_text())
    assert cfg["type"] == "diffusion" and cfg["input_features"]["observation.state"]["shape"] == [2]
    assert cfg["input_features"]["observation.environment_state"]["shape"] == [3]
    assert cfg["noise_scheduler_type"] == "DDIM" and cfg["num_inference_steps"] == 10
    ours = DiffusionPolicyBackbone().load(ZOO.resolve(PUSH_T).path)
    theirs = LeRobotDiffusionBackbone(observation_keys=SPLIT).load(dest)
    x = push_t_obs()
    split = {"agent": x[..., :2], "block": x[..., 2:]}
    torch.testing.assert_close(theirs.condition(split), ours.condition({"state": x}), atol=1e-5, rtol=1e-5)
    a = ours.predict_action_chunk({"state": x}, generator=torch.Generator().manual_seed(7))
    b = theirs.predict_action_chunk(split, generator=torch.Generator().manual_seed(7))
    torch.testing.assert_close(b, a, atol=1e-3, rtol=1e-5)  # pixels, values up to ~500
    # the training loss is the same function of the same weights too
    batch = {"obs": {"state": x}, "action": a.repeat(1, 2, 1)}
    bt = {"obs": split, "action": batch["action"]}
    g1, g2 = torch.Generator().manual_seed(1), torch.Generator().manual_seed(1)
    torch.testing.assert_close(theirs.bc_loss(bt, generator=g1), ours.bc_loss(batch, generator=g2), atol=1e-5,
                               rtol=1e-4)


def test_export_refusals_say_what_to_give(tmp_path, monkeypatch):
    with pytest.raises(ValueError, match="give state_dims"):
        export_entry(ZOO, PUSH_T, tmp_path / "a", "lerobot")
    with pytest.raises(ValueError, match="state_dims must split the 5 observation entries"):
        export_entry(ZOO, PUSH_T, tmp_path / "b", "lerobot", {"state_dims": "5"})
    with pytest.raises(ValueError, match="unknown export options \\['crop'\\]"):
        export_entry(ZOO, PUSH_T, tmp_path / "c", "lerobot", {"state_dims": "2", "crop": "1"})
    with pytest.raises(ZooError, match="'diffusion_policy' checkpoint, which exports the formats lerobot, not 'openpi'"):
        export_entry(ZOO, PUSH_T, tmp_path / "d", "openpi")
    with pytest.raises(ZooError, match="'pi05' checkpoint, which exports the formats lerobot, openpi, not 'onnx'"):
        export_entry(ZOO, "knife_handover/pi05-base@1", tmp_path / "e", "onnx")
    full = tmp_path / "full"
    full.mkdir()
    (full / "keep.txt").write_text("mine")
    with pytest.raises(ZooError, match="exists and is not empty"):
        export_entry(ZOO, PUSH_T, full, "lerobot", {"state_dims": "2"})
    assert (full / "keep.txt").read_text() == "mine" and not any(p.name.startswith(".") for p in tmp_path.iterdir())
    assert not (tmp_path / "a").exists()  # a refused export leaves nothing behind
    # those refusals come from the entry's config.json, before its weights are loaded
    def no_load(self, directory):
        raise AssertionError("the export loaded the weights before refusing")

    monkeypatch.setattr(DiffusionPolicyBackbone, "load", no_load)
    with pytest.raises(ValueError, match="(?s)nothing was loaded or written.*state_dims must split"):
        export_entry(ZOO, PUSH_T, tmp_path / "g", "lerobot", {"state_dims": "x"})


def test_more_zoo_export_command(tmp_path):
    r = CliRunner().invoke(app, ["zoo", "export", f"zoo:{PUSH_T}", str(tmp_path / "x"), "--format", "lerobot",
                                 "-o", "state_dims=2", "--zoo", str(ROOT / "zoo")])
    assert r.exit_code == 0, r.output
    assert "exported" in r.output and (tmp_path / "x" / "model.safetensors").is_file()
    r = CliRunner().invoke(app, ["zoo", "export", f"zoo:{PUSH_T}", str(tmp_path / "y"), "--format", "lerobot",
                                 "--zoo", str(ROOT / "zoo")])
    assert r.exit_code != 0 and "give state_dims" in r.output
