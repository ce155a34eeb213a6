"""Loading released π0.5 checkpoints as they were trained: statistics wherever openpi / LeRobot put them, real
state / action sizes, the state-in-prompt flag and padding, every normalisation mode (exact formulas), relative
actions, a tokenizer when the vocabulary needs one, visible notices; and describing a checkpoint without
allocating its weights. Weights are tiny real-valued ones, or header-only files with the real π0.5 shapes."""

import json
import math
import struct

import numpy as np
import pytest
import torch
from safetensors.torch import save_file

from more_framework.data.text import encode_instruction
from more_framework.inspect import CheckpointSummary, inspect_checkpoint, read_safetensors_header
from more_framework.plugin_api.manager import Registry
from more_plugins.pi05 import checkpoint_io as io
from more_plugins.pi05 import plugin as pi05_plugin
from more_plugins.pi05.backbone import Pi05Backbone
from more_plugins.pi05.config import Pi05Config
from more_plugins.pi05.loading import plan_load
from more_plugins.pi05.normalizer import AffineNormalizer
from more_plugins.pi05.policy import Pi05Policy
from more_plugins.pi05.stats import StatsError
from more_plugins.pi05.tokenizer import ByteTokenizer, TokenizerRequiredError, make_tokenizer

# the tiny architecture as overrides (foreign configs name the real Gemma variants)
ARCH_KEYS = {"patch_size", "image_size", "vocab_size", "width", "depth", "mlp_dim", "num_heads", "num_kv_heads",
             "head_dim", "tokenizer_max_length", "tokenizer_path"}
ARCH = {k: v for k, v in Pi05Config.tiny().to_dict().items() if k.startswith(("vision_", "expert_")) or k in ARCH_KEYS}
OPENPI_PREFIXES = [("model.vision.", "paligemma_with_expert.paligemma.model.vision_tower.vision_model."),
                   ("model.projector.", "paligemma_with_expert.paligemma.model.multi_modal_projector.linear."),
                   ("model.llm.", "paligemma_with_expert.paligemma.model.language_model."),
                   ("model.expert.", "paligemma_with_expert.gemma_expert.model."), ("model.", "")]
REAL_TOTAL, REAL_VISION = 3_353_433_872, 412_442_352  # π0.5 parameters without LM heads; its vision tower


# ------------------------------------------------------------------------------------------------ helpers
def foreign_names(state: dict, lerobot: bool) -> dict:
    """Our keys -> openpi's names (LeRobot: under a leading ``model.``), normaliser buffers left out."""
    out = {}
    for k, v in state.items():
        if "normalizer." in k:
            continue
        for ours, theirs in OPENPI_PREFIXES:
            if k.startswith(ours):
                k = theirs + k[len(ours):]
                break
        out[("model." if lerobot else "") + k] = v
    return out


def tiny_policy(seed=0, **kw) -> Pi05Policy:
    """A tiny π0.5 with random (non-zero) weights everywhere, including the adaRMS gates."""
    policy = Pi05Policy(Pi05Config.tiny(**kw))
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for p in policy.parameters():
            p.copy_(torch.randn(p.shape, generator=g) * 0.2)
    return policy.eval()


def write_weights(d, policy: Pi05Policy, lerobot: bool):
    d.mkdir(parents=True, exist_ok=True)
    state = {k: v.clone().contiguous() for k, v in foreign_names(policy.state_dict(), lerobot).items()}
    save_file(state, str(d / "model.safetensors"))


def obs_for(cfg: Pi05Config, b=2, seed=0, text="put the bowl on the plate"):
    g = torch.Generator().manual_seed(seed)
    obs = {k: torch.randint(0, 256, (b, 1, 16, 16, 3), generator=g).to(torch.uint8) for k in cfg.image_keys[:1]}
    obs[cfg.state_key] = torch.rand(b, 1, cfg.state_dim, generator=g) * 2 - 1
    obs["instruction"] = torch.as_tensor(np.stack([encode_instruction(text)] * b))[:, None]
    return obs


