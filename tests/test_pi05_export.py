"""π0.5 written as LeRobot's and openpi's checkpoints: read back through the foreign layouts by our loader, the same
actions and prompts; the statistics each stack's formula turns into our normalisation; the keys their strict
loaders want (tied and unused heads); bfloat16 where LeRobot runs it; and refusals for what the stacks cannot build
(the shipped tiny π0.5 among them). The real LeRobot loaded a real-size export once: tests/fixtures/lerobot/pi05_export_check.json."""

import json
from pathlib import Path

import pytest
import torch
from safetensors import safe_open
from test_pi05_loading import ARCH, all_stats, obs_for, tiny_policy

from more_framework.plugin_api import read_safetensors_header
from more_framework.zoo.export import export_entry
from more_framework.zoo.store import ZooStore
from more_plugins.pi05 import checkpoint_io as io
from more_plugins.pi05 import export as ex
from more_plugins.pi05.backbone import Pi05Backbone
from more_plugins.pi05.config import Pi05Config
from more_plugins.pi05.normalizer import foreign_affine

ROOT = Path(__file__).resolve().parent.parent
FIXTURE = ROOT / "tests" / "fixtures" / "lerobot" / "pi05_export_check.json"


def edited_tiny(mode: str, **kw):
    """A tiny π0.5 with random weights and statistics of ``mode`` for state and action, binning the state as
    LeRobot and openpi do (``state_bins_clip`` false; a policy trained with the clip differs from what their stacks
    run only where the normalised state lies below -1: docs/pi05.md)."""
    kw.setdefault("state_bins_clip", False)
    p = tiny_policy(seed=3, state_normalization=mode, action_normalization=mode, **kw)
    p.state_normalizer.set_stats(all_stats(p.config.state_dim, 1))
    p.action_normalizer.set_stats(all_stats(p.config.action_dim, 2))
    return p


def load_back(d: Path, **overrides):
    arch = {k: v for k, v in ARCH.items() if k not in {"image_size", "tokenizer_max_length"}}
    return Pi05Backbone(overrides=arch | overrides).load(d)


def same_actions(a_policy, a_obs, b_policy, b_obs):
    noise = torch.randn(2, a_policy.config.chunk_size, a_policy.config.max_action_dim,
                        generator=torch.Generator().manual_seed(5))
    a = a_policy.sample_actions(a_obs, noise=noise)
    b = b_policy.sample_actions(b_obs, noise=noise)
    torch.testing.assert_close(b, a, atol=1e-5, rtol=1e-5)
    return a


@pytest.mark.parametrize("mode,max_state", [("quantiles", None), ("mean_std", 32), ("min_max", None),
                                            ("quantile10", 8)])
def test_lerobot_export_reads_back_with_the_same_actions_and_prompt(tmp_path, mode, max_state):
    ours = edited_tiny(mode, max_state_dim=max_state)
    files = ex.write_lerobot(ours, tmp_path / "x", check=False)
    assert sorted(files) == sorted(p.name for p in (tmp_path / "x").iterdir())
    cfg = json.loads((tmp_path / "x" / "config.json").read_text())
    assert cfg["type"] == "pi05" and cfg["normalization_mapping"]["STATE"] == ex.LEROBOT_MODE_NAMES[mode]
    assert cfg["max_state_dim"] == (max_state or ours.config.state_dim)
    pre = json.loads((tmp_path / "x" / "policy_preprocessor.json").read_text())
    assert [s["registry_name"] for s in pre["steps"]][2:5] == [
        "normalizer_processor", "pi05_prepare_state_tokenizer_processor_step", "tokenizer_processor"]
    theirs = load_back(tmp_path / "x")
    assert theirs.config.image_keys == ("observation.images.image",)
    obs = obs_for(ours.config)
    renamed = {"observation.images.image": obs["image"], "observation.state": obs["state"],
               "instruction": obs["instruction"]}
    assert theirs.prompts(renamed) == ours.prompts(obs)  # the state's bins and their padding
    same_actions(ours, obs, theirs, renamed)
    # LeRobot's own formula on the written statistics is our normalisation
    for what, key in (("state", "observation.state"), ("action", "action")):
        with safe_open(str(tmp_path / "x" / files[3]), framework="pt") as f:
            stats = {k.split(".")[-1]: f.get_tensor(k) for k in f.keys() if k.startswith(key + ".")}
        norm = getattr(ours, f"{what}_normalizer")
        off, scale = foreign_affine("lerobot", ex.LEROBOT_MODE_NAMES[mode], stats, norm.offset.numel())
        torch.testing.assert_close(off, norm.offset, atol=1e-6, rtol=1e-6)
        torch.testing.assert_close(scale, norm.scale, atol=1e-6, rtol=1e-6)


