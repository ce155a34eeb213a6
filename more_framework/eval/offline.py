"""Open-loop evaluation of an edit on the held-out editing episodes, for tasks without a simulator (a real robot).

Nothing here runs the policy in closed loop: these are estimates of what the edit did, on recorded observations.
Base and edited policy see the same observations, noise and diffusion steps (one generator, re-seeded per policy).

* **Sampled chunks.** For a policy that samples whole action chunks (``sample_actions``) with an extractor that
  takes a diffusion step (``timesteps``), the chunk sampled at each held-out window is classified by the frozen
  mode classifier at the lowest noise level (step 0): the mode distribution of what the policy would do there.
* **Window features.** Otherwise, and besides, the classifier's view of the window under the policy's weights
  (the extractor's features as the edit computes them, at random noise; MoRE's redirect term sees these).
* **Retain loss.** The backbone's BC loss on the held-out desired-mode windows, edited against base: the
  competence proxy. Its interval is a bootstrap over held-out episodes.

A window counts as "in S" when the classifier's probability of the desired set S is at least one half. Rates are
given over windows and over episodes (an episode counts when most of its windows are in S), each with its 95 %
Wilson interval; windows of one episode are not independent, so the episode interval is the honest one.
"""

from __future__ import annotations

import inspect

import numpy as np
import torch

from ..method.losses import target_mask
from .metrics import wilson_interval

#: windows per forward pass
CHUNK = 256
#: bootstrap resamples of the retain-loss ratio's interval
BOOTSTRAP = 2000


def samples_chunks(policy, extractor) -> bool:
    """Whether the policy's sampled chunks can be classified: it samples whole chunks and the extractor takes a
    diffusion step."""
    return callable(getattr(policy, "sample_actions", None)) and \
        "timesteps" in inspect.signature(extractor.features).parameters


def _rate(k: int, n: int) -> dict:
    lo, hi = wilson_interval(k, n)
    return {"k": int(k), "n": int(n), "rate": 100.0 * k / n if n else None, "ci95": [lo, hi] if n else None}


@torch.no_grad()
def _probs(policy, extractor, classifier, windows, seed: int, draws: int, sampled: bool) -> torch.Tensor:
    """``(N, K)`` classifier probabilities of every window under ``policy``: of its sampled chunk (one draw), or
    of the window's features averaged over ``draws``."""
    gen = torch.Generator().manual_seed(seed)
    where = next(iter(classifier.parameters())).device
    out = []
    for start in range(0, len(windows), CHUNK):
        batch = windows.batch(torch.arange(start, min(start + CHUNK, len(windows))))
        if sampled:
            chunk = policy.sample_actions(batch["obs"], generator=gen)
            b = {**batch, "action": chunk.float().cpu()}
            zero = torch.zeros(len(chunk), dtype=torch.long, device=policy.device)
            f = extractor.features(policy, b, generator=gen, timesteps=zero)
            out.append(torch.softmax(classifier(f.float().to(where)), dim=-1).cpu())
        else:
            p = sum(torch.softmax(classifier(extractor.features(policy, batch, generator=gen).float().to(where)),
                                  dim=-1).cpu() for _ in range(draws))
            out.append(p / draws)
    return torch.cat(out) if out else torch.zeros(0, 0)


@torch.no_grad()
def _retain(policy, windows, seed: int, draws: int) -> torch.Tensor:
    """Per-window BC loss ``(N,)``, averaged over ``draws`` noise draws."""
    gen = torch.Generator().manual_seed(seed)
    out = []
    for start in range(0, len(windows), CHUNK):
        batch = windows.batch(torch.arange(start, min(start + CHUNK, len(windows))))
        out.append(sum(policy.bc_loss(batch, generator=gen).float().cpu() for _ in range(draws)) / draws)
    return torch.cat(out) if out else torch.zeros(0)


def _side(policy, extractor, classifier, data, seed: int, draws: int, sampled: bool) -> dict:
    was = policy.training
    policy.eval()
    try:
        out = {"features": _probs(policy, extractor, classifier, data.val, seed, draws, False)}
        if sampled:
            out["sampled"] = _probs(policy, extractor, classifier, data.val, seed, draws, True)
        out["loss"] = _retain(policy, data.val, seed, draws)
    finally:
        policy.train(was)
    return out