def lerobot_config(state_dim=3, action_dim=2, **extra) -> dict:
    cfg = {"type": "pi05", "paligemma_variant": "gemma_2b", "action_expert_variant": "gemma_300m",
           "chunk_size": 4, "n_action_steps": 4, "max_state_dim": 32, "max_action_dim": 4,
           "image_resolution": [16, 16], "tokenizer_max_length": 64,
           "input_features": {"observation.images.base_0_rgb": {"type": "VISUAL", "shape": [3, 16, 16]},
                              "observation.state": {"type": "STATE", "shape": [state_dim]}},
           "output_features": {"action": {"type": "ACTION", "shape": [action_dim]}}}
    cfg.update(extra)
    return cfg


def all_stats(dim: int, seed: int) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    lo = torch.randn(dim, generator=g)
    span = torch.rand(dim, generator=g) + 0.5
    return {"mean": lo + span / 2, "std": span / 3, "min": lo - 0.5, "max": lo + span + 0.5,
            "q01": lo, "q10": lo + span / 10, "q90": lo + span * 0.9, "q99": lo + span}


def write_lerobot_stats(d, state: dict, action: dict, step: int = 3):
    flat = {f"observation.state.{k}": v for k, v in state.items()} | {f"action.{k}": v for k, v in action.items()}
    save_file(flat, str(d / f"policy_preprocessor_step_{step}_normalizer_processor.safetensors"))


def write_openpi_stats(path, state: dict, actions: dict):
    path.parent.mkdir(parents=True, exist_ok=True)
    as_lists = {f: {k: v.tolist() for k, v in s.items() if k in ("mean", "std", "q01", "q99")}
                for f, s in (("state", state), ("actions", actions))}
    path.write_text(json.dumps({"norm_stats": as_lists}))


@pytest.fixture(scope="module")
def lerobot_weights():
    """One tiny policy (state 3, action 2, padded action 4): its weights serve every LeRobot config below."""
    return tiny_policy(seed=1, image_keys=("observation.images.base_0_rgb",), state_key="observation.state")


@pytest.fixture
def lerobot_dir(tmp_path, lerobot_weights):
    d = tmp_path / "lerobot_pi05"
    write_weights(d, lerobot_weights, lerobot=True)
    return d


def load_lerobot(d, cfg: dict, **backbone_kw):
    (d / "config.json").write_text(json.dumps(cfg))
    arch = {k: v for k, v in ARCH.items() if k not in {"image_size", "tokenizer_max_length"}}
    return Pi05Backbone(overrides=arch | backbone_kw.pop("overrides", {}), **backbone_kw).load(d)


# ------------------------------------------------------------------------------------------------ openpi
@pytest.fixture(scope="module")
def libero_weights():
    """A tiny policy padded like openpi's π0.5 (32 action dims in the weights), state 8 / action 7 like LIBERO."""
    return tiny_policy(seed=2, image_keys=io.OPENPI_IMAGE_KEYS, max_action_dim=32, action_dim=7, state_dim=8)


def openpi_dir(tmp_path, weights, config: dict):
    d = tmp_path / "pi05_libero_pytorch"
    write_weights(d, weights, lerobot=False)
    (d / "config.json").write_text(json.dumps(config))
    return d


LIBERO_CONFIG = {"action_dim": 32, "action_horizon": 4, "paligemma_variant": "gemma_2b",
                 "action_expert_variant": "gemma_300m", "precision": "float32"}


def test_openpi_libero_stats_two_levels_below_assets_and_dims_from_stats(tmp_path, libero_weights, capsys):
    d = openpi_dir(tmp_path, libero_weights, LIBERO_CONFIG)
    s, a = all_stats(8, 0), all_stats(7, 1)
    write_openpi_stats(d / "assets" / "physical-intelligence" / "libero" / "norm_stats.json", s, a)
    policy = Pi05Backbone(overrides=ARCH | {"image_size": 16}).load(d)
    c = policy.config
    # real sizes from the statistics; the padded size as the weights say
    assert (c.state_dim, c.action_dim, c.max_action_dim, c.max_state_dim) == (8, 7, 32, None)
    assert (c.state_normalization, c.action_normalization) == ("quantiles", "quantiles")
    # openpi's quantile normalisation, exactly: (x - q01) / (q99 - q01 + 1e-6) * 2 - 1
    x = torch.randn(5, 7)
    ref = (x - a["q01"]) / (a["q99"] - a["q01"] + 1e-6) * 2.0 - 1.0
    torch.testing.assert_close(policy.action_normalizer.normalize(x), ref)
    torch.testing.assert_close(policy.action_normalizer.unnormalize(ref), x, atol=1e-5, rtol=1e-5)
    err = capsys.readouterr().err
    # not in openpi's config.json: taken from pi05_libero's training config (its statistics are libero's), said
    assert c.discrete_state_input is False and "discrete_state_input: false, as openpi's pi05_libero" in err
    assert c.state_bins_clip is False  # openpi's digitize as it is
    assert "action_dim" in err and "padded" in err
    chunk = policy.predict_action_chunk(obs_for(c), torch.Generator().manual_seed(0))
    assert chunk.shape == (2, 4, 7)


