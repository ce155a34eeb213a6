"""The Diffusion Policy backbone: shapes, the DDPM loss, DDIM sampling, checkpoints and the feature gradient."""

import json

import pytest
import torch

from more_plugins.diffusion_policy.backbone import DiffusionPolicyBackbone
from more_plugins.diffusion_policy.features import DPActionReconstruction

TINY = {"down_dims": [8, 16], "diffusion_step_embed_dim": 8, "n_groups": 4, "horizon": 8, "n_action_steps": 4}


@pytest.fixture
def policy():
    torch.manual_seed(0)
    return DiffusionPolicyBackbone().build(TINY, obs_shapes={"state": (5,)}, action_dim=2)


def batch(b=6):
    g = torch.Generator().manual_seed(1)
    return {"obs": {"state": torch.randn(b, 2, 5, generator=g) * 50 + 250},
            "action": torch.randn(b, 8, 2, generator=g) * 50 + 250,
            "mode": torch.zeros(b, dtype=torch.long)}


def test_schedulers_follow_the_recipe(policy):
    assert policy.noise_scheduler.config.num_train_timesteps == 100
    assert policy.noise_scheduler.config.beta_schedule == "squaredcos_cap_v2"
    assert policy.noise_scheduler.config.prediction_type == "epsilon"
    assert type(policy.inference_scheduler).__name__ == "DDIMScheduler"
    policy.inference_scheduler.set_timesteps(policy.config.num_inference_steps)
    assert len(policy.inference_scheduler.timesteps) == 10


def test_bc_loss_is_epsilon_mse(policy):
    b = batch()
    policy.fit_normalizers(b["obs"], b["action"])
    t = torch.randint(0, 100, (6,))
    noise = torch.randn(6, 8, 2)
    loss = policy.bc_loss(b, timesteps=t, noise=noise)
    x0 = policy.action_normalizer.normalize(b["action"])
    xt = policy.noise_scheduler.add_noise(x0, noise, t)
    eps = policy.model(xt, t, policy.condition(b["obs"]))
    assert loss.shape == (6,)
    assert torch.allclose(loss, ((eps - noise) ** 2).mean(dim=(1, 2)), atol=1e-6)


def test_x0_reconstruction_inverts_the_forward_process(policy):
    x0 = torch.randn(4, 8, 2)
    noise = torch.randn(4, 8, 2)
    t = torch.tensor([0, 10, 50, 90])
    xt = policy.noise_scheduler.add_noise(x0, noise, t)
    # with the true noise, the reconstruction is exact
    assert torch.allclose(policy.predicted_clean_action(xt, noise, t), x0, atol=1e-3)


def test_sampling_shapes_and_determinism(policy):
    b = batch(3)
    policy.fit_normalizers(b["obs"], b["action"])
    a1 = policy.predict_action_chunk(b["obs"], generator=torch.Generator().manual_seed(3))
    a2 = policy.predict_action_chunk(b["obs"], generator=torch.Generator().manual_seed(3))
    assert a1.shape == (3, 4, 2)
    assert torch.equal(a1, a2)


def test_training_reduces_the_loss(policy):
    b = batch(32)
    policy.fit_normalizers(b["obs"], b["action"])
    opt = torch.optim.Adam(policy.parameters(), 3e-3)
    g = torch.Generator().manual_seed(0)
    first = policy.bc_loss(b, generator=torch.Generator().manual_seed(9)).mean().item()
    for _ in range(150):
        loss = policy.bc_loss(b, generator=g).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
    last = policy.bc_loss(b, generator=torch.Generator().manual_seed(9)).mean().item()
    assert last < 0.7 * first


def test_feature_gradient_reaches_the_unet_through_x0_hat(policy):
    b = batch()
    policy.fit_normalizers(b["obs"], b["action"])
    fx = DPActionReconstruction()
    f = fx.features(policy, b, generator=torch.Generator().manual_seed(0))
    cond_dim = policy.config.global_cond_dim
    assert f.shape == (6, cond_dim + 8 * 2)
    # the condition part is policy-independent: no graph
    w = torch.randn(f.shape[1])
    w[:cond_dim] = 0
    (f * w).sum().backward()
    grads = [p.grad for p in policy.model.parameters()]
    assert all(g is not None for g in grads)
    assert sum(float(g.abs().sum()) for g in grads) > 0
    # the condition c_t does not depend on the weights
    f2 = fx.features(policy, b, generator=torch.Generator().manual_seed(0))
    g2 = torch.autograd.grad(f2[:, :cond_dim].sum(), list(policy.model.parameters()), allow_unused=True)
    assert all(g is None or float(g.abs().sum()) == 0.0 for g in g2)


