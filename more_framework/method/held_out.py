"""What an edit did, measured on the held-out editing windows only (no simulator).

* **redirected**: the share of held-out *undesired*-mode windows whose frozen-classifier probability of the
  desired set S is at least one half, on features recomputed under the policy (the redirect term's own view);
* **kept**: the same share on held-out *desired*-mode windows (an edit should leave them in S);
* **retain loss**: the backbone's BC loss on the held-out desired-mode windows, and its ratio to the base
  policy's: the competence proxy (how far the edit moved the policy away from the demonstrations it must keep).

Base and edited policy see the same noise and diffusion steps (one generator, re-seeded per policy), averaged over
``draws`` draws, so the differences are the weights' alone.
"""

from __future__ import annotations

import torch

from ..data.editing import EditingData
from ..plugin_api.interfaces import FeatureExtractor, Policy
from .losses import target_mask


@torch.no_grad()
def _scores(policy: Policy, extractor: FeatureExtractor, classifier: torch.nn.Module, des, und,
            in_target: torch.Tensor, seed: int, draws: int) -> dict:
    was_training = policy.training
    policy.eval()
    gen = torch.Generator().manual_seed(seed)
    redirected, kept, retain = [], [], []
    where = next(iter(classifier.parameters())).device  # the classifier stays where it was trained
    vdes = des.batch(torch.arange(len(des))) if len(des) else None
    vund = und.batch(torch.arange(len(und))) if len(und) else None

    def share_in_s(batch) -> float:
        p = torch.softmax(classifier(extractor.features(policy, batch, generator=gen).float().to(where)), dim=-1)
        return float((p[:, in_target.to(where)].sum(-1) >= 0.5).float().mean())

    try:
        for _ in range(draws):
            if vund is not None:
                redirected.append(share_in_s(vund))
            if vdes is not None:
                kept.append(share_in_s(vdes))
                retain.append(float(policy.bc_loss(vdes, generator=gen).float().mean()))
    finally:
        policy.train(was_training)

    def mean(xs):
        return sum(xs) / len(xs) if xs else None

    return {"redirected": mean(redirected), "kept": mean(kept), "retain_loss": mean(retain)}


def held_out_scores(policy: Policy, base: Policy, extractor: FeatureExtractor, classifier: torch.nn.Module,
                    data: EditingData, target: tuple[str, ...], seed: int = 0, draws: int = 4) -> dict:
    """The held-out scores of ``policy`` (edited toward ``target``) beside those of ``base``, with the same noise:
    ``{"redirected", "kept", "retain_loss", "redirected_base", "kept_base", "retain_loss_base", "retain_ratio",
    "undesired_windows", "desired_windows"}`` (None where a split has no windows)."""
    if draws < 1:
        raise ValueError(f"draws must be at least 1, got {draws}")
    des, und = data.split_by_target(target, "val")
    in_target = target_mask([data.modes.index(m) for m in target], len(data.modes))
    classifier.eval()
    edited = _scores(policy, extractor, classifier, des, und, in_target, seed, draws)
    ref = _scores(base, extractor, classifier, des, und, in_target, seed, draws)
    ratio = (edited["retain_loss"] / ref["retain_loss"]
             if edited["retain_loss"] is not None and ref["retain_loss"] else None)
    return {**edited, **{f"{k}_base": v for k, v in ref.items()}, "retain_ratio": ratio,
            "undesired_windows": len(und), "desired_windows": len(des)}