def test_several_openpi_stats_are_refused_unless_named(tmp_path, libero_weights):
    d = openpi_dir(tmp_path, libero_weights, LIBERO_CONFIG)
    s, a = all_stats(8, 0), all_stats(7, 1)
    write_openpi_stats(d / "assets" / "physical-intelligence" / "libero" / "norm_stats.json", s, a)
    write_openpi_stats(d / "assets" / "trossen" / "norm_stats.json", all_stats(8, 5), all_stats(7, 6))
    with pytest.raises(StatsError) as e:
        Pi05Backbone(overrides=ARCH | {"image_size": 16}).load(d)
    msg = str(e.value)
    assert "physical-intelligence/libero/norm_stats.json" in msg and "trossen/norm_stats.json" in msg
    assert "norm_stats" in msg  # the option that resolves it
    policy = Pi05Backbone(overrides=ARCH | {"image_size": 16}, norm_stats="physical-intelligence/libero").load(d)
    torch.testing.assert_close(policy.action_normalizer.scale, (a["q99"] - a["q01"] + 1e-6) / 2)


def test_openpi_config_dims_that_contradict_the_stats_are_refused():
    notices = []
    cfg = io.config_from_openpi(LIBERO_CONFIG, ARCH | {"image_size": 16}, stats_dims=(8, 7), notices=notices)
    assert (cfg.state_dim, cfg.action_dim) == (8, 7) and any("padded" in n for n in notices)
    with pytest.raises(io.CheckpointError, match="overrides"):
        io.config_from_openpi(LIBERO_CONFIG | {"action_dim": 10}, ARCH | {"image_size": 16, "max_action_dim": 32},
                              stats_dims=(8, 7))
    # an explicit size wins (the statistics must cover it)
    cfg = io.config_from_openpi(LIBERO_CONFIG, ARCH | {"image_size": 16, "action_dim": 6}, stats_dims=(8, 7))
    assert cfg.action_dim == 6


def test_discrete_state_input_false_keeps_the_state_out_of_the_prompt(tmp_path, libero_weights, capsys):
    d = openpi_dir(tmp_path, libero_weights, LIBERO_CONFIG | {"discrete_state_input": False})
    write_openpi_stats(d / "assets" / "physical-intelligence" / "libero" / "norm_stats.json", all_stats(8, 0),
                       all_stats(7, 1))
    policy = Pi05Backbone(overrides=ARCH | {"image_size": 16}).load(d)
    assert policy.config.discrete_state_input is False
    assert "does not record discrete_state_input" not in capsys.readouterr().err  # read from the config
    obs = obs_for(policy.config, text="pick_up the bowl")
    ids, mask = policy.prompt_tokens(obs)
    tok = ByteTokenizer()
    # openpi's state-free format: BOS + cleaned instruction, then "\n" tokenised on its own
    expected = [tok.bos_id] + [3 + b for b in b"pick up the bowl"] + [3 + ord("\n")]
    assert ids[0, : len(expected)].tolist() == expected and int(mask[0].sum()) == len(expected)
    assert policy.prompts(obs)[0] == "pick up the bowl\n"
    other = dict(obs, state=obs["state"] * -3.0)  # the state is read by nothing
    a1 = policy.predict_action_chunk(obs, torch.Generator().manual_seed(3))
    a2 = policy.predict_action_chunk(other, torch.Generator().manual_seed(3))
    torch.testing.assert_close(a1, a2)
    # nor is it needed: a task without a state observation runs the same
    stateless = {k: v for k, v in obs.items() if k != policy.config.state_key}
    assert policy.prompts(stateless) == policy.prompts(obs)
    torch.testing.assert_close(policy.predict_action_chunk(stateless, torch.Generator().manual_seed(3)), a1)


