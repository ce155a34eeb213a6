"""MoRE on a problem small enough to check exactly: a Diffusion Policy that draws one of two action chunks
(up or down) with equal probability is edited toward one of them, through the real classifier and gated edit."""

import copy

import pytest
import torch

from more_framework.data.windows import Windows
from more_framework.method.classifier import train_classifier
from more_framework.method.edit import EditSettings, run_edit
from more_framework.method.losses import target_mask
from more_framework.method.more import cache_features
from more_plugins.diffusion_policy.backbone import DiffusionPolicyBackbone
from more_plugins.diffusion_policy.features import DPActionReconstruction

H = 8


def make_windows(n, seed):
    g = torch.Generator().manual_seed(seed)
    obs = torch.rand(n, 2, 2, generator=g) * 2 - 1
    mode = torch.randint(0, 2, (n,), generator=g)
    ramp = torch.linspace(0, 1, H).view(1, H, 1)
    sign = (1 - 2 * mode).float().view(-1, 1, 1)  # mode 0: up, mode 1: down
    action = sign * ramp + 0.02 * torch.randn(n, H, 1, generator=g)
    return Windows({"state": obs}, action, torch.arange(n), torch.zeros(n, dtype=torch.long), mode)


def up_fraction(policy, n=256, seed=0):
    obs = {"state": torch.rand(n, 2, 2, generator=torch.Generator().manual_seed(seed)) * 2 - 1}
    a = policy.sample_actions(obs, generator=torch.Generator().manual_seed(seed))
    return float((a[:, -1, 0] > 0).float().mean())


def train_bimodal_policy():
    torch.manual_seed(0)
    pol = DiffusionPolicyBackbone().build(
        {"down_dims": [16, 32], "diffusion_step_embed_dim": 16, "n_groups": 4, "horizon": H, "n_action_steps": 4},
        obs_shapes={"state": (2,)}, action_dim=1)
    w = make_windows(2048, 0)
    pol.fit_normalizers(w.obs, w.action)
    opt = torch.optim.AdamW(pol.parameters(), 3e-3)
    g = torch.Generator().manual_seed(0)
    for _ in range(600):
        loss = pol.bc_loss(w.batch(torch.randint(0, len(w), (128,), generator=g)), generator=g).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
    pol.eval()
    return pol


def test_base_policy_is_mixed_mode(bimodal_policy):
    assert 0.3 < up_fraction(bimodal_policy) < 0.7


@pytest.mark.parametrize("target, retain", [(0, True), (1, True), (1, False)])
def test_more_edit_redirects_toward_the_target_mode(bimodal_policy, target, retain):
    """Full MoRE, and the redirect term alone (no imitation of the target mode at all): the frozen classifier's
    gradient through x0-hat is what moves the policy."""
    fx = DPActionReconstruction()
    tr, va = make_windows(1024, 1), make_windows(256, 2)
    x, y = cache_features(fx, bimodal_policy, tr, draws=2, seed=0)
    xv, yv = cache_features(fx, bimodal_policy, va, draws=2, seed=1)
    clf = train_classifier(x, y, xv, yv, 2, max_epochs=15, seed=0)
    assert clf.val_accuracy > 0.7  # the features carry the mode

    def part(w, des):
        return w.subset(w.mode == target if des else w.mode != target)

    s = EditSettings(gamma=0.05, tau=0.5, steps=120, lr=1e-3, batch_size=128, val_every=20, retain=retain)
    res = run_edit(bimodal_policy, fx, clf.classifier, part(tr, True), part(tr, False), part(va, True),
                   part(va, False), target_mask([target], 2), s, seed=0)
    frac = up_fraction(res.policy)
    achieved = frac if target == 0 else 1 - frac
    assert achieved > 0.85
    # zero added inference cost: the edited policy is the same modules with the same tensors' shapes
    base_sd, ed_sd = bimodal_policy.state_dict(), res.policy.state_dict()
    assert base_sd.keys() == ed_sd.keys()
    assert all(base_sd[k].shape == ed_sd[k].shape for k in base_sd)
    assert type(res.policy) is type(bimodal_policy)
    # the base policy itself is untouched
    assert 0.3 < up_fraction(bimodal_policy) < 0.7


