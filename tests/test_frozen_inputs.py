"""Frozen inputs (`Policy.frozen_inputs`): an edit computes a frozen image encoder's features once per window instead of
every step; the losses and the edit's result are those of the uncached computation, and a cache that no longer
matches the encoder (changed weights, or gradients into it) is not read."""

from __future__ import annotations

import copy

import pytest
import torch

from more_framework.data.windows import Windows
from more_framework.method.edit import EditSettings, run_edit, with_frozen_inputs
from more_framework.method.losses import target_mask
from more_framework.plugin_api.contract import ContractError, check_contract, windows_batch
from more_plugins.diffusion_policy.backbone import DiffusionPolicyBackbone
from more_plugins.diffusion_policy.features import DPActionReconstruction
from more_plugins.diffusion_policy.policy import FROZEN

TINY = {"down_dims": [8, 16], "diffusion_step_embed_dim": 8, "n_groups": 4, "horizon": 8, "n_action_steps": 4,
        "spatial_softmax_num_keypoints": 4, "crop_shape": [28, 40]}
SHAPES = {"image": (32, 48, 3), "state": (5,)}


def windows(n: int, mode: int, seed: int) -> Windows:
    g = torch.Generator().manual_seed(seed)
    obs = {"image": torch.randint(0, 256, (n, 2, 32, 48, 3), generator=g, dtype=torch.uint8),
           "state": torch.randn(n, 2, 5, generator=g)}
    return Windows(obs, torch.randn(n, 8, 2, generator=g), torch.arange(n), torch.arange(n),
                   torch.full((n,), mode, dtype=torch.long))


@pytest.fixture
def policy():
    torch.manual_seed(0)
    p = DiffusionPolicyBackbone().build(TINY, obs_shapes=SHAPES, action_dim=2)
    w = windows(16, 0, 1)
    p.fit_normalizers(w.obs, w.action)
    return p


def frozen(p):
    """The policy as an edit holds it: only the editable weights take gradients."""
    editable = {id(x) for x in p.editable_parameters()}
    for x in p.parameters():
        x.requires_grad_(id(x) in editable)
    return p


def loss(p, batch, seed=0):
    return p.bc_loss(batch, generator=torch.Generator().manual_seed(seed))


def test_cached_features_give_the_same_loss_and_are_named_after_the_encoder(policy):
    p = frozen(policy)
    w = with_frozen_inputs(p, windows(6, 0, 2))
    added = sorted(set(w.obs) - {"image", "state"})
    assert len(added) == 1 and added[0].startswith(FROZEN) and added[0].endswith(".image")
    assert w.obs[added[0]].shape == (6, 2, 8)  # 4 keypoints x (x, y) per frame
    p.train()  # the edit's mode: the frozen encoder takes the centre crop, as the cache did
    cached, plain = w.batch(torch.arange(6)), windows(6, 0, 2).batch(torch.arange(6))
    torch.testing.assert_close(loss(p, cached), loss(p, plain), rtol=1e-5, atol=1e-6)
    # it is read: features that differ from the encoder's change the loss
    wrong = {**cached["obs"], added[0]: torch.zeros_like(cached["obs"][added[0]])}
    assert not torch.allclose(loss(p, {**cached, "obs": wrong}), loss(p, plain))
    # a state-only policy has nothing to cache and the windows come back as they were
    q = DiffusionPolicyBackbone().build({**TINY, "image_keys": []}, obs_shapes=SHAPES, action_dim=2)
    w2 = windows(3, 0, 3)
    assert q.frozen_inputs(w2.batch(torch.arange(3))["obs"]) == {} and with_frozen_inputs(q, w2) is w2


def test_a_cache_that_no_longer_matches_the_encoder_is_not_read(policy):
    p = frozen(policy)
    w = with_frozen_inputs(p, windows(4, 0, 2))
    key = next(k for k in w.obs if k.startswith(FROZEN))
    b = w.batch(torch.arange(4))
    garbage = {**b, "obs": {**b["obs"], key: torch.full_like(b["obs"][key], 7.0)}}
    plain = windows(4, 0, 2).batch(torch.arange(4))
    p.eval()
    assert not torch.allclose(loss(p, garbage), loss(p, plain))  # matching: read
    # gradients into the encoder (trainable, grad on): computed, never read from a cache
    for x in p.image_encoder.parameters():
        x.requires_grad_(True)
    torch.testing.assert_close(loss(p, garbage), loss(p, plain))
    for x in p.image_encoder.parameters():
        x.requires_grad_(False)
    # the encoder's weights changed in place (as an optimiser does): the digest differs, the entry is ignored
    with torch.no_grad():
        next(p.image_encoder.parameters()).add_(0.01)
    assert not p.frozen_inputs(plain["obs"]).keys() & {key}
    torch.testing.assert_close(loss(p, garbage), loss(p, plain))
    # a copy with the same weights (the edit's frozen base) reads it
    q = copy.deepcopy(p)
    assert q.frozen_inputs(plain["obs"]).keys() == p.frozen_inputs(plain["obs"]).keys()