def test_openpi_mean_std_flag_and_unsupported_modes(tmp_path, libero_weights, capsys):
    d = openpi_dir(tmp_path, libero_weights, LIBERO_CONFIG | {"use_quantile_norm": False})
    s, a = all_stats(8, 0), all_stats(7, 1)
    write_openpi_stats(d / "norm_stats.json", s, a)  # a top-level file is found too
    plan = plan_load(d, overrides=ARCH | {"image_size": 16})
    # statistics of no known release: π0.5's default, said out loud
    assert plan.config.discrete_state_input is True
    assert any("assuming True" in n for n in plan.notices)
    policy = Pi05Backbone(overrides=ARCH | {"image_size": 16}).load(d)
    assert policy.config.action_normalization == "mean_std"
    x = torch.randn(4, 8)
    torch.testing.assert_close(policy.state_normalizer.normalize(x), (x - s["mean"]) / (s["std"] + 1e-6))
    with pytest.raises(io.CheckpointError, match="'min_max'"):
        Pi05Backbone(overrides=ARCH | {"image_size": 16, "action_normalization": "min_max"}).load(d)


# ------------------------------------------------------------------------------------------------ LeRobot
def lerobot_reference(mode: str, x: torch.Tensor, s: dict, eps: float = 1e-8) -> torch.Tensor:
    """LeRobot's NormalizerProcessorStep, written out."""
    if mode == "IDENTITY":
        return x
    if mode == "MEAN_STD":
        return (x - s["mean"]) / (s["std"] + eps)
    lo, hi = {"MIN_MAX": ("min", "max"), "QUANTILES": ("q01", "q99"), "QUANTILE10": ("q10", "q90")}[mode]
    den = s[hi] - s[lo]
    den = torch.where(den == 0, torch.tensor(eps), den)
    return 2 * (x - s[lo]) / den - 1


@pytest.mark.parametrize("mode", ["MEAN_STD", "MIN_MAX", "QUANTILES", "QUANTILE10", "IDENTITY"])
def test_every_lerobot_normalisation_mode_is_exact(lerobot_dir, mode):
    s, a = all_stats(3, 0), all_stats(2, 1)
    s["min"][2] = s["max"][2] = 0.5  # a constant dimension: LeRobot divides by eps there
    write_lerobot_stats(lerobot_dir, s, a)
    policy = load_lerobot(lerobot_dir, lerobot_config(normalization_mapping={"STATE": mode, "ACTION": mode}))
    ours = {"MEAN_STD": "mean_std", "MIN_MAX": "min_max", "QUANTILES": "quantiles", "QUANTILE10": "quantile10",
            "IDENTITY": "identity"}[mode]
    assert (policy.config.state_normalization, policy.config.action_normalization) == (ours, ours)
    xs, xa = torch.randn(6, 3), torch.randn(6, 2)
    torch.testing.assert_close(policy.state_normalizer.normalize(xs), lerobot_reference(mode, xs, s))
    ya = lerobot_reference(mode, xa, a)
    torch.testing.assert_close(policy.action_normalizer.normalize(xa), ya)
    torch.testing.assert_close(policy.action_normalizer.unnormalize(ya), xa, atol=1e-5, rtol=1e-5)