def test_the_anchor_keeps_desired_mode_predictions_near_the_base_and_trades_off_the_redirect(bimodal_policy):
    """edit.anchor (beyond the paper): with weight 1 the edit still moves the policy to the target mode and its noise
    predictions on desired-mode samples stay nearer the base policy's than without it. The anchor compares the two
    at the same noised chunk, and where the noise is high the base predicts the mixture of both modes (the state
    does not say which): a heavy anchor (10) pulls against the redirect and leaves the edit short of the target."""
    fx = DPActionReconstruction()
    tr, va = make_windows(1024, 1), make_windows(256, 2)
    x, y = cache_features(fx, bimodal_policy, tr, draws=2, seed=0)
    xv, yv = cache_features(fx, bimodal_policy, va, draws=2, seed=1)
    clf = train_classifier(x, y, xv, yv, 2, max_epochs=15, seed=0)
    des = lambda w: w.subset(w.mode == 0)  # noqa: E731
    und = lambda w: w.subset(w.mode != 0)  # noqa: E731
    drift, up = {}, {}
    for anchor in (0.0, 1.0, 10.0):
        s = EditSettings(gamma=0.05, tau=0.5, steps=120, lr=1e-3, batch_size=128, val_every=20, anchor=anchor)
        res = run_edit(bimodal_policy, fx, clf.classifier, des(tr), und(tr), des(va), und(va), target_mask([0], 2),
                       s, seed=0)
        up[anchor] = up_fraction(res.policy)
        keys = set(res.history[-1])
        assert ("anchor" in keys and "val_anchor" in keys) == bool(anchor)
        if anchor:
            assert res.history[0]["val_anchor"] == pytest.approx(0.0, abs=1e-12)  # step 0 is the base itself
        v = des(va).batch(torch.arange(len(des(va))))
        with torch.no_grad():
            drift[anchor] = float(res.policy.anchor_loss(v, bimodal_policy,
                                                         generator=torch.Generator().manual_seed(5)).mean())
    assert up[0.0] > 0.85 and up[1.0] > 0.85 and drift[1.0] < drift[0.0]
    assert up[10.0] < up[1.0]


def shifted_windows(n, seed, offset):
    """Mode-0 (up) windows of the toy at states the editing data never has (``offset`` added to every state)."""
    w = make_windows(n, seed)
    w = w.subset(w.mode == 0)
    return Windows({"state": w.obs["state"] + offset}, w.action, w.episode, w.step, w.mode)


def test_anchor_windows_keep_the_policy_near_the_base_where_they_are(bimodal_policy):
    """edit.anchor_rollouts: the anchor computed on windows at other states (as the base's rollouts from wider
    starts give) keeps the edited policy's predictions there nearer the base's than the anchor on the editing
    data's desired windows does, and the edit still reaches the target mode on the editing data's states."""
    fx = DPActionReconstruction()
    tr, va = make_windows(1024, 1), make_windows(256, 2)
    x, y = cache_features(fx, bimodal_policy, tr, draws=2, seed=0)
    xv, yv = cache_features(fx, bimodal_policy, va, draws=2, seed=1)
    clf = train_classifier(x, y, xv, yv, 2, max_epochs=15, seed=0)
    des = lambda w: w.subset(w.mode == 0)  # noqa: E731
    und = lambda w: w.subset(w.mode != 0)  # noqa: E731
    a_tr, a_va, probe = shifted_windows(1024, 3, 1.5), shifted_windows(256, 4, 1.5), shifted_windows(256, 5, 1.5)
    s = EditSettings(gamma=0.05, tau=0.5, steps=120, lr=1e-3, batch_size=128, val_every=20, anchor=1.0)
    drift, up = {}, {}
    for name, aw in (("demos", None), ("shifted", (a_tr, a_va))):
        res = run_edit(bimodal_policy, fx, clf.classifier, des(tr), und(tr), des(va), und(va), target_mask([0], 2),
                       s, seed=0, anchor_windows=aw)
        up[name] = up_fraction(res.policy)
        with torch.no_grad():
            drift[name] = float(res.policy.anchor_loss(probe.batch(torch.arange(len(probe))), bimodal_policy,
                                                       generator=torch.Generator().manual_seed(5)).mean())
    assert up["shifted"] > 0.85
    assert drift["shifted"] < 0.5 * drift["demos"]
    with pytest.raises(ValueError, match="anchor windows need edit.anchor"):
        run_edit(bimodal_policy, fx, clf.classifier, des(tr), und(tr), des(va), und(va), target_mask([0], 2),
                 EditSettings(steps=2, anchor=0.0), seed=0, anchor_windows=(a_tr, a_va))