def test_an_edit_with_the_cache_ends_where_the_uncached_edit_does(policy, monkeypatch):
    p = frozen(policy)
    torch.manual_seed(1)
    from more_framework.method.classifier import ModeClassifier
    fx = DPActionReconstruction()
    dim = fx.features(p, windows(2, 0, 0).batch(torch.arange(2)), generator=torch.Generator().manual_seed(0)).shape[1]
    clf = ModeClassifier(dim, 2, hidden=16, blocks=1)
    s = EditSettings(gamma=0.01, steps=4, val_every=2, batch_size=8, anchor=1.0)
    args = (fx, clf, windows(24, 0, 4), windows(24, 1, 5), windows(8, 0, 6), windows(8, 1, 7), target_mask([0], 2), s)
    from more_plugins.diffusion_policy.vision import RgbEncoder

    frames = []
    original = RgbEncoder.forward
    monkeypatch.setattr(RgbEncoder, "forward", lambda self, x: frames.append(len(x)) or original(self, x))
    cached = run_edit(p, *args, seed=0)
    # the encoder ran once per window and frame (24 + 24 training, 8 + 8 held-out windows, 2 frames), never in a step
    assert sum(frames) == (24 + 24 + 8 + 8) * 2, frames
    monkeypatch.setattr(type(p), "frozen_inputs", lambda self, obs: {})
    frames.clear()
    plain = run_edit(p, *args, seed=0)
    assert sum(frames) > 3 * (24 + 24 + 8 + 8) * 2  # recomputed in every step, held-out check and anchor
    assert cached.best_step == plain.best_step
    for (name, a), (_, b) in zip(cached.policy.model.state_dict().items(), plain.policy.model.state_dict().items()):
        torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-6, msg=name)
    # the edited policy has no trace of the cache: its deployment call reads images as before
    obs = windows(2, 0, 9).batch(torch.arange(2))["obs"]
    assert cached.policy.predict_action_chunk(obs, generator=torch.Generator().manual_seed(0)).shape == (2, 4, 2)


def test_the_contract_checks_the_cache(policy):
    backbone, fx = DiffusionPolicyBackbone(), DPActionReconstruction()
    batch = windows_batch(windows(4, 0, 3), 2)
    rep = check_contract(None, backbone, fx, policy, batch=batch)
    assert any("frozen_inputs -> ['frozen." in c and "the same loss" in c for c in rep.checks)

    class Stale(type(policy)):
        """Caches something the loss then reads but that is not what the encoder computes."""

        def frozen_inputs(self, obs):
            return {k: v + 1.0 for k, v in super().frozen_inputs(obs).items()}

    bad = Stale(policy.config)
    bad.load_state_dict(policy.state_dict())
    with pytest.raises(ContractError, match="frozen_inputs"):
        check_contract(None, backbone, fx, bad, batch=batch)


def test_the_classifier_features_read_the_encoder_once_per_window(policy, monkeypatch):
    """Several feature draws per window (diffusion steps and noise) share one pass of the frozen encoder."""
    from types import SimpleNamespace

    from more_framework.data.editing import EditingData
    from more_framework.method.more import fit_mode_classifier
    from more_plugins.diffusion_policy.vision import RgbEncoder

    def both(seed):
        a, b = windows(6, 0, seed), windows(6, 1, seed + 1)
        return Windows({k: torch.cat([a.obs[k], b.obs[k]]) for k in a.obs}, torch.cat([a.action, b.action]),
                       torch.arange(12), torch.arange(12), torch.cat([a.mode, b.mode]))

    data = EditingData([], [], ["left", "right"], [], [], both(10), both(20), {}, "")
    cfg = SimpleNamespace(feature_draws=3, hidden=8, blocks=1, lr=1e-3, weight_decay=0.0, batch_size=8,
                          max_epochs=1, patience=1)
    frames = []
    original = RgbEncoder.forward
    monkeypatch.setattr(RgbEncoder, "forward", lambda self, x: frames.append(len(x)) or original(self, x))
    fit_mode_classifier(DPActionReconstruction(), policy, data, cfg, seed=0)
    assert sum(frames) == (12 + 12) * 2  # every window's 2 frames once, not once per draw


def test_a_batchnorm_encoder_is_not_cached_and_a_one_level_unet_passes_the_contract():
    """A BatchNorm encoder's train-mode output depends on the batch: nothing to cache. A UNet with one level has
    no up path: its empty group is reported, not a contract failure."""
    torch.manual_seed(0)
    p = DiffusionPolicyBackbone().build({**TINY, "use_group_norm": False}, obs_shapes=SHAPES, action_dim=2)
    w = windows(4, 0, 1)
    p.fit_normalizers(w.obs, w.action)
    assert p.frozen_inputs(w.batch(torch.arange(4))["obs"]) == {} and with_frozen_inputs(p, w) is w
    q = DiffusionPolicyBackbone().build({**TINY, "down_dims": [8]}, obs_shapes=SHAPES, action_dim=2)
    q.fit_normalizers(w.obs, w.action)
    rep = check_contract(None, DiffusionPolicyBackbone(), DPActionReconstruction(), q, batch=windows_batch(w, 2))
    assert any("parameter groups" in c and "up empty in this configuration" in c for c in rep.checks)