def test_lerobot_weights_carry_the_keys_its_strict_load_wants(tmp_path):
    ours = edited_tiny("quantiles")
    ex.write_lerobot(ours, tmp_path / "x", check=False)
    header = read_safetensors_header(tmp_path / "x" / "model.safetensors")[0]
    embed = "model.paligemma_with_expert.paligemma.model.language_model.embed_tokens.weight"
    head, expert_head = "model." + io.PALIGEMMA_LM_HEAD, "model." + ex.EXPERT_LM_HEAD
    assert {embed, head, expert_head} <= set(header) and all(k.startswith("model.") for k in header)
    assert not any("normalizer" in k for k in header)
    with safe_open(str(tmp_path / "x" / "model.safetensors"), framework="pt") as f:
        torch.testing.assert_close(f.get_tensor(head), f.get_tensor(embed))
        assert f.get_tensor(expert_head).shape == (ours.config.vocab_size, ours.config.expert_width)
        assert not f.get_tensor(expert_head).any()
    n_ours = sum(1 for k in ours.state_dict() if "normalizer" not in k)
    assert len(header) == n_ours + 2


def test_bfloat16_where_lerobot_runs_bfloat16(tmp_path):
    ours = edited_tiny("quantiles")
    ex.write_lerobot(ours, tmp_path / "x", dtype="bfloat16", check=False)
    header = read_safetensors_header(tmp_path / "x" / "model.safetensors")[0]
    kept = {k for k in header if any(s in k for s in ex.KEEP_FLOAT32)}
    assert kept and all(header[k].dtype == "F32" for k in kept)
    assert all(t.dtype == "BF16" for k, t in header.items() if k not in kept)
    assert json.loads((tmp_path / "x" / "config.json").read_text())["dtype"] == "bfloat16"
    theirs = load_back(tmp_path / "x")  # read back as float32, bfloat16-rounded
    obs = obs_for(ours.config)
    renamed = {"observation.images.image": obs["image"], "observation.state": obs["state"],
               "instruction": obs["instruction"]}
    noise = torch.randn(2, 4, 4, generator=torch.Generator().manual_seed(5))
    a, b = ours.sample_actions(obs, noise=noise), theirs.sample_actions(renamed, noise=noise)
    assert 0 < (a - b).abs().max() < 0.1 * a.abs().max()


@pytest.mark.parametrize("mode", ["quantiles", "mean_std"])
def test_openpi_export_reads_back_with_the_same_actions(tmp_path, mode):
    ours = edited_tiny(mode)
    files = ex.write_openpi(ours, tmp_path / "x", asset_id="lab/knife", check=False)
    assert "assets/lab/knife/norm_stats.json" in files
    cfg = json.loads((tmp_path / "x" / "config.json").read_text())
    assert cfg["action_dim"] == ours.config.max_action_dim and cfg["use_quantile_norm"] == (mode == "quantiles")
    stats = json.loads((tmp_path / "x" / files[2]).read_text())["norm_stats"]
    assert {"mean", "std"} <= set(stats["actions"])  # openpi's NormStats needs both, whatever the mode
    header = read_safetensors_header(tmp_path / "x" / "model.safetensors")[0]
    # one name of the tied pair (safetensors' load_model counts the second as unexpected), the head's
    assert io.PALIGEMMA_LM_HEAD in header and not any(k.endswith("embed_tokens.weight") for k in header)
    assert ex.EXPERT_LM_HEAD in header and not any(k.startswith("model.") for k in header)
    # read back: openpi's three camera slots, ours in the first, the others masked (as openpi feeds them)
    theirs = load_back(tmp_path / "x", image_size=16)  # openpi's is always 224; the tiny tower's is not
    assert theirs.config.image_keys == io.OPENPI_IMAGE_KEYS and theirs.config.max_state_dim is None
    obs = obs_for(ours.config)
    same_actions(ours, obs, theirs, {"base_0_rgb": obs["image"], "state": obs["state"],
                                     "instruction": obs["instruction"]})


def test_statistics_invert_each_stacks_formula():
    off, scale = torch.tensor([0.5, -2.0, 3.0]), torch.tensor([1.5, 0.25, 4.0])
    for source, modes in (("lerobot", ["MEAN_STD", "MIN_MAX", "QUANTILES", "QUANTILE10"]),
                          ("openpi", ["quantiles", "mean_std"])):
        for m in modes:
            ours = m.lower() if source == "lerobot" else m
            s = ex.stats_for(source, ours, off, scale)
            o2, s2 = foreign_affine(source, m, s, 3)
            torch.testing.assert_close(o2, off)
            torch.testing.assert_close(s2, scale)


