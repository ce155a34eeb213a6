"""MoRE's losses (paper Sec. 3.2-3.3 and appendix A.2).

* subset redirect loss  ``L_red = -log sum_{i in S} softmax(z)_i``  (cross-entropy when ``|S| = 1``);
* source-mode gate      ``M = { x : softmax(z)_{m(x)} < tau }``  (strict), evaluated on the current policy's
  features and used only to select samples; ``tau >= 1`` is "no gate" (every undesired sample);
* objective             ``L = E_{D_des}[L_BC] + gamma * E_{D_undes ∩ M}[L_red]``.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch


def target_mask(target_indices, num_modes: int, device=None) -> torch.Tensor:
    """Boolean ``(K,)`` mask of the desired set S."""
    m = torch.zeros(num_modes, dtype=torch.bool, device=device)
    m[list(target_indices)] = True
    return m


def subset_redirect_loss(logits: torch.Tensor, in_target: torch.Tensor) -> torch.Tensor:
    """Per-sample ``-log(sum_{i in S} exp z_i / sum_j exp z_j)``, computed stably as
    ``logsumexp(z) - logsumexp(z_S)``. ``in_target`` is the ``(K,)`` boolean mask of S."""
    if not in_target.any():
        raise ValueError("the desired set S is empty")
    masked = logits.masked_fill(~in_target.to(logits.device), float("-inf"))
    return torch.logsumexp(logits, dim=-1) - torch.logsumexp(masked, dim=-1)


def source_gate(logits: torch.Tensor, source: torch.Tensor, tau: float) -> torch.Tensor:
    """``softmax(z)[source] < tau`` per sample (strict), without gradient. ``tau >= 1`` disables the gate
    exactly: every sample passes, also those whose float32 probability rounds to 1.0."""
    if tau >= 1:
        return torch.ones(source.shape[0], dtype=torch.bool, device=logits.device)
    with torch.no_grad():
        p = torch.softmax(logits, dim=-1).gather(-1, source.to(logits.device).view(-1, 1)).squeeze(-1)
        return p < tau


@dataclass
class ObjectiveTerms:
    total: torch.Tensor
    retain: torch.Tensor
    redirect: torch.Tensor
    gate_fraction: float
    n_redirected: int
    #: the anchor to the base policy on desired samples (``edit.anchor``; zero when off), included in ``total``
    anchor: torch.Tensor | None = None


def more_objective(retain_per_sample: torch.Tensor | None, redirect_per_sample: torch.Tensor | None,
                   gate: torch.Tensor | None, gamma: float) -> ObjectiveTerms:
    """Combine the terms: the retain mean over desired samples, plus gamma times the redirect mean over the
    *gated* undesired samples (zero when the gate selects none). Either term may be absent (ablations)."""
    zero = None
    ref = retain_per_sample if retain_per_sample is not None else redirect_per_sample
    zero = ref.new_zeros(())
    retain = retain_per_sample.mean() if retain_per_sample is not None else zero
    if redirect_per_sample is not None:
        g = gate.to(redirect_per_sample.dtype)
        n = int(gate.sum())
        redirect = (redirect_per_sample * g).sum() / max(n, 1)
        frac = float(gate.float().mean()) if gate.numel() else 0.0
    else:
        redirect, n, frac = zero, 0, 0.0
    return ObjectiveTerms(retain + gamma * redirect, retain, redirect, frac, n)
