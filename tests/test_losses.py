"""MoRE's losses against hand-computed values (paper Eq. 4, 5 and appendix A.2)."""

import math

import pytest
import torch

from more_framework.method.losses import more_objective, source_gate, subset_redirect_loss, target_mask


def test_subset_loss_hand_computed():
    z = torch.tensor([[1.0, 2.0, 0.5, -1.0]])
    S = target_mask([0, 2], 4)
    e = [math.exp(v) for v in (1.0, 2.0, 0.5, -1.0)]
    expected = -math.log((e[0] + e[2]) / sum(e))
    assert subset_redirect_loss(z, S).item() == pytest.approx(expected, rel=1e-6)


def test_single_target_reduces_to_cross_entropy():
    torch.manual_seed(0)
    z = torch.randn(64, 3)
    for m in range(3):
        ce = torch.nn.functional.cross_entropy(z, torch.full((64,), m), reduction="none")
        assert torch.allclose(subset_redirect_loss(z, target_mask([m], 3)), ce, atol=1e-6)


def test_gradient_matches_appendix_formula():
    torch.manual_seed(1)
    z = torch.randn(8, 4, requires_grad=True)
    S = target_mask([1, 3], 4)
    subset_redirect_loss(z, S).sum().backward()
    p = torch.softmax(z.detach(), -1)
    pS = p[:, S].sum(-1, keepdim=True)
    expected = p - S.float() * p / pS  # dL/dz_j = p_j - 1[j in S] p_j / p_S
    assert torch.allclose(z.grad, expected, atol=1e-6)


def test_single_target_gradient_is_p_minus_onehot():
    z = torch.tensor([[0.3, -0.2, 1.1]], requires_grad=True)
    subset_redirect_loss(z, target_mask([2], 3)).sum().backward()
    p = torch.softmax(z.detach(), -1)
    assert torch.allclose(z.grad, p - torch.tensor([[0.0, 0.0, 1.0]]), atol=1e-6)


def test_gate_is_strict():
    # two modes; logits (0, 0) give p = 0.5 exactly: 0.5 < 0.5 is false, so the sample is not redirected
    z = torch.tensor([[0.0, 0.0], [0.0, 1.0], [1.0, 0.0]])
    src = torch.tensor([0, 0, 0])
    gate = source_gate(z, src, tau=0.5)
    assert gate.tolist() == [False, True, False]
    # tau = 1: every sample whose source probability is below 1 passes
    assert source_gate(z, src, tau=1.0).tolist() == [True, True, True]


def test_tau_one_disables_the_gate_exactly():
    """A source-mode probability that rounds to 1.0 in float32 still passes at tau = 1 ("no gate")."""
    z = torch.tensor([[40.0, 0.0], [0.0, 0.0]])
    src = torch.tensor([0, 0])
    assert torch.softmax(z, -1)[0, 0].item() == 1.0  # p < 1 would exclude it
    assert source_gate(z, src, tau=1.0).tolist() == [True, True]
    assert source_gate(z, src, tau=0.999).tolist() == [False, True]


def test_objective_averages_redirect_over_gated_samples_only():
    retain = torch.tensor([0.2, 0.4])
    red = torch.tensor([1.0, 3.0, 100.0])
    gate = torch.tensor([True, True, False])
    terms = more_objective(retain, red, gate, gamma=0.5)
    assert terms.retain.item() == pytest.approx(0.3)
    assert terms.redirect.item() == pytest.approx(2.0)
    assert terms.total.item() == pytest.approx(0.3 + 0.5 * 2.0)
    assert terms.n_redirected == 2


def test_objective_with_empty_gate_is_retain():
    terms = more_objective(torch.tensor([0.5]), torch.tensor([7.0]), torch.tensor([False]), gamma=1.0)
    assert terms.total.item() == pytest.approx(0.5)
    assert terms.redirect.item() == 0.0


def test_gated_out_samples_get_no_gradient():
    z = torch.tensor([[2.0, 0.0], [0.0, 2.0]], requires_grad=True)  # sample 0: source mode 0 confident
    src = torch.tensor([0, 0])
    gate = source_gate(z, src, tau=0.5)
    red = subset_redirect_loss(z, target_mask([1], 2))
    more_objective(None, red, gate, gamma=1.0).total.backward()
    assert torch.all(z.grad[0] == 0)
    assert torch.any(z.grad[1] != 0)