def test_what_the_stacks_cannot_build_is_refused_before_anything_is_written(tmp_path, monkeypatch):
    tiny = Pi05Config.tiny()
    found = ex.blockers(tiny, "lerobot")
    assert any("vision tower" in b for b in found) and any("vocabulary" in b for b in found)
    assert any("no LeRobot Gemma variant" in b for b in found)
    # a 1024-wide PaliGemma decoder: LeRobot's config takes gemma_300m there, its model cannot run it
    narrow = Pi05Config(action_dim=7, state_dim=8, **{k: v for k, v in ex.GEMMA_VARIANTS["gemma_300m"].items()},
                        expert_depth=18)
    assert [b for b in ex.blockers(narrow, "lerobot") if "PaliGemma's Gemma" in b]
    real = Pi05Config(action_dim=7, state_dim=8, image_keys=("base_0_rgb", "left_wrist_0_rgb"),
                      state_normalization="quantiles", action_normalization="quantiles", max_state_dim=None)
    assert ex.blockers(real, "lerobot") == [] and ex.blockers(real, "openpi") == []
    assert ex.lerobot_config(real, "bfloat16")["paligemma_variant"] == "gemma_2b"
    assert ex.lerobot_config(real, "bfloat16")["action_expert_variant"] == "gemma_300m"
    assert any("relative actions" in b for b in ex.blockers(Pi05Config(action_dim=2, state_dim=3,
                                                                       relative_action_mask=(True, False)), "lerobot"))
    assert any("one normalisation" in b for b in ex.blockers(Pi05Config(action_dim=2, state_dim=3, max_state_dim=None,
                                                                        state_normalization="mean_std",
                                                                        action_normalization="quantiles"), "openpi"))
    # the shipped π0.5 is a tiny one: the command says why, and writes nothing
    with pytest.raises(ValueError, match="(?s)nothing was loaded or written.*cannot be written as a LeRobot "
                       "checkpoint.*vision tower"):
        export_entry(ZooStore(ROOT / "zoo"), "knife_handover/pi05-base@1", tmp_path / "e", "lerobot")
    assert not (tmp_path / "e").exists()
    # refused from the entry's config alone: the weights are never loaded (a real π0.5 takes a minute to load)
    from more_plugins.pi05.backbone import Pi05Backbone

    def no_load(self, directory):
        raise AssertionError("the export loaded the weights before refusing")

    monkeypatch.setattr(Pi05Backbone, "load", no_load)
    with pytest.raises(ValueError, match="(?s)dtype 'float16': choose one of float32, bfloat16.*vision tower"):
        export_entry(ZooStore(ROOT / "zoo"), "knife_handover/pi05-base@1", tmp_path / "g", "openpi",
                     {"dtype": "float16"})
    with pytest.raises(ValueError, match="asset_id '../x' must be a relative name"):
        export_entry(ZooStore(ROOT / "zoo"), "knife_handover/pi05-base@1", tmp_path / "h", "openpi",
                     {"asset_id": "../x"})
    with pytest.raises(ValueError, match="unknown export options \\['state_dims'\\]"):
        export_entry(ZooStore(ROOT / "zoo"), "knife_handover/pi05-base@1", tmp_path / "f", "openpi",
                     {"state_dims": "2"})


def test_the_real_lerobot_loaded_a_real_size_export():
    """The one-time check (tests/fixtures/lerobot/README.md says how it was made): LeRobot 0.4.4 built its π0.5
    from an export of a real-size policy, loaded every key strictly, and gave our actions."""
    rec = json.loads(FIXTURE.read_text())
    assert rec["lerobot_version"] == "0.4.4" and rec["code"]["git_dirty"] is False
    assert rec["strict_load"] == {"missing": [], "unexpected": []}
    assert rec["parameters"] > 1_000_000_000
    assert rec["prompt_equal"] and rec["state_normalized_max_diff"] < 1e-5 and rec["model_images_max_diff"] == 0
    # LeRobot in float32: our numbers, stage by stage, to float32 rounding (actions up to ~5 in size)
    f32 = rec["float32_rope"]
    assert f32["prefix_embeddings"] < 1e-4 and f32["first_velocity"] < 1e-4 and rec["max_abs_action_diff"] < 1e-4
    # its bfloat16 build rounds the rotary frequencies: a difference the network's own sensitivity does not explain
    bf = rec["as_loaded_in_bfloat16_then_cast_to_float32"]
    assert bf["first_velocity"] > 100 * bf["first_velocity_change_under_1e-6_prefix_perturbation"]
