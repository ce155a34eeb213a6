"""The baselines: CPL's loss (with the conservative bias) and surrogate, DynaGuide's guidance on a tiny problem
(DDIM on a Diffusion Policy, Euler flow matching on a tiny π0.5)."""

import copy
import math

import pytest
import torch
from test_more_synthetic import H, make_windows, up_fraction
from test_pi05 import make_obs, randomize
from torch import nn

from more_plugins.methods.cpl import cpl_loss, relative_log_likelihood
from more_plugins.methods.dynaguide import DynaGuidePolicy, DynamicsModel, FlowDynaGuidePolicy, guidance_metric
from more_plugins.pi05.config import Pi05Config
from more_plugins.pi05.policy import Pi05Policy


def test_cpl_loss_hand_computed_with_bias():
    sp, sn = torch.tensor([1.5, -0.2]), torch.tensor([0.5, 0.7])
    for lam in (1.0, 0.5):
        expected = [-math.log(math.exp(a) / (math.exp(a) + math.exp(lam * b))) for a, b in zip(sp.tolist(),
                                                                                             sn.tolist())]
        assert cpl_loss(sp, sn, lam).tolist() == pytest.approx(expected, rel=1e-6)
    # the conservative bias lambda < 1 weighs the dispreferred segment less
    assert cpl_loss(torch.tensor(0.0), torch.tensor(2.0), 0.5) < cpl_loss(torch.tensor(0.0), torch.tensor(2.0), 1.0)


@pytest.fixture(scope="module")
def bimodal(bimodal_policy):
    return bimodal_policy


def test_surrogate_is_relative_to_reference_at_shared_noise(bimodal):
    w = make_windows(16, 3)
    b = w.batch(torch.arange(16))
    g = torch.Generator().manual_seed(0)
    # identical weights: log pi_theta - log pi_ref is exactly zero (same diffusion step and noise for both)
    assert torch.all(relative_log_likelihood(bimodal, bimodal, b, g) == 0)
    other = copy.deepcopy(bimodal)
    with torch.no_grad():
        other.model.final_conv[1].bias.add_(0.05)
    state = torch.Generator().manual_seed(1).get_state()
    g1 = torch.Generator(); g1.set_state(state)
    lp = relative_log_likelihood(other, bimodal, b, g1)
    # by hand: replay the same draws explicitly
    g2 = torch.Generator(); g2.set_state(state)
    noise = torch.randn(b["action"].shape, generator=g2)
    t = torch.randint(0, 100, (16,), generator=g2)
    e_pol = other.bc_loss(b, timesteps=t, noise=noise)
    e_ref = bimodal.bc_loss(b, timesteps=t, noise=noise)
    assert torch.allclose(lp, -(e_pol - e_ref) * H, atol=1e-5)
    # the caller's generator moved on past the shared draws
    assert not torch.equal(g1.get_state(), state)


def test_guidance_metric_prefers_positive_examples():
    pos, neg = torch.tensor([[1.0]]), torch.tensor([[-1.0]])
    m = guidance_metric(torch.tensor([[0.9], [-0.9]]), pos, neg, alpha=0.5)
    assert m[0] > 0 > m[1]


def test_dynaguide_guidance_steers_sampling_toward_the_desired_outcome(bimodal):
    # dynamics model: predicts the "final state" (+1 after an up chunk, -1 after a down chunk) from noisy actions
    torch.manual_seed(0)
    w = make_windows(2048, 4)
    cond = bimodal.condition(w.obs)
    x0 = bimodal.action_normalizer.normalize(w.action)
    y = (1 - 2 * w.mode).float().view(-1, 1)
    dyn = DynamicsModel(cond.shape[1], x0[0].numel(), 1, hidden=64, layers=2)
    opt = torch.optim.Adam(dyn.parameters(), 3e-3)
    g = torch.Generator().manual_seed(0)
    for _ in range(300):
        i = torch.randint(0, len(w), (256,), generator=g)
        t = torch.randint(0, 100, (256,), generator=g)
        xt = bimodal.noise_scheduler.add_noise(x0[i], torch.randn(x0[i].shape, generator=g), t)
        loss = ((dyn(cond[i], xt) - y[i]) ** 2).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
    dyn.eval()
    unguided = up_fraction(bimodal)
    for desired, sign in (("up", 1.0), ("down", -1.0)):
        steered = DynaGuidePolicy(bimodal, dyn, pos=torch.tensor([[sign]]), neg=torch.tensor([[-sign]]),
                                  scale=3.0, alpha=0.5, iterations=2)
        frac = up_fraction(steered)
        achieved = frac if desired == "up" else 1 - frac
        assert achieved > max(0.8, (unguided if desired == "up" else 1 - unguided) + 0.2)
    # guidance changes inference only: the wrapped policy's weights are untouched, and it costs more: the guided
    # sampler runs the denoiser several times per step (counted calls, not a timing)
    assert steered.editable_parameters() == []
    calls = []
    hook = bimodal.model.register_forward_hook(lambda *_: calls.append(1))
    try:
        obs = {k: v[:1] for k, v in w.obs.items()}
        bimodal.predict_action_chunk(obs)
        base_calls = len(calls)
        steered.predict_action_chunk(obs)
    finally:
        hook.remove()
    assert base_calls == bimodal.config.num_inference_steps and len(calls) - base_calls >= 2 * base_calls


class _FirstActionMean(nn.Module):
    """Stand-in dynamics model: the predicted outcome is the chunk's mean first action (normalised)."""

    def forward(self, cond, action):
        assert cond.shape == (action.shape[0], Pi05Config.tiny().width)  # the mean prefix feature
        return action[..., 0].mean(dim=1, keepdim=True)


def test_flow_dynaguide_steers_pi05_sampling_toward_the_desired_outcome():
    torch.manual_seed(0)
    policy = randomize(Pi05Policy(Pi05Config.tiny())).eval()
    c = policy.config
    obs = make_obs(b=6)
    noise = torch.randn(6, c.chunk_size, c.max_action_dim, generator=torch.Generator().manual_seed(1))
    up, down = torch.tensor([[1.0]]), torch.tensor([[-1.0]])

    def sample(pos, neg, scale, iterations):
        steered = FlowDynaGuidePolicy(policy, _FirstActionMean(), pos, neg, scale, alpha=0.5, iterations=iterations)
        a = steered.sample_actions(obs, generator=torch.Generator().manual_seed(2), noise=noise)
        return policy.action_normalizer.normalize(a)[..., 0].mean(dim=1)

    # without guidance (scale 0, one iteration) it is exactly the base policy's Euler sampler on the same noise
    plain = sample(up, down, 0.0, 1)
    base = policy.action_normalizer.normalize(policy.sample_actions(obs, noise=noise))[..., 0].mean(dim=1)
    torch.testing.assert_close(plain, base, atol=1e-5, rtol=1e-5)
    # guidance brings every sample's outcome to the desired example (+1 or -1), wherever the unguided one was
    toward_up, toward_down = sample(up, down, 10.0, 2), sample(down, up, 10.0, 2)
    assert plain.min() < -0.5 and plain.max() > 0.5  # the unguided outcomes spread over both signs
    assert torch.all(toward_up > 0.8) and torch.all(toward_down < -0.8)