def test_interpolation_returns_the_point_between_base_and_edit_and_reports_its_held_out_terms(bimodal_policy):
    """edit.interpolate (beyond the paper): the returned weights lie on the line from the base to the kept
    checkpoint at the given factor, exactly; the held-out terms are measured at those weights; the inference
    modules are the base's."""
    fx = DPActionReconstruction()
    tr, va = make_windows(1024, 1), make_windows(256, 2)
    x, y = cache_features(fx, bimodal_policy, tr, draws=2, seed=0)
    xv, yv = cache_features(fx, bimodal_policy, va, draws=2, seed=1)
    clf = train_classifier(x, y, xv, yv, 2, max_epochs=15, seed=0)
    des = lambda w: w.subset(w.mode == 0)  # noqa: E731
    und = lambda w: w.subset(w.mode != 0)  # noqa: E731
    res = {}
    for factor in (None, 0.5, (0.25, 0.5, 1.0)):
        s = EditSettings(gamma=0.05, tau=0.5, steps=60, lr=1e-3, batch_size=128, val_every=20, interpolate=factor)
        res[factor] = run_edit(bimodal_policy, fx, clf.classifier, des(tr), und(tr), des(va), und(va),
                               target_mask([0], 2), s, seed=0)
    full, half = res[None], res[0.5]
    assert full.interpolated is None and half.interpolated["factor"] == 0.5
    assert half.best_step == full.best_step  # the same edit (same seed), interpolated afterwards
    b, e, h = (dict(p.named_parameters()) for p in (bimodal_policy, full.policy, half.policy))
    assert b.keys() == h.keys()
    moved = [k for k in b if not torch.equal(b[k], e[k])]
    assert moved
    for k in b:
        torch.testing.assert_close(h[k], (b[k] + e[k]) / 2, rtol=0, atol=1e-6)
    # the held-out redirect term at the midpoint lies between the base's (step 0) and the kept checkpoint's
    kept = next(r for r in full.history if r["step"] == full.best_step)
    lo, hi = sorted((kept["val_redirect"], full.history[0]["val_redirect"]))
    assert lo < half.interpolated["val_redirect"] < hi
    # a list of factors: each tried from the kept checkpoint with the edit's held-out noise, the lowest held-out
    # editing loss kept, and the weights are that factor's
    auto = res[(0.25, 0.5, 1.0)]
    tried = auto.interpolated["tried"]
    assert [t["factor"] for t in tried] == [0.25, 0.5, 1.0]
    assert auto.interpolated["factor"] == min(tried, key=lambda t: t["val_loss"])["factor"]
    assert tried[1]["val_loss"] == pytest.approx(half.interpolated["val_loss"], rel=1e-6)
    assert tried[2]["val_loss"] == pytest.approx(kept["val_loss"], rel=1e-5)  # factor 1: the kept checkpoint
    a = dict(auto.policy.named_parameters())
    for k in b:
        torch.testing.assert_close(a[k], b[k].lerp(e[k], auto.interpolated["factor"]), rtol=0, atol=1e-6)
    with pytest.raises(ValueError, match="interpolation factor"):
        from more_framework.method.edit import interpolate_weights
        interpolate_weights(half.policy, bimodal_policy, list(half.policy.parameters()), 1.5)


def test_interpolation_moves_changed_buffers_too():
    """A BatchNorm's running statistics that the edit changed (train mode) are interpolated with the weights;
    an integer buffer (the batch count) and unchanged buffers are left as they are."""
    from more_framework.method.edit import interpolate_weights

    torch.manual_seed(0)
    base = torch.nn.Sequential(torch.nn.Linear(3, 4), torch.nn.BatchNorm1d(4))
    edited = copy.deepcopy(base)
    edited.train()
    for _ in range(3):
        edited(torch.randn(16, 3) * 3 + 1)
    with torch.no_grad():
        edited[0].weight.add_(1.0)
    mid = copy.deepcopy(edited)
    interpolate_weights(mid, base, list(mid.parameters()), 0.25)
    b, e, m = (x.state_dict() for x in (base, edited, mid))
    assert not torch.equal(b["1.running_mean"], e["1.running_mean"])
    for k in ("0.weight", "1.running_mean", "1.running_var"):
        torch.testing.assert_close(m[k], b[k] + 0.25 * (e[k] - b[k]), rtol=0, atol=1e-6)
    assert m["1.num_batches_tracked"] == e["1.num_batches_tracked"] == 3