def offline_scores(policy, base, extractor, classifier, data, target: tuple[str, ...], seed: int = 0,
                   draws: int = 2) -> dict:
    """The open-loop evaluation of ``policy`` (edited toward ``target``) beside ``base``: per view (``sampled``
    chunks where :func:`samples_chunks`, ``features`` always) the rate of undesired-mode windows and episodes put in
    S (``redirected``) and of desired-mode ones left in S (``kept``), for both policies; the retain loss; and per
    held-out episode its mode and the classifier's mean mode distribution under each policy."""
    classifier.eval()
    sampled = samples_chunks(policy, extractor) and samples_chunks(base, extractor)
    in_s = target_mask([data.modes.index(m) for m in target], len(data.modes))
    sides = {"edited": _side(policy, extractor, classifier, data, seed, draws, sampled),
             "base": _side(base, extractor, classifier, data, seed, draws, sampled)}
    val = data.val
    desired = torch.isin(val.mode, torch.tensor([data.modes.index(m) for m in target]))
    episodes = sorted(set(val.episode.tolist()))
    views = ["sampled", "features"] if sampled else ["features"]
    result: dict = {"views": views, "open_loop": True, "windows": len(val), "episodes": len(episodes)}
    for view in views:
        result[view] = {}
        for who, side in sides.items():
            ins = side[view][:, in_s].sum(-1) >= 0.5
            ep_in = {e: bool(ins[val.episode == e].float().mean() > 0.5) for e in episodes}
            ep_des = {e: bool(desired[val.episode == e][0]) for e in episodes}
            result[view][who] = {
                "redirected_windows": _rate(int(ins[~desired].sum()), int((~desired).sum())),
                "kept_windows": _rate(int(ins[desired].sum()), int(desired.sum())),
                "redirected_episodes": _rate(sum(ep_in[e] for e in episodes if not ep_des[e]),
                                             sum(not ep_des[e] for e in episodes)),
                "kept_episodes": _rate(sum(ep_in[e] for e in episodes if ep_des[e]), sum(ep_des.values())),
            }
    result["retain"] = _retain_summary(sides, val, desired, seed)
    result["per_episode"] = [_episode_row(e, sides, val, data, views) for e in episodes]
    return result


def _retain_summary(sides: dict, val, desired: torch.Tensor, seed: int) -> dict:
    eps = val.episode[desired].numpy()
    le, lb = sides["edited"]["loss"][desired].numpy(), sides["base"]["loss"][desired].numpy()
    if not len(eps):
        return {"edited": None, "base": None, "ratio": None, "ratio_ci95": None, "windows": 0}
    ids = np.unique(eps)
    per_e = np.array([le[eps == e].sum() for e in ids]), np.array([lb[eps == e].sum() for e in ids])
    counts = np.array([(eps == e).sum() for e in ids])
    rng = np.random.default_rng(seed)
    ratios = []
    for _ in range(BOOTSTRAP):  # resample held-out episodes, keep their windows together
        pick = rng.integers(0, len(ids), len(ids))
        ratios.append(per_e[0][pick].sum() / per_e[1][pick].sum())
    lo, hi = np.percentile(ratios, [2.5, 97.5])
    return {"edited": float(le.mean()), "base": float(lb.mean()), "ratio": float(le.mean() / lb.mean()),
            "ratio_ci95": [float(lo), float(hi)], "windows": int(counts.sum()), "episodes": int(len(ids))}


def _episode_row(e: int, sides: dict, val, data, views: list[str]) -> dict:
    rows = val.episode == e
    view = views[0]
    return {"episode": int(e), "source": data.episodes[e].meta.get("episode_index"), "mode": data.labels[e],
            "windows": int(rows.sum()), "view": view,
            "base": dict(zip(data.modes, sides["base"][view][rows].mean(0).tolist())),
            "edited": dict(zip(data.modes, sides["edited"][view][rows].mean(0).tolist()))}