def test_quantile10_uses_q10_q90_and_fits(lerobot_dir):
    s, a = all_stats(3, 0), all_stats(2, 1)
    write_lerobot_stats(lerobot_dir, s, a)
    policy = load_lerobot(lerobot_dir, lerobot_config(normalization_mapping={"STATE": "QUANTILE10",
                                                                             "ACTION": "QUANTILE10"}))
    torch.testing.assert_close(policy.action_normalizer.normalize(a["q10"]), -torch.ones(2))
    torch.testing.assert_close(policy.action_normalizer.normalize(a["q90"]), torch.ones(2))
    assert not torch.allclose(policy.action_normalizer.normalize(a["q01"]), -torch.ones(2))
    data = torch.randn(1000, 2)
    norm = AffineNormalizer(2, "quantile10").fit(data)  # training from scratch in this mode
    q = torch.quantile(data, torch.tensor([0.1, 0.9]), dim=0)
    torch.testing.assert_close(norm.normalize(q), torch.tensor([[-1.0, -1.0], [1.0, 1.0]]), atol=1e-5, rtol=1e-5)


def test_lerobot_pipeline_json_names_the_stats_file_mode_and_eps(lerobot_dir):
    s, a = all_stats(3, 0), all_stats(2, 1)
    write_lerobot_stats(lerobot_dir, s, a, step=5)
    write_lerobot_stats(lerobot_dir, all_stats(3, 7), all_stats(2, 8), step=9)  # a stray second file
    steps = [{"registry_name": "normalizer_processor", "state_file":
              "policy_preprocessor_step_5_normalizer_processor.safetensors",
              "config": {"eps": 1e-3, "norm_map": {"VISUAL": "IDENTITY", "STATE": "MEAN_STD", "ACTION": "MEAN_STD"}}}]
    (lerobot_dir / "policy_preprocessor.json").write_text(json.dumps({"name": "policy_preprocessor", "steps": steps}))
    policy = load_lerobot(lerobot_dir, lerobot_config())  # config.json's mapping (default quantiles) is overruled
    x = torch.randn(3, 2)
    torch.testing.assert_close(policy.action_normalizer.normalize(x), (x - a["mean"]) / (a["std"] + 1e-3))


def test_lerobot_unknown_mode_and_several_stats_files_are_refused(lerobot_dir):
    write_lerobot_stats(lerobot_dir, all_stats(3, 0), all_stats(2, 1))
    with pytest.raises(io.CheckpointError, match="QUANTILE05"):
        load_lerobot(lerobot_dir, lerobot_config(normalization_mapping={"STATE": "QUANTILE05", "ACTION": "MEAN_STD"}))
    (lerobot_dir / "assets" / "other").mkdir(parents=True)
    save_file({"action.mean": torch.zeros(2)},
              str(lerobot_dir / "assets" / "other" / "policy_preprocessor_step_1_normalizer_processor.safetensors"))
    with pytest.raises(StatsError, match="norm_stats"):
        load_lerobot(lerobot_dir, lerobot_config())


def test_lerobot_dims_from_stats_when_the_config_gives_padded_ones():
    notices = []
    cfg = io.config_from_lerobot(lerobot_config(state_dim=32), ARCH | {"image_size": 16}, stats_dims=(3, 2),
                                 notices=notices)
    assert (cfg.state_dim, cfg.action_dim) == (3, 2) and any("state_dim" in n and "padded" in n for n in notices)


def test_lerobot_prompt_padding_follows_the_release(lerobot_dir, capsys):
    write_lerobot_stats(lerobot_dir, all_stats(3, 0), all_stats(2, 1))
    old = load_lerobot(lerobot_dir, lerobot_config(max_state_dim=6))
    assert old.config.max_state_dim == 6 and "max_state_dim" in capsys.readouterr().err  # assumed, and said
    obs = obs_for(old.config)
    assert len(old.prompts(obs)[0].split("State: ")[1].split(";")[0].split()) == 6
    new = load_lerobot(lerobot_dir, lerobot_config(max_state_dim=6, use_relative_actions=False))
    assert new.config.max_state_dim is None and new.config.relative_action_mask is None
    assert len(new.prompts(obs)[0].split("State: ")[1].split(";")[0].split()) == 3
    forced = load_lerobot(lerobot_dir, lerobot_config(max_state_dim=6), overrides={"max_state_dim": None})
    assert forced.config.max_state_dim is None


