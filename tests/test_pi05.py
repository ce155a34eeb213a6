"""The π0.5 backbone plugin: building blocks against their formulas, masks, flow matching, the cached sampler,
features, checkpoints (ours, LeRobot, openpi), the real model's size and a short training run. All tiny."""

import json
import math

import numpy as np
import pytest
import torch
from safetensors.torch import save_file

from more_framework.data.text import encode_instruction
from more_plugins.pi05 import checkpoint_io as io
from more_plugins.pi05.attention import MASK_VALUE, block_attention_mask, grouped_attention, mask_to_bias
from more_plugins.pi05.backbone import Pi05Backbone
from more_plugins.pi05.config import Pi05Config
from more_plugins.pi05.features import VLAPrefixPool
from more_plugins.pi05.flow import sample_beta, sample_time, time_embedding
from more_plugins.pi05.joint import joint_forward
from more_plugins.pi05.norms import AdaptiveRMSNorm, GemmaRMSNorm, gated_residual
from more_plugins.pi05.policy import Pi05Policy
from more_plugins.pi05.preprocess import preprocess_images
from more_plugins.pi05.rope import apply_rope, rope_cos_sin
from more_plugins.pi05.tokenizer import ByteTokenizer, discretize_state, pi05_prompt

# the tiny architecture, as config overrides for loading foreign layouts (their configs name real variants)
TINY_ARCH = {k: v for k, v in Pi05Config.tiny().to_dict().items()
             if k.startswith(("vision_", "expert_")) or k in {
                 "patch_size", "image_size", "vocab_size", "width", "depth", "mlp_dim", "num_heads", "num_kv_heads",
                 "head_dim", "max_action_dim", "tokenizer_max_length", "tokenizer_path"}}


def randomize(policy: Pi05Policy, seed: int = 0) -> Pi05Policy:
    """Give every parameter random values (the init closes adaRMS gates, which would hide the prefix)."""
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for p in policy.parameters():
            p.copy_(torch.randn(p.shape, generator=g) * 0.2)
    return policy


def make_obs(b=3, image_keys=("image",), state_key="state", seed=0, h=20, w=24, text="push the T block"):
    g = torch.Generator().manual_seed(seed)
    obs = {k: torch.randint(0, 256, (b, 1, h, w, 3), generator=g).to(torch.uint8) for k in image_keys}
    obs[state_key] = torch.rand(b, 1, 3, generator=g) * 2 - 1
    obs["instruction"] = torch.as_tensor(np.stack([encode_instruction(text)] * b))[:, None]
    return obs


def make_batch(cfg, seed=0, **kw):
    obs = make_obs(image_keys=cfg.image_keys, state_key=cfg.state_key, seed=seed, **kw)
    g = torch.Generator().manual_seed(seed + 100)
    return {"obs": obs, "action": torch.randn(obs[cfg.state_key].shape[0], cfg.chunk_size, cfg.action_dim,
                                              generator=g)}


@pytest.fixture
def tiny():
    torch.manual_seed(0)
    return randomize(Pi05Policy(Pi05Config.tiny())).eval()


# ------------------------------------------------------------------------------------------ building blocks
def test_rms_norm_is_one_plus_weight():
    torch.manual_seed(0)
    norm = GemmaRMSNorm(8, eps=1e-6)
    norm.weight.data = torch.randn(8)
    x = torch.randn(2, 5, 8)
    y, gate = norm(x)
    ref = x / torch.sqrt((x ** 2).mean(-1, keepdim=True) + 1e-6) * (1 + norm.weight)
    assert gate is None
    torch.testing.assert_close(y, ref)


def test_adaptive_rms_norm_scale_shift_gate():
    torch.manual_seed(0)
    norm = AdaptiveRMSNorm(6, cond_dim=4, eps=1e-6)
    assert torch.all(norm.dense.weight == 0) and torch.all(norm.dense.bias == 0)  # starts closed
    norm.dense.weight.data, norm.dense.bias.data = torch.randn(18, 4), torch.randn(18)
    x, cond = torch.randn(2, 3, 6), torch.randn(2, 4)
    y, gate = norm(x, cond)
    mod = cond @ norm.dense.weight.T + norm.dense.bias
    scale, shift, g = mod[:, :6], mod[:, 6:12], mod[:, 12:]
    normed = x / torch.sqrt((x ** 2).mean(-1, keepdim=True) + 1e-6)
    torch.testing.assert_close(y, normed * (1 + scale[:, None]) + shift[:, None])
    torch.testing.assert_close(gate, g[:, None])  # one gate per sample, broadcast over tokens
    r = torch.randn(2, 3, 6)
    torch.testing.assert_close(gated_residual(x, r, gate), x + g[:, None] * r)