def test_feature_gradient_matches_finite_difference(policy):
    b = batch(2)
    policy.fit_normalizers(b["obs"], b["action"])
    fx = DPActionReconstruction()
    p = policy.model.final_conv[1].bias
    def f():
        return fx.features(policy, b, generator=torch.Generator().manual_seed(5))[:, -16:].sum()
    out = f()
    out.backward()
    g = p.grad[0].item()
    eps = 1e-3
    with torch.no_grad():
        p[0] += eps
    up = f().item()
    with torch.no_grad():
        p[0] -= 2 * eps
    down = f().item()
    assert g == pytest.approx((up - down) / (2 * eps), rel=2e-2)


def test_checkpoint_round_trip(policy, tmp_path):
    b = batch()
    policy.fit_normalizers(b["obs"], b["action"])
    bb = DiffusionPolicyBackbone()
    files = bb.save(policy, tmp_path)
    assert sorted(files) == ["config.json", "model.safetensors"]
    assert json.loads((tmp_path / "config.json").read_text())["down_dims"] == [8, 16]
    loaded = bb.load(tmp_path)
    a = policy.predict_action_chunk(b["obs"], generator=torch.Generator().manual_seed(0))
    c = loaded.predict_action_chunk(b["obs"], generator=torch.Generator().manual_seed(0))
    assert torch.equal(a, c)


def test_config_rejects_bad_horizon():
    with pytest.raises(ValueError, match="divisible"):
        DiffusionPolicyBackbone().build({"down_dims": [8, 16, 32], "horizon": 10}, obs_shapes={"state": (5,)},
                                        action_dim=2)


def test_anchor_loss_is_zero_against_itself_and_trains_only_the_edited_policy(policy):
    import copy

    b = batch()
    policy.fit_normalizers(b["obs"], b["action"])
    base = copy.deepcopy(policy)
    g = torch.Generator().manual_seed(3)
    assert torch.allclose(policy.anchor_loss(b, base, generator=g), torch.zeros(6), atol=1e-12)
    with torch.no_grad():
        for p in policy.model.parameters():
            p.add_(0.05 * torch.randn_like(p))
    loss = policy.anchor_loss(b, base, generator=torch.Generator().manual_seed(3))
    assert loss.shape == (6,) and (loss > 0).all()
    loss.mean().backward()
    assert all(p.grad is None for p in base.parameters())  # the reference is not differentiated
    assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in policy.model.parameters())
    # the same noised inputs for both: with the reference's weights copied back the distance vanishes again
    base.load_state_dict(policy.state_dict())
    assert torch.allclose(policy.anchor_loss(b, base, generator=torch.Generator().manual_seed(3)), torch.zeros(6),
                          atol=1e-12)


# ---------------------------------------------------------------------------------------------- image observations
IMAGE_SHAPES = {"image": (32, 48, 3), "state": (5,)}


def image_batch(b=4):
    g = torch.Generator().manual_seed(2)
    return {"obs": {"image": torch.randint(0, 256, (b, 2, 32, 48, 3), generator=g, dtype=torch.uint8),
                    "state": torch.randn(b, 2, 5, generator=g)},
            "action": torch.randn(b, 8, 2, generator=g), "mode": torch.zeros(b, dtype=torch.long)}


@pytest.fixture
def image_policy():
    torch.manual_seed(0)
    return DiffusionPolicyBackbone().build({**TINY, "spatial_softmax_num_keypoints": 4}, obs_shapes=IMAGE_SHAPES,
                                           action_dim=2)


def test_image_keys_are_found_and_feed_the_condition(image_policy):
    p = image_policy
    assert p.config.image_keys == ("image",) and p.config.obs_keys == ("state",)
    assert p.config.image_shape == (3, 32, 48)
    b = image_batch()
    p.fit_normalizers(b["obs"], b["action"])
    cond = p.condition(b["obs"])
    assert cond.shape == (4, p.config.global_cond_dim) == (4, 2 * (5 + 8))
    # the image features are the condition's last 8 entries of each step, and they follow the image
    other = {**b["obs"], "image": 255 - b["obs"]["image"]}
    changed = (p.condition(other) - cond).abs().reshape(4, 2, 13)
    assert changed[..., :5].max() == 0 and changed[..., 5:].max() > 0
    # state-only keys of a task with images: the spec may leave the images out
    q = DiffusionPolicyBackbone().build({**TINY, "image_keys": []}, obs_shapes=IMAGE_SHAPES, action_dim=2)
    assert q.config.image_keys == () and not hasattr(q, "image_encoder")


def test_image_encoder_trains_with_the_policy_but_is_frozen_in_edits(image_policy):
    p = image_policy
    b = image_batch()
    p.fit_normalizers(b["obs"], b["action"])
    p.bc_loss(b, generator=torch.Generator().manual_seed(0)).mean().backward()
    enc = list(p.image_encoder.parameters())
    assert any(x.grad is not None and x.grad.abs().sum() > 0 for x in enc)
    editable = {id(x) for x in p.editable_parameters()}
    assert editable == {id(x) for x in p.model.parameters()} and not editable & {id(x) for x in enc}


