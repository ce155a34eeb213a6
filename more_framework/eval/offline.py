"""Open-loop evaluation of an edit on the held-out editing episodes, for tasks without a simulator (a real robot).

Nothing here runs the policy in closed loop: these are estimates of what the edit did, on recorded observations.
Base and edited policy see the same observations, noise and diffusion steps (one generator, re-seeded per policy).

* **Sampled chunks.** For a policy that samples whole action chunks (``sample_actions``) with an extractor that
  takes a diffusion step (``timesteps``), the chunk sampled at each held-out window is classified by the frozen
  mode classifier at the lowest noise level (step 0): the mode distribution of what the policy would do there.
* **Window features.** Otherwise, and besides, the classifier's view of the window under the policy's weights
  (the extractor's features as the edit computes them, at random noise; MoRE's redirect term sees these).
* **Initial states.** The decision a rollout faces at reset: the first window of every held-out episode (a recorded
  initial state), sampled ``initial_draws`` times (sampled chunks where the policy samples, else window features);
  the share of draws the classifier puts in S, per episode and averaged over episodes (a bootstrap over episodes
  gives its interval). Mid-episode windows mostly show a mode already committed to; this view does not.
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
#: bootstrap resamples of the retain-loss ratio's and the initial-state share's intervals
BOOTSTRAP = 2000
#: draws per held-out initial state
INITIAL_DRAWS = 16


def samples_chunks(policy, extractor) -> bool:
    """Whether the policy's sampled chunks can be classified: it samples whole chunks and the extractor takes a
    diffusion step."""
    return callable(getattr(policy, "sample_actions", None)) and \
        "timesteps" in inspect.signature(extractor.features).parameters


def _rate(k: int, n: int) -> dict:
    lo, hi = wilson_interval(k, n)
    return {"k": int(k), "n": int(n), "rate": 100.0 * k / n if n else None, "ci95": [lo, hi] if n else None}


@torch.no_grad()
def _probs(policy, extractor, classifier, windows, seed: int, draws: int, sampled: bool,
           index: torch.Tensor | None = None) -> torch.Tensor:
    """``(N, K)`` classifier probabilities of every window under ``policy`` (or of the windows ``index`` names, a
    window repeated for several draws): of its sampled chunk (one draw), or of the window's features averaged over
    ``draws``."""
    gen = torch.Generator().manual_seed(seed)
    where = next(iter(classifier.parameters())).device
    index = torch.arange(len(windows)) if index is None else index
    out = []
    for start in range(0, len(index), CHUNK):
        batch = windows.batch(index[start:start + CHUNK])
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


def initial_index(val, draws: int) -> torch.Tensor:
    """The first window of every held-out episode (in episode order), each repeated ``draws`` times."""
    first = torch.tensor([int(torch.nonzero((val.episode == e) & (val.step == val.step[val.episode == e].min()))[0])
                          for e in sorted(set(val.episode.tolist()))], dtype=torch.long)
    return first.repeat_interleave(draws)


def initial_share(policy, extractor, classifier, data, target: tuple[str, ...], seed: int = 0,
                  draws: int = INITIAL_DRAWS) -> float | None:
    """The initial-state view alone (what ``offline_scores(...)["initial"]`` reports as ``share``, as a fraction): the
    share of ``draws`` draws at each held-out episode's first window that the classifier puts in S, averaged over the
    episodes. Draws are sampled chunks where :func:`samples_chunks`, else window features. None without held-out
    episodes."""
    val = data.val
    n_episodes = len(set(val.episode.tolist()))
    if not n_episodes:
        return None
    in_s = target_mask([data.modes.index(m) for m in target], len(data.modes))
    was = policy.training
    policy.eval()
    try:
        p = _probs(policy, extractor, classifier, val, seed, 1, samples_chunks(policy, extractor),
                   index=initial_index(val, draws))
    finally:
        policy.train(was)
    return float((p[:, in_s].sum(-1) >= 0.5).float().reshape(n_episodes, draws).mean(1).mean())


def _side(policy, extractor, classifier, data, seed: int, draws: int, sampled: bool, initial_draws: int) -> dict:
    was = policy.training
    policy.eval()
    try:
        out = {"features": _probs(policy, extractor, classifier, data.val, seed, draws, False)}
        if sampled:
            out["sampled"] = _probs(policy, extractor, classifier, data.val, seed, draws, True)
        out["initial"] = _probs(policy, extractor, classifier, data.val, seed, 1, sampled,
                                index=initial_index(data.val, initial_draws))
        out["loss"] = _retain(policy, data.val, seed, draws)
    finally:
        policy.train(was)
    return out


def offline_scores(policy, base, extractor, classifier, data, target: tuple[str, ...], seed: int = 0,
                   draws: int = 2, initial_draws: int = INITIAL_DRAWS) -> dict:
    """The open-loop evaluation of ``policy`` (edited toward ``target``) beside ``base``: per view (``sampled``
    chunks where :func:`samples_chunks`, ``features`` always) the rate of undesired-mode windows and episodes put in
    S (``redirected``) and of desired-mode ones left in S (``kept``), for both policies; the retain loss; and per
    held-out episode its mode and the classifier's mean mode distribution under each policy; and ``initial``, the
    share of ``initial_draws`` draws at each held-out episode's first window that the classifier puts in S."""
    classifier.eval()
    sampled = samples_chunks(policy, extractor) and samples_chunks(base, extractor)
    in_s = target_mask([data.modes.index(m) for m in target], len(data.modes))
    sides = {"edited": _side(policy, extractor, classifier, data, seed, draws, sampled, initial_draws),
             "base": _side(base, extractor, classifier, data, seed, draws, sampled, initial_draws)}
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
    result["initial"] = _initial_summary(sides, in_s, initial_draws, len(episodes), "sampled" if sampled
                                         else "features", seed)
    result["retain"] = _retain_summary(sides, val, desired, seed)
    result["per_episode"] = [_episode_row(e, sides, val, data, views) for e in episodes]
    for row, *shares in zip(result["per_episode"], *(result["initial"][w]["per_episode"] for w in sides)):
        row["initial_in_s"] = dict(zip(sides, shares))
    return result


def _initial_summary(sides: dict, in_s: torch.Tensor, draws: int, n_episodes: int, view: str, seed: int) -> dict:
    """Per policy: the share of draws at the held-out initial states put in S (mean over episodes, bootstrap
    interval over episodes), the draws pooled (Wilson interval; draws at one state are not independent), and the
    episodes where most draws are in S."""
    out: dict = {"view": view, "draws": draws, "episodes": n_episodes}
    rng = np.random.default_rng(seed)
    picks = rng.integers(0, n_episodes, (BOOTSTRAP, n_episodes)) if n_episodes else None
    for who, side in sides.items():
        ins = (side["initial"][:, in_s].sum(-1) >= 0.5).float().reshape(n_episodes, draws).numpy()
        share = ins.mean(1)
        boot = share[picks].mean(1) if n_episodes else np.zeros(0)
        out[who] = {"share": 100.0 * float(share.mean()) if n_episodes else None,
                    "share_ci95": [float(v) for v in 100.0 * np.percentile(boot, [2.5, 97.5])] if n_episodes else None,
                    "draws_in_s": _rate(int(ins.sum()), ins.size),
                    "episodes_in_s": _rate(int((share > 0.5).sum()), n_episodes),
                    "per_episode": [float(v) for v in share]}
    return out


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