def test_states_outside_the_range_are_written_as_the_foreign_stack_writes_them(lerobot_dir):
    """LeRobot and openpi digitize the normalised state without clipping: below -1 is bin -1 (our own checkpoints,
    trained with the clip, keep bin 0)."""
    write_lerobot_stats(lerobot_dir, all_stats(3, 0), all_stats(2, 1))
    policy = load_lerobot(lerobot_dir, lerobot_config(use_relative_actions=False))
    assert policy.config.state_bins_clip is False
    obs = obs_for(policy.config)
    obs[policy.config.state_key] = torch.tensor([[[-1e3, 0.0, 1e3]]] * 2)
    state = policy.prompts(obs)[0].split("State: ")[1].split(";")[0].split()
    assert state[0] == "-1" and state[2] == "255"
    ours = Pi05Config.from_dict({**policy.config.to_dict(), "state_bins_clip": True})
    assert Pi05Config.from_dict({k: v for k, v in ours.to_dict().items() if k != "state_bins_clip"}).state_bins_clip


def test_lerobot_relative_actions_are_relative_to_the_state(lerobot_dir, lerobot_weights):
    s, a = all_stats(3, 0), all_stats(2, 1)
    write_lerobot_stats(lerobot_dir, s, a)
    cfg = lerobot_config(use_relative_actions=True, relative_exclude_joints=["gripper"],
                         action_feature_names=["shoulder.pos", "gripper.pos"])
    rel = load_lerobot(lerobot_dir, cfg)
    assert rel.config.relative_action_mask == (True, False)
    absolute = load_lerobot(lerobot_dir, lerobot_config(use_relative_actions=False))
    obs = obs_for(rel.config)
    a_rel = rel.predict_action_chunk(obs, torch.Generator().manual_seed(4))
    a_abs = absolute.predict_action_chunk(obs, torch.Generator().manual_seed(4))
    state = obs["observation.state"][:, -1]
    # same network, same normalised output: the relative dimension gets the current state added back
    torch.testing.assert_close(a_rel[..., 0], a_abs[..., 0] + state[:, None, 0], atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(a_rel[..., 1], a_abs[..., 1], atol=1e-5, rtol=1e-5)
    # training targets: (action - state) on the relative dimensions, then normalised
    action = torch.randn(2, 4, 2)
    shifted = action.clone()
    shifted[..., 0] -= state[:, None, 0]
    torch.testing.assert_close(rel.normalized_actions(action, obs), absolute.normalized_actions(shifted))
    with pytest.raises(ValueError, match="relative"):
        rel.normalized_actions(action)  # without the observation the conversion cannot be made
    with pytest.raises(io.CheckpointError, match="SE\\(3\\)"):
        load_lerobot(lerobot_dir, cfg | {"relative_se3_pose_groups": [[0, 1]]})


def test_dropped_keys_notice_is_printed(lerobot_dir, lerobot_weights, capsys):
    state = foreign_names(lerobot_weights.state_dict(), lerobot=True)
    state["model.paligemma_with_expert.gemma_expert.lm_head.weight"] = torch.zeros(4, 4)
    save_file({k: v.contiguous() for k, v in state.items()}, str(lerobot_dir / "model.safetensors"))
    write_lerobot_stats(lerobot_dir, all_stats(3, 0), all_stats(2, 1))
    load_lerobot(lerobot_dir, lerobot_config(use_relative_actions=False))
    err = capsys.readouterr().err
    assert "ignored 1 keys" in err and "gemma_expert.lm_head.weight" in err


# ------------------------------------------------------------------------------------------------ tokenizer
def test_byte_tokenizer_only_for_byte_sized_vocabularies():
    assert isinstance(make_tokenizer(None, 259), ByteTokenizer)
    assert isinstance(make_tokenizer("byte", 257152), ByteTokenizer)  # asked for by name
    with pytest.raises(TokenizerRequiredError, match="tokenizer_path"):
        make_tokenizer(None, 257152)
    with torch.device("meta"), pytest.raises(TokenizerRequiredError, match="257152"):
        Pi05Policy(Pi05Config(action_dim=7, state_dim=8))


# ------------------------------------------------------------------------------------------------ real-size headers
def write_header_only(path, shapes: dict[str, tuple], dtype: str = "BF16") -> None:
    """A safetensors file whose header describes ``shapes`` and which holds no data at all."""
    header, offset = {"__metadata__": {"format": "pt"}}, 0
    for k, shape in shapes.items():
        n = math.prod(shape) * 2
        header[k] = {"dtype": dtype, "shape": list(shape), "data_offsets": [offset, offset + n]}
        offset += n
    blob = json.dumps(header).encode()
    blob += b" " * (-len(blob) % 8)
    path.write_bytes(struct.pack("<Q", len(blob)) + blob)


@pytest.fixture(scope="module")
def real_shapes():
    """Our key -> shape of the real π0.5 (meta device) and the two LM heads the released files hold."""
    with torch.device("meta"):
        policy = Pi05Policy(Pi05Config(action_dim=32, state_dim=32, tokenizer_path="byte"))
    return {k: tuple(v.shape) for k, v in policy.state_dict().items() if "normalizer." not in k}


def real_foreign_dir(path, shapes, lerobot: bool):
    path.mkdir(parents=True)
    named = foreign_names(shapes, lerobot)
    pre = "model." if lerobot else ""
    named[pre + "paligemma_with_expert.paligemma.lm_head.weight"] = (257152, 2048)
    named[pre + "paligemma_with_expert.gemma_expert.lm_head.weight"] = (257152, 1024)
    write_header_only(path / "model.safetensors", named)
    return path


@pytest.fixture
def no_weight_reads(monkeypatch):
    """Fail if anything reads tensor data from a weights file."""
    import safetensors.torch

    def refuse(*a, **k):
        raise AssertionError("weights were read")

    monkeypatch.setattr(safetensors.torch, "load_file", refuse)
    monkeypatch.setattr("more_plugins.pi05.backbone.load_file", refuse)


def real_lerobot_config() -> dict:
    return {"type": "pi05", "paligemma_variant": "gemma_2b", "action_expert_variant": "gemma_300m",
            "chunk_size": 50, "n_action_steps": 50, "max_state_dim": 32, "max_action_dim": 32,
            "use_relative_actions": False, "image_resolution": [224, 224], "tokenizer_max_length": 200,
            "normalization_mapping": {"VISUAL": "IDENTITY", "STATE": "QUANTILE10", "ACTION": "QUANTILES"},
            "input_features": {"observation.images.base_0_rgb": {"type": "VISUAL", "shape": [3, 224, 224]},
                               "observation.images.left_wrist_0_rgb": {"type": "VISUAL", "shape": [3, 224, 224]},
                               "observation.state": {"type": "STATE", "shape": [8]}},
            "output_features": {"action": {"type": "ACTION", "shape": [7]}}}


def test_large_vocabulary_without_tokenizer_is_refused_before_reading_weights(tmp_path, real_shapes,
                                                                              no_weight_reads):
    d = real_foreign_dir(tmp_path / "lerobot_real", real_shapes, lerobot=True)
    (d / "config.json").write_text(json.dumps(real_lerobot_config()))
    write_lerobot_stats(d, all_stats(8, 0), all_stats(7, 1))
    with pytest.raises(TokenizerRequiredError) as e:
        Pi05Backbone().load(d)
    assert "257152" in str(e.value) and "tokenizer_path" in str(e.value) and str(d) in str(e.value)


def test_inspect_lerobot_real_size_without_allocation(tmp_path, real_shapes, no_weight_reads):
    d = real_foreign_dir(tmp_path / "lerobot_real", real_shapes, lerobot=True)
    (d / "config.json").write_text(json.dumps(real_lerobot_config()))
    write_lerobot_stats(d, all_stats(8, 0), all_stats(7, 1))
    tok = tmp_path / "paligemma_tokenizer.model"
    tok.write_bytes(b"not read by inspect")
    summary = Pi05Backbone(tokenizer_path=str(tok)).inspect(d, device="cpu", dtype="bfloat16", batch_size=4)
    assert isinstance(summary, CheckpointSummary) and summary.loadable, summary.errors
    assert (summary.layout, summary.backbone, summary.state_dim, summary.action_dim) == ("lerobot", "pi05", 8, 7)
    assert summary.parameters == REAL_TOTAL and summary.trainable_parameters == REAL_TOTAL - REAL_VISION
    m = summary.memory
    assert (m.weights, m.gradients, m.optimizer) == (2 * REAL_TOTAL, 2 * (REAL_TOTAL - REAL_VISION),
                                                     4 * (REAL_TOTAL - REAL_VISION))
    assert m.activations > 0 and m.total == m.weights + m.gradients + m.optimizer + m.activations
    assert "quantile10" in summary.stats["state"] and "normalizer_processor" in summary.stats["action"]
    assert str(tok) in summary.tokenizer
    checkpointed = Pi05Backbone(tokenizer_path=str(tok)).inspect(d, device="cpu", dtype="bfloat16", batch_size=4,
                                                                 gradient_checkpointing=True)
    assert checkpointed.memory.activations < m.activations
    text = summary.format()
    assert "lerobot layout" in text and "3,353,433,872" in text and "edit memory" in text
    # without a tokenizer it still describes the checkpoint, and says what is missing
    missing = Pi05Backbone().inspect(d, device="cpu")
    assert not missing.loadable and any("tokenizer_path" in e for e in missing.errors)
    assert "not found" in missing.tokenizer


def test_inspect_openpi_libero_real_size_dispatches_and_finds_everything(tmp_path, real_shapes, no_weight_reads):
    d = real_foreign_dir(tmp_path / "pi05_libero", real_shapes, lerobot=False)
    (d / "config.json").write_text(json.dumps(LIBERO_CONFIG | {"action_horizon": 10}))
    write_openpi_stats(d / "assets" / "physical-intelligence" / "libero" / "norm_stats.json", all_stats(8, 0),
                       all_stats(7, 1))
    (d / "paligemma_tokenizer.model").write_bytes(b"beside the weights")
    registry = Registry(load_entry_points=False, extra_plugins=[pi05_plugin])
    summary = inspect_checkpoint(d, device="cpu", dtype="float32", registry=registry)  # openpi names no backbone
    assert summary.backbone == "pi05" and summary.layout == "openpi" and summary.loadable, summary.errors
    assert (summary.state_dim, summary.action_dim) == (8, 7)
    assert summary.stats["action"].startswith("assets/physical-intelligence/libero/norm_stats.json")
    assert "paligemma_tokenizer.model" in summary.tokenizer
    assert any("discrete_state_input" in n for n in summary.notices)
    assert summary.details["ignored"].startswith("2 unused keys")
    assert summary.memory.weights == 4 * REAL_TOTAL
    # the header describes ~8 GB of tensors; the file holds none of them
    tensors, _ = read_safetensors_header(d / "model.safetensors")
    assert sum(t.nbytes for t in tensors.values()) > 6e9 > (d / "model.safetensors").stat().st_size


def test_inspect_reports_a_mismatch_instead_of_raising(tmp_path, real_shapes, no_weight_reads):
    shapes = dict(real_shapes)
    del shapes["model.time_mlp_out.bias"]
    d = real_foreign_dir(tmp_path / "broken", shapes, lerobot=False)
    (d / "config.json").write_text(json.dumps(LIBERO_CONFIG))
    summary = Pi05Backbone(tokenizer_path="byte").inspect(d, device="cpu")
    assert not summary.loadable and "time_mlp_out.bias" in summary.errors[0]
    assert summary.stats == {"state": "missing (identity normaliser)", "action": "missing (identity normaliser)"}


def test_inspect_our_layout(tmp_path):
    policy = tiny_policy(seed=3)
    backbone = Pi05Backbone()
    backbone.save(policy, tmp_path / "ours")
    registry = Registry(load_entry_points=False, extra_plugins=[pi05_plugin])
    summary = inspect_checkpoint(tmp_path / "ours", device="cpu", registry=registry)
    n = sum(p.numel() for p in policy.model.parameters())
    vision = sum(p.numel() for p in policy.model.vision.parameters())
    assert summary.layout == "more" and summary.loadable and summary.notices == []
    assert summary.parameters == n and summary.trainable_parameters == n - vision
    assert (summary.state_dim, summary.action_dim) == (3, 2) and "in the weights" in summary.stats["state"]
    assert summary.tokenizer.startswith("byte")
    assert json.dumps(summary.to_dict())  # serialisable for a --json output