def test_image_policy_checkpoint_round_trip(image_policy, tmp_path):
    p = image_policy
    b = image_batch()
    p.fit_normalizers(b["obs"], b["action"])
    backbone = DiffusionPolicyBackbone()
    backbone.save(p, tmp_path)
    cfg = json.loads((tmp_path / "config.json").read_text())
    assert cfg["image_keys"] == ["image"] and cfg["image_shape"] == [3, 32, 48]
    q = backbone.load(tmp_path)
    g1, g2 = torch.Generator().manual_seed(5), torch.Generator().manual_seed(5)
    torch.testing.assert_close(p.eval().predict_action_chunk(b["obs"], generator=g1),
                               q.predict_action_chunk(b["obs"], generator=g2))


def test_image_build_refuses_mismatched_images():
    with pytest.raises(ValueError, match="different shapes"):
        DiffusionPolicyBackbone().build(TINY, obs_shapes={"a": (32, 32, 3), "b": (16, 16, 3), "state": (5,)},
                                        action_dim=2)
    with pytest.raises(ValueError, match="not produced by the task"):
        DiffusionPolicyBackbone().build({**TINY, "image_keys": ["wrist"]}, obs_shapes=IMAGE_SHAPES, action_dim=2)


def test_random_crops_only_while_the_encoder_itself_trains():
    """crop_shape with crop_is_random: each image its own random crop while the encoder trains (the original
    code's augmentation), the centre crop in eval mode, without gradients, or with the encoder frozen (an edit)."""
    torch.manual_seed(0)
    p = DiffusionPolicyBackbone().build({**TINY, "spatial_softmax_num_keypoints": 4, "crop_shape": [28, 40]},
                                        obs_shapes=IMAGE_SHAPES, action_dim=2)
    enc = p.image_encoder
    x = torch.rand(6, 3, 32, 48)
    centre = x[..., 2:30, 4:44]
    crops = enc._random_crop(x)
    assert crops.shape == (6, 3, 28, 40)
    offsets = set()
    for i in range(6):  # every crop is a window of its own image
        hits = [(t, l) for t in range(5) for l in range(9) if torch.equal(crops[i], x[i, :, t:t + 28, l:l + 40])]
        assert hits
        offsets.add(hits[0])
    assert len(offsets) > 1  # per image, not one offset for the batch
    p.eval()
    torch.testing.assert_close(enc(x), enc.forward(x.clone()))
    assert not enc._augmenting()
    p.train()
    assert enc._augmenting()
    a, b = enc(x), enc(x)
    assert not torch.allclose(a, b)
    with torch.no_grad():
        assert not enc._augmenting()
    for q in enc.parameters():
        q.requires_grad_(False)  # as in an edit
    assert not enc._augmenting()
    p.eval()
    ref = enc(x)
    p.train()
    torch.testing.assert_close(enc(x), ref)  # the frozen encoder in training mode sees the centre crop
    torch.testing.assert_close(enc._centre_crop(x), centre)
    with pytest.raises(ValueError, match="crop_shape must be"):
        DiffusionPolicyBackbone().build({**TINY, "crop_shape": [40, 40]}, obs_shapes=IMAGE_SHAPES, action_dim=2)


def test_parameter_groups_split_the_unet_and_restrict_an_edit(policy):
    """``runtime.trainable`` may name parts of the UNet: disjoint groups whose union is what MoRE edits."""
    from more_framework.runtime import finalize_policy, prepare_policy
    from more_framework.spec.schema import RuntimeSection

    groups = DiffusionPolicyBackbone.trainable_groups
    ids = {g: [id(p) for p in policy.trainable_group(g)] for g in groups}
    every = [i for g in groups for i in ids[g]]
    assert all(ids.values()) and len(every) == len(set(every))  # non-empty, disjoint
    assert set(every) == {id(p) for p in policy.editable_parameters()}
    names = {id(p): n for n, p in policy.named_parameters()}
    assert all(".cond_encoder." in names[i] for i in ids["film"])
    assert not any(".cond_encoder." in names[i] for g in groups if g != "film" for i in ids[g])
    with pytest.raises(KeyError):
        policy.trainable_group("vision")
    # an edit step on the FiLM projections alone changes those and nothing else
    rt = prepare_policy(policy, RuntimeSection(trainable="film"))
    opt = torch.optim.SGD(rt.editable_parameters(), lr=0.1)
    g = torch.Generator().manual_seed(0)
    b = {"obs": {"state": torch.randn(4, 2, 5, generator=g)}, "action": torch.randn(4, 8, 2, generator=g)}
    rt.bc_loss(b, generator=g).mean().backward()
    opt.step()
    edited = finalize_policy(rt, policy, {})
    before, after = policy.state_dict(), edited.state_dict()
    changed = [k for k in before if not torch.equal(before[k], after[k])]
    assert changed and all(".cond_encoder." in k for k in changed)
