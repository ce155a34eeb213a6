"""The rule `more tune` chooses the edit's settings by, from held-out editing data only.

Fixed before any candidate is run (docs/method.md, "Choosing gamma and the anchor"):

1. **Redirect enough.** A candidate's redirect score R is the share of held-out undesired-mode windows that the
   frozen classifier places in the desired set under the edited policy, averaged over targets and training seeds;
   R0 is the base policy's. Eligible are the candidates with ``R >= R0 + share * (max R - R0)``: at least
   ``share`` (0.9) of the largest redirect any candidate of the grid reaches. (``more tune --score initial`` takes
   R instead from the sampled chunks at the held-out episodes' initial states: the offline estimate that tracked
   closed-loop SR, docs/evaluation.md. The rule is the same.)
2. **Keep the most competence.** Among them, the lowest competence proxy C: the held-out retain loss (the
   backbone's BC loss on held-out desired-mode windows) of the edited policy over the base's, averaged alike.
3. A tie goes to the candidate listed first in the grid.

The simulator is never used: nothing here sees an evaluation or a wider-start rollout.
"""

from __future__ import annotations

from dataclasses import dataclass

#: the default share of the grid's largest redirect a candidate must reach
SHARE = 0.9


@dataclass(frozen=True)
class Choice:
    index: int
    threshold: float
    eligible: tuple[int, ...]
    redirect_base: float


def _mean(xs: list[float]) -> float:
    if not xs:
        raise ValueError("a candidate has no held-out scores (no held-out windows of that kind)")
    return sum(xs) / len(xs)


def summarise_candidate(scores: list[dict]) -> dict:
    """A candidate's R, C and R0 from its per-(target, seed) held-out scores."""
    return {"redirected": _mean([s["redirected"] for s in scores if s["redirected"] is not None]),
            "retain_ratio": _mean([s["retain_ratio"] for s in scores if s["retain_ratio"] is not None]),
            "redirected_base": _mean([s["redirected_base"] for s in scores if s["redirected_base"] is not None])}


def choose(summaries: list[dict], share: float = SHARE) -> Choice:
    """Apply the rule to the candidates' summaries (:func:`summarise_candidate`), in grid order."""
    if not summaries:
        raise ValueError("no candidates to choose from")
    if not 0 < share <= 1:
        raise ValueError(f"share must be in (0, 1], got {share}")
    r0 = _mean([s["redirected_base"] for s in summaries])
    best_r = max(s["redirected"] for s in summaries)
    # where no candidate redirects more than the base does, the share of the way is undefined: the largest counts
    threshold = min(r0 + share * (best_r - r0), best_r)
    eligible = tuple(i for i, s in enumerate(summaries) if s["redirected"] >= threshold - 1e-12)
    index = min(eligible, key=lambda i: (summaries[i]["retain_ratio"], i))
    return Choice(index, threshold, eligible, r0)