def test_rope_rotates_half_split_pairs():
    torch.manual_seed(0)
    d, theta = 8, 10000.0
    x = torch.randn(1, 2, 5, d)
    pos = torch.tensor([[0, 1, 2, 7, 30]])
    cos, sin = rope_cos_sin(pos, d, theta)
    y = apply_rope(x, cos, sin)
    ref = torch.empty_like(x)
    for j, p in enumerate(pos[0].tolist()):
        for i in range(d // 2):
            ang = p * theta ** (-2 * i / d)
            a, b = x[..., j, i], x[..., j, i + d // 2]
            ref[..., j, i] = a * math.cos(ang) - b * math.sin(ang)
            ref[..., j, i + d // 2] = b * math.cos(ang) + a * math.sin(ang)
    torch.testing.assert_close(y, ref, atol=1e-5, rtol=1e-5)
    # dot products depend only on the relative position
    q, k = torch.randn(1, 1, 1, d), torch.randn(1, 1, 1, d)

    def score(m, n):
        cm, sm = rope_cos_sin(torch.tensor([[m]]), d, theta)
        cn, sn = rope_cos_sin(torch.tensor([[n]]), d, theta)
        return (apply_rope(q, cm, sm) * apply_rope(k, cn, sn)).sum()

    torch.testing.assert_close(score(3, 1), score(12, 10), atol=1e-5, rtol=1e-5)


def test_grouped_attention_matches_softmax_formula():
    torch.manual_seed(0)
    b, h, kv, n, m, d = 2, 4, 2, 3, 5, 8
    q, k, v = torch.randn(b, h, n, d), torch.randn(b, kv, m, d), torch.randn(b, kv, m, d)
    allowed = torch.rand(b, n, m) > 0.3
    allowed[..., 0] = True
    out = grouped_attention(q, k, v, mask_to_bias(allowed))
    ref = torch.empty(b, n, h, d)
    for bi in range(b):
        for hi in range(h):
            kj = hi // (h // kv)  # query head h shares key/value head h // (H / KV)
            s = q[bi, hi] @ k[bi, kj].T / math.sqrt(d)
            s = s.masked_fill(~allowed[bi], float("-inf"))
            ref[bi, :, hi] = torch.softmax(s, -1) @ v[bi, kj]
    torch.testing.assert_close(out, ref.reshape(b, n, h * d), atol=1e-5, rtol=1e-5)
    assert mask_to_bias(allowed)[0, 0][~allowed[0]].eq(MASK_VALUE).all()


def test_block_attention_mask_pattern():
    # prefix: 3 tokens, the last one padding; suffix: 2 action tokens
    pad = torch.tensor([[True, True, False, True, True]])
    ar = torch.tensor([[0, 0, 0, 1, 0]])
    m = block_attention_mask(pad, ar)[0].int()
    expected = torch.tensor([
        [1, 1, 0, 0, 0],   # prefix token: sees the valid prefix, never the actions
        [1, 1, 0, 0, 0],
        [0, 0, 0, 0, 0],   # padding: nothing
        [1, 1, 0, 1, 1],   # actions: the valid prefix and each other
        [1, 1, 0, 1, 1],
    ])
    assert torch.equal(m, expected)


def test_prefix_ignores_actions_and_padding_is_not_attended(tiny):
    model = tiny.model
    obs = make_obs(b=2)
    embs, pad = tiny.encode_observation(obs)
    assert not pad.all() and pad[:, :tiny.config.num_patches].all()  # the prompt is right-padded
    c = tiny.config
    t = torch.tensor([0.3, 0.8])

    def joint(x_t, embs=embs):
        suffix, cond = model.embed_suffix(x_t, t)
        full_pad = torch.cat([pad, torch.ones(2, c.chunk_size, dtype=torch.bool)], 1)
        ar = torch.zeros_like(full_pad, dtype=torch.long)
        ar[:, pad.shape[1]] = 1
        bias = mask_to_bias(block_attention_mask(full_pad, ar))
        (pre, suf), _ = joint_forward([model.llm, model.expert], [embs, suffix], [None, cond],
                                      torch.cumsum(full_pad.long(), 1) - 1, bias)
        return pre, model.action_out_proj(suf)

    x1, x2 = torch.randn(2, c.chunk_size, c.max_action_dim), torch.randn(2, c.chunk_size, c.max_action_dim)
    pre1, v1 = joint(x1)
    pre2, v2 = joint(x2)
    alone, _ = model.prefix_forward(embs, pad)
    torch.testing.assert_close(pre1[pad], pre2[pad])  # valid prefix tokens never see the actions
    torch.testing.assert_close(pre1[pad], alone[pad], atol=1e-5, rtol=1e-5)
    assert not torch.allclose(v1, v2)
    torch.testing.assert_close(v1, model.velocity(embs, pad, x1, t), atol=1e-5, rtol=1e-5)
    # changing what sits in padded positions changes nothing the model uses
    junk = embs.clone()
    junk[~pad] = torch.randn(int((~pad).sum()), embs.shape[-1]) * 100
    torch.testing.assert_close(model.velocity(junk, pad, x1, t), v1, atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(model.prefix_forward(junk, pad)[0][pad], alone[pad], atol=1e-5, rtol=1e-5)


# -------------------------------------------------------------------------------------- inputs and prompts
def test_prompt_format_and_state_bins():
    bins = discretize_state(np.array([-1.0, -0.999, 0.0, 0.5, 0.9999, 1.0, 3.0]))
    assert bins.tolist() == [0, 0, 128, 192, 255, 255, 255]
    # openpi's and LeRobot's rule (their checkpoints): below -1 is bin -1, above 1 is 255
    assert discretize_state(np.array([-3.0, -1.0, 0.0, 3.0]), clip=False).tolist() == [-1, 0, 128, 255]
    assert pi05_prompt(" pick_up\nthe cube ", [0, 128]) == "Task: pick up the cube, State: 0 128;\nAction: "
    tok = ByteTokenizer()
    assert tok.encode("A") == [tok.bos_id, 3 + 65]


def test_policy_prompt_uses_normalized_padded_state():
    cfg = Pi05Config.tiny(max_state_dim=5, state_normalization="min_max")
    policy = Pi05Policy(cfg)
    policy.state_normalizer.set_stats({"min": torch.tensor([0.0, 0.0, 0.0]), "max": torch.tensor([2.0, 4.0, 1.0])})
    obs = make_obs(b=1)
    obs["state"] = torch.tensor([[[1.0, 4.0, 0.0]]])  # -> [0, 1, -1] -> bins 128 255 0, then padding zeros
    assert policy.prompts(obs) == ["Task: push the T block, State: 128 255 0 128 128;\nAction: "]


def test_image_preprocessing():
    img = torch.full((2, 10, 20, 3), 255, dtype=torch.uint8)
    x = preprocess_images(img, 16, pad=True)
    assert x.shape == (2, 3, 16, 16) and x.min() >= -1 and x.max() <= 1
    assert torch.all(x[:, :, 4:12] == 1.0) and torch.all(x[:, :, :4] == -1.0)  # content centred, black bars
    same = torch.zeros(1, 16, 16, 3, dtype=torch.uint8)
    assert torch.all(preprocess_images(same, 16) == -1.0)


def test_sentencepiece_tokenizer(tmp_path):
    spm = pytest.importorskip("sentencepiece")
    text = ["Task: push the block, State: 1 2 3;\nAction: ", "pick up the cube and place it", "0 1 2 3 4 5 6 7 8 9"]
    spm.SentencePieceTrainer.train(sentence_iterator=iter(text * 20), model_prefix=str(tmp_path / "sp"),
                                   vocab_size=40, pad_id=0, unk_id=1, bos_id=2, eos_id=3, minloglevel=2)
    policy = Pi05Policy(Pi05Config.tiny(tokenizer_path=str(tmp_path / "sp.model")))
    ids = policy.tokenizer.encode("push the block")
    assert ids[0] == 2 and len(ids) > 1
    embs, _ = policy.encode_observation(make_obs(b=1))
    assert embs.shape == (1, policy.config.prefix_length, policy.config.width)


# ------------------------------------------------------------------------------------------- flow matching
def test_time_distribution_from_generator():
    t = sample_time(20000, 1.5, 1.0, 0.999, 0.001, torch.Generator().manual_seed(0))
    assert t.min() >= 0.001 and t.max() <= 1.0
    assert abs(float(t.mean()) - (0.999 * 0.6 + 0.001)) < 0.01  # E[Beta(1.5, 1)] = 0.6
    b = sample_beta(2.0, 3.0, 20000, torch.Generator().manual_seed(1))
    assert abs(float(b.mean()) - 0.4) < 0.01 and abs(float(b.var()) - 0.04) < 0.005
    emb = time_embedding(torch.tensor([0.0, 0.5]), 8, 4e-3, 4.0)
    assert emb.shape == (2, 8) and torch.allclose(emb[0], torch.tensor([0.0] * 4 + [1.0] * 4))


def test_flow_matching_loss_by_hand(tiny):
    cfg = tiny.config
    batch = make_batch(cfg)
    tiny.action_normalizer.set_stats({"min": torch.tensor([-2.0, -1.0]), "max": torch.tensor([2.0, 3.0])})
    b = batch["action"].shape[0]
    g = torch.Generator().manual_seed(5)
    noise = torch.randn(b, cfg.chunk_size, cfg.max_action_dim, generator=g)
    t = torch.tensor([0.1, 0.5, 0.95])
    loss = tiny.bc_loss(batch, time=t, noise=noise)
    # by hand: normalise, pad, interpolate, regress the velocity noise - actions on the real dimensions
    lo, hi = torch.tensor([-2.0, -1.0]), torch.tensor([2.0, 3.0])
    a = (batch["action"] - (hi + lo) / 2) / ((hi - lo) / 2)
    a = torch.cat([a, torch.zeros(b, cfg.chunk_size, cfg.max_action_dim - cfg.action_dim)], -1)
    x_t = t[:, None, None] * noise + (1 - t[:, None, None]) * a
    embs, pad = tiny.encode_observation(batch["obs"])
    v = tiny.model.velocity(embs, pad, x_t, t)
    hand = ((v - (noise - a))[..., :cfg.action_dim] ** 2).mean(dim=(1, 2))
    assert loss.shape == (b,)
    torch.testing.assert_close(loss, hand)


def test_bc_loss_draws_all_randomness_from_generator(tiny):
    batch = make_batch(tiny.config)
    state = torch.get_rng_state()
    l1 = tiny.bc_loss(batch, generator=torch.Generator().manual_seed(3))
    l2 = tiny.bc_loss(batch, generator=torch.Generator().manual_seed(3))
    l3 = tiny.bc_loss(batch, generator=torch.Generator().manual_seed(4))
    assert torch.equal(torch.get_rng_state(), state)  # the global RNG is untouched
    torch.testing.assert_close(l1, l2)
    assert not torch.allclose(l1, l3)


def test_cached_euler_sampler_matches_full_recompute(tiny):
    obs = make_obs(b=2)
    a_cached = tiny.sample_actions(obs, generator=torch.Generator().manual_seed(7))
    a_full = tiny.sample_actions(obs, generator=torch.Generator().manual_seed(7), use_cache=False)
    torch.testing.assert_close(a_cached, a_full, atol=1e-5, rtol=1e-5)
    # the result depends on the image (the expert does read the prefix through the cache)
    other = dict(obs, image=255 - obs["image"])
    assert not torch.allclose(tiny.sample_actions(other, generator=torch.Generator().manual_seed(7)), a_cached)
    chunk = tiny.predict_action_chunk(obs, generator=torch.Generator().manual_seed(7))
    assert chunk.shape == (2, tiny.n_action_steps, tiny.config.action_dim)
    torch.testing.assert_close(chunk, a_cached[:, : tiny.n_action_steps])


def test_prefix_cache_is_computed_once_per_call(tiny, monkeypatch):
    calls = {"prefix": 0, "vision": 0}
    orig_prefix, orig_vision = tiny.model.prefix_forward, tiny.model.vision.forward

    def count_prefix(*a, **k):
        calls["prefix"] += 1
        return orig_prefix(*a, **k)

    def count_vision(*a, **k):
        calls["vision"] += 1
        return orig_vision(*a, **k)

    monkeypatch.setattr(tiny.model, "prefix_forward", count_prefix)
    monkeypatch.setattr(tiny.model.vision, "forward", count_vision)
    tiny.predict_action_chunk(make_obs(b=2), generator=torch.Generator().manual_seed(0))
    assert calls == {"prefix": 1, "vision": 1} and tiny.config.num_inference_steps == 10


# ----------------------------------------------------------------------------------------------- features
def test_prefix_pool_gradient_reaches_decoder_not_vision(tiny):
    # the edit's parameter selection: only editable_parameters() require grad
    editable = {id(p) for p in tiny.editable_parameters()}
    for p in tiny.parameters():
        p.requires_grad_(id(p) in editable)
    feats = VLAPrefixPool().features(tiny, {"obs": make_obs(b=2)})
    assert feats.shape == (2, tiny.config.width)
    feats.pow(2).sum().backward()
    m = tiny.model
    assert m.llm.layers[0].self_attn.q_proj.weight.grad.abs().sum() > 0
    assert m.llm.layers[-1].mlp.down_proj.weight.grad.abs().sum() > 0
    assert m.llm.norm.weight.grad.abs().sum() > 0 and m.projector.weight.grad.abs().sum() > 0
    assert all(p.grad is None for p in m.vision.parameters())
    assert all(p.grad is None for p in m.expert.parameters())  # the prefix does not use the expert
    assert VLAPrefixPool.supported_backbones == ("pi05",) and VLAPrefixPool.name == "vla_prefix_pool"


def test_editable_parameters_are_everything_but_the_vision_tower(tiny):
    editable = {id(p) for p in tiny.editable_parameters()}
    vision = {id(p) for p in tiny.model.vision.parameters()}
    assert not editable & vision
    rest = {id(p) for n, p in tiny.named_parameters() if not n.startswith("model.vision.")}
    assert editable == rest
    assert id(tiny.model.llm.embed_tokens.weight) in editable and id(tiny.model.time_mlp_out.bias) in editable
    assert not any(p.requires_grad for p in Pi05Policy(Pi05Config.tiny()).model.vision.parameters())
    # with freeze_vision off the tower is editable too
    cfg = Pi05Config.tiny()
    cfg.freeze_vision = False
    unfrozen = Pi05Policy(cfg)
    assert {id(p) for p in unfrozen.editable_parameters()} == {id(p) for p in unfrozen.model.parameters()}


def test_training_from_scratch_trains_the_vision_tower_that_editing_freezes():
    """`more train` optimises every parameter: the tower is frozen for editing only (the test above)."""
    from more_framework.data.windows import Windows
    from more_framework.training.trainer import TrainRecipe, train_policy

    policy = Pi05Policy(Pi05Config.tiny())
    cfg = policy.config
    n = 6
    obs = make_obs(b=n)
    windows = Windows(obs, torch.randn(n, cfg.chunk_size, cfg.action_dim), torch.arange(n), torch.zeros(n, dtype=torch.long),
                      torch.zeros(n, dtype=torch.long))
    policy.fit_normalizers(obs, windows.action)
    before = {k: v.clone() for k, v in policy.model.vision.state_dict().items()}
    train_policy(policy, windows, TrainRecipe(steps=3, batch_size=4, lr=1e-2, warmup_steps=0, ema_max_decay=0.0,
                                              checkpoint_every=100, log_every=100))
    assert any(not torch.equal(before[k], v) for k, v in policy.model.vision.state_dict().items())
    assert set(map(id, policy.trainable_parameters())) == set(map(id, policy.parameters()))


# -------------------------------------------------------------------------------------------- checkpoints
def test_build_save_load_round_trip(tmp_path):
    backbone = Pi05Backbone()
    config = {k: v for k, v in Pi05Config.tiny().to_dict().items()
              if k not in {"action_dim", "state_dim", "image_keys", "state_key"}}
    policy = backbone.build(config, obs_shapes={"image": (20, 24, 3), "state": (3,), "instruction": (128,)},
                            action_dim=2)
    assert policy.config.image_keys == ("image",) and policy.config.state_dim == 3
    randomize(policy)
    policy.fit_normalizers(make_obs(b=5), torch.randn(5, 4, 2))
    files = backbone.save(policy, tmp_path / "ckpt")
    assert files == ["config.json", "model.safetensors"]
    loaded = backbone.load(tmp_path / "ckpt")
    assert loaded.config == policy.config
    for k, v in policy.state_dict().items():
        torch.testing.assert_close(loaded.state_dict()[k], v)
    obs = make_obs(b=2)
    torch.testing.assert_close(loaded.predict_action_chunk(obs, torch.Generator().manual_seed(1)),
                               policy.eval().predict_action_chunk(obs, torch.Generator().manual_seed(1)))
    assert not any(p.requires_grad for p in loaded.model.vision.parameters())


def _foreign_policy(cfg: Pi05Config) -> Pi05Policy:
    policy = randomize(Pi05Policy(cfg), seed=3).eval()
    policy.state_normalizer.set_stats({"q01": torch.tensor([-2.0, 0.0, 1.0]), "q99": torch.tensor([2.0, 1.0, 3.0])})
    policy.action_normalizer.set_stats({"q01": torch.tensor([-1.0, -3.0]), "q99": torch.tensor([1.0, 5.0])})
    return policy


def _rename(state: dict, lerobot: bool) -> dict:
    """Our keys -> openpi's PyTorch names (plus LeRobot's leading ``model.``), written out literally."""
    table = [
        ("model.vision.", "paligemma_with_expert.paligemma.model.vision_tower.vision_model."),
        ("model.projector.", "paligemma_with_expert.paligemma.model.multi_modal_projector.linear."),
        ("model.llm.", "paligemma_with_expert.paligemma.model.language_model."),
        ("model.expert.", "paligemma_with_expert.gemma_expert.model."),
        ("model.", ""),
    ]
    out = {}
    for k, v in state.items():
        if "normalizer." in k:
            continue  # statistics live in separate files in both layouts
        for old, new in table:
            if k.startswith(old):
                k = new + k[len(old):]
                break
        out[("model." if lerobot else "") + k] = v.clone().contiguous()
    return out


def test_load_lerobot_layout(tmp_path):
    # a LeRobot-trained policy: its state bins as LeRobot's digitize makes them (no clip)
    cfg = Pi05Config.tiny(image_keys=("observation.images.base_0_rgb",), state_key="observation.state",
                          max_state_dim=6, state_normalization="quantiles", action_normalization="quantiles",
                          state_bins_clip=False)
    policy = _foreign_policy(cfg)
    state = _rename(policy.state_dict(), lerobot=True)
    assert "model.paligemma_with_expert.paligemma.model.language_model.layers.1.mlp.gate_proj.weight" in state
    assert "model.paligemma_with_expert.gemma_expert.model.layers.0.input_layernorm.dense.weight" in state
    assert "model.paligemma_with_expert.gemma_expert.model.norm.dense.bias" in state
    assert "model.time_mlp_in.weight" in state and "model.action_out_proj.bias" in state
    # what LeRobot files also hold: the tied PaliGemma head and the unused expert vocabulary head
    state["model.paligemma_with_expert.paligemma.lm_head.weight"] = policy.model.llm.embed_tokens.weight.clone()
    state["model.paligemma_with_expert.gemma_expert.lm_head.weight"] = torch.randn(cfg.vocab_size, cfg.expert_width)
    d = tmp_path / "lerobot_pi05"
    d.mkdir()
    save_file(state, str(d / "model.safetensors"))
    (d / "config.json").write_text(json.dumps({
        "type": "pi05", "paligemma_variant": "gemma_2b", "action_expert_variant": "gemma_300m", "dtype": "float32",
        "n_obs_steps": 1, "chunk_size": 4, "n_action_steps": 4, "max_state_dim": 6, "max_action_dim": 4,
        "num_inference_steps": 10, "image_resolution": [16, 16], "tokenizer_max_length": 64,
        "normalization_mapping": {"VISUAL": "IDENTITY", "STATE": "QUANTILES", "ACTION": "QUANTILES"},
        "input_features": {"observation.images.base_0_rgb": {"type": "VISUAL", "shape": [3, 16, 16]},
                           "observation.state": {"type": "STATE", "shape": [3]}},
        "output_features": {"action": {"type": "ACTION", "shape": [2]}},
    }))
    save_file({"observation.state.q01": torch.tensor([-2.0, 0.0, 1.0]),
               "observation.state.q99": torch.tensor([2.0, 1.0, 3.0]),
               "action.q01": torch.tensor([-1.0, -3.0]), "action.q99": torch.tensor([1.0, 5.0])},
              str(d / "policy_preprocessor_step_3_normalizer_processor.safetensors"))
    arch = {k: v for k, v in TINY_ARCH.items() if k not in {"image_size", "tokenizer_max_length", "max_action_dim"}}
    loaded = Pi05Backbone(overrides=arch).load(d)
    assert loaded.config.image_keys == ("observation.images.base_0_rgb",)
    assert (loaded.config.state_dim, loaded.config.action_dim, loaded.config.max_state_dim) == (3, 2, 6)
    for k, v in policy.state_dict().items():
        torch.testing.assert_close(loaded.state_dict()[k], v)
    obs = make_obs(b=2, image_keys=cfg.image_keys, state_key=cfg.state_key)
    torch.testing.assert_close(loaded.predict_action_chunk(obs, torch.Generator().manual_seed(2)),
                               policy.predict_action_chunk(obs, torch.Generator().manual_seed(2)))


def test_load_openpi_layout(tmp_path):
    cfg = Pi05Config.tiny(image_keys=("base_0_rgb",), state_normalization="quantiles",
                          action_normalization="quantiles", state_bins_clip=False)  # as openpi bins the state
    policy = _foreign_policy(cfg)
    state = _rename(policy.state_dict(), lerobot=False)
    vt = "paligemma_with_expert.paligemma.model.vision_tower.vision_model."
    assert vt + "encoder.layers.0.self_attn.out_proj.bias" in state
    assert "paligemma_with_expert.paligemma.model.multi_modal_projector.linear.weight" in state
    # openpi's deduplicated export may keep only the tied head instead of embed_tokens
    state["paligemma_with_expert.paligemma.lm_head.weight"] = state.pop(
        "paligemma_with_expert.paligemma.model.language_model.embed_tokens.weight")
    state["paligemma_with_expert.gemma_expert.lm_head.weight"] = torch.randn(cfg.vocab_size, cfg.expert_width)
    d = tmp_path / "pi05_pytorch"
    (d / "assets" / "toy").mkdir(parents=True)
    save_file(state, str(d / "model.safetensors"))
    (d / "config.json").write_text(json.dumps({"action_dim": 2, "action_horizon": 4, "paligemma_variant": "gemma_2b",
                                               "action_expert_variant": "gemma_300m", "precision": "float32"}))
    stats = {"state": {"mean": [0, 0, 0], "std": [1, 1, 1], "q01": [-2.0, 0.0, 1.0], "q99": [2.0, 1.0, 3.0]},
             "actions": {"mean": [0, 0], "std": [1, 1], "q01": [-1.0, -3.0], "q99": [1.0, 5.0]}}
    (d / "assets" / "toy" / "norm_stats.json").write_text(json.dumps({"norm_stats": stats}))
    loaded = Pi05Backbone(overrides=TINY_ARCH).load(d)
    # openpi's three cameras; the two wrist cameras are absent from the observation and are masked out
    assert loaded.config.image_keys == io.OPENPI_IMAGE_KEYS and loaded.config.state_dim == 3
    for k, v in policy.state_dict().items():
        torch.testing.assert_close(loaded.state_dict()[k], v)
    obs = make_obs(b=2, image_keys=("base_0_rgb",))
    torch.testing.assert_close(loaded.predict_action_chunk(obs, torch.Generator().manual_seed(2)),
                               policy.predict_action_chunk(obs, torch.Generator().manual_seed(2)),
                               atol=1e-5, rtol=1e-5)


def test_legacy_transformers_key_names_are_accepted():
    state = {"paligemma_with_expert.paligemma.language_model.model.layers.0.mlp.up_proj.weight": torch.zeros(1),
             "paligemma_with_expert.paligemma.vision_tower.vision_model.post_layernorm.bias": torch.zeros(1),
             "paligemma_with_expert.paligemma.multi_modal_projector.linear.bias": torch.zeros(1)}
    mapped, _, _, unknown = io.map_foreign_state(state, io.OPENPI)
    assert sorted(mapped) == ["model.llm.layers.0.mlp.up_proj.weight", "model.projector.bias",
                              "model.vision.post_layernorm.bias"] and not unknown


def test_wrong_checkpoint_names_missing_and_unexpected_keys(tmp_path):
    cfg = Pi05Config.tiny()
    state = _rename(Pi05Policy(cfg).state_dict(), lerobot=True)
    gone = ["model.paligemma_with_expert.gemma_expert.model.layers.1.post_attention_layernorm.dense.weight",
            "model.time_mlp_out.bias"]
    for k in gone:
        del state[k]
    state["model.state_proj.weight"] = torch.zeros(cfg.expert_width, 4)  # a π0 key, not π0.5
    state["model.action_in_proj.weight"] = torch.zeros(cfg.expert_width, 7)
    d = tmp_path / "bad"
    d.mkdir()
    save_file(state, str(d / "model.safetensors"))
    (d / "config.json").write_text(json.dumps({"type": "pi05", "chunk_size": 4, "n_action_steps": 4,
                                               "max_action_dim": 4, "max_state_dim": 32, "image_resolution": [16, 16],
                                               "tokenizer_max_length": 64}))
    arch = {k: v for k, v in TINY_ARCH.items() if k not in {"image_size", "tokenizer_max_length", "max_action_dim"}}
    with pytest.raises(io.CheckpointError) as e:
        Pi05Backbone(overrides=arch | {"action_dim": 2, "state_dim": 3}).load(d)
    msg = str(e.value)
    assert "2 missing keys" in msg and all(k in msg for k in gone)
    assert "1 unexpected keys" in msg and "model.state_proj.weight" in msg
    assert "1 shape mismatches" in msg and "model.action_in_proj.weight: checkpoint (32, 7) vs model (32, 4)" in msg
    with pytest.raises(io.CheckpointError, match="not a π0.5 checkpoint"):
        io.detect_layout(["encoder.weight"])


def test_lerobot_config_maps_to_the_real_architecture():
    cfg = io.config_from_lerobot({
        "type": "pi05", "paligemma_variant": "gemma_2b", "action_expert_variant": "gemma_300m",
        "chunk_size": 50, "n_action_steps": 50, "max_state_dim": 32, "max_action_dim": 32,
        "image_resolution": [224, 224], "tokenizer_max_length": 200, "empty_cameras": 1,
        "input_features": {"observation.images.base_0_rgb": {"type": "VISUAL", "shape": [3, 224, 224]},
                           "observation.images.left_wrist_0_rgb": {"type": "VISUAL", "shape": [3, 224, 224]},
                           "observation.state": {"type": "STATE", "shape": [8]}},
        "output_features": {"action": {"type": "ACTION", "shape": [7]}}})
    real = Pi05Config(action_dim=7, state_dim=8)
    for f in ("width", "depth", "mlp_dim", "num_heads", "num_kv_heads", "head_dim", "vocab_size", "expert_width",
              "expert_mlp_dim", "vision_width", "vision_depth", "vision_heads", "vision_mlp_dim", "patch_size",
              "image_size", "chunk_size", "max_action_dim", "max_state_dim", "tokenizer_max_length"):
        assert getattr(cfg, f) == getattr(real, f), f
    assert cfg.image_keys == ("observation.images.base_0_rgb", "observation.images.left_wrist_0_rgb",
                              "observation.images.empty_camera_0")
    assert (cfg.state_normalization, cfg.action_normalization) == ("quantiles", "quantiles")


def test_real_pi05_parameter_count_on_meta_device():
    # a 257k vocabulary needs a tokenizer file; the byte tokenizer is asked for by name (shapes only here)
    cfg = Pi05Config(action_dim=32, state_dim=32, chunk_size=50, n_action_steps=50, tokenizer_path="byte")
    with torch.device("meta"):
        policy = Pi05Policy(cfg)
    m = policy.model
    count = {name: sum(p.numel() for p in getattr(m, name).parameters())
             for name in ("vision", "projector", "llm", "expert")}
    heads = ("action_in_proj", "action_out_proj", "time_mlp_in", "time_mlp_out")
    count["projections"] = sum(p.numel() for name in heads for p in getattr(m, name).parameters())
    total = sum(p.numel() for p in m.parameters())
    assert total == sum(count.values())
    print(f"π0.5 parameters (no LM head): {total:,} = {count}")
    assert count == {"vision": 412_442_352, "projector": 2_361_344, "llm": 2_508_531_712,
                     "expert": 427_932_672, "projections": 2_165_792}
    assert total == 3_353_433_872 and 3.2e9 < total < 3.4e9
    # shapes of known openpi keys (pi05_base PyTorch export)
    shapes = {io.foreign_key(k, io.OPENPI): tuple(v.shape) for k, v in policy.state_dict().items()}
    vt = "paligemma_with_expert.paligemma.model.vision_tower.vision_model."
    lm = "paligemma_with_expert.paligemma.model.language_model."
    assert shapes[vt + "embeddings.patch_embedding.weight"] == (1152, 3, 14, 14)
    assert shapes[vt + "embeddings.position_embedding.weight"] == (256, 1152)
    assert shapes[vt + "encoder.layers.26.self_attn.q_proj.weight"] == (1152, 1152)
    assert shapes[vt + "encoder.layers.26.mlp.fc1.weight"] == (4304, 1152)
    assert shapes["paligemma_with_expert.paligemma.model.multi_modal_projector.linear.weight"] == (2048, 1152)
    assert shapes[lm + "layers.17.self_attn.q_proj.weight"] == (2048, 2048)
    assert shapes[lm + "layers.0.self_attn.k_proj.weight"] == (256, 2048)
    assert shapes[lm + "layers.0.mlp.gate_proj.weight"] == (16384, 2048)
    assert shapes["paligemma_with_expert.gemma_expert.model.layers.17.self_attn.q_proj.weight"] == (2048, 1024)
    assert shapes["paligemma_with_expert.gemma_expert.model.layers.0.input_layernorm.dense.weight"] == (3072, 1024)
    assert shapes[lm + "embed_tokens.weight"] == (257152, 2048)
    assert shapes["action_in_proj.weight"] == (1024, 32) and shapes["time_mlp_out.weight"] == (1024, 1024)


# ----------------------------------------------------------------------------------------------- training
def test_tiny_model_training_reduces_loss():
    torch.manual_seed(0)
    policy = Pi05Policy(Pi05Config.tiny())
    batch = make_batch(policy.config, seed=1)
    policy.fit_normalizers(batch["obs"], batch["action"])
    opt = torch.optim.Adam(policy.editable_parameters(), lr=3e-3)

    def held_out():
        with torch.no_grad():
            return sum(float(policy.bc_loss(batch, torch.Generator().manual_seed(1000 + s)).mean()) for s in range(8))

    before = held_out()
    gen = torch.Generator().manual_seed(0)
    for _ in range(60):
        loss = policy.bc_loss(batch, gen).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
    after = held_out()
    assert after < 0.7 * before, (before, after)


def test_plugin_registers_backbone_and_extractor():
    from more_plugins.pi05 import plugin

    assert plugin.more_register_backbones() == [Pi05Backbone]
    assert plugin.more_register_feature_extractors() == [VLAPrefixPool]
    assert Pi05Backbone.name == "pi05"
    assert Pi05Backbone().default_training()["lr"] == 2.5e-5
