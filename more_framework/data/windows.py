"""Cut episodes into the (observation history, action chunk) windows that chunking policies train on.

Window ``t`` of an episode holds observations ``t - n_obs + 1 .. t`` and actions ``t - n_obs + 1 ..
t - n_obs + horizon``; indices outside the episode repeat its first or last step (Diffusion Policy's padding).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from .episodes import Episode
from .lazy import LazyFrames, WindowFrames, take


@dataclass
class Windows:
    obs: dict[str, torch.Tensor]      # key -> (N, n_obs, ...); lazily decoded camera streams are WindowFrames
    action: torch.Tensor              # (N, horizon, A)
    episode: torch.Tensor             # (N,) index of the source episode
    step: torch.Tensor                # (N,) time index t of the window
    mode: torch.Tensor                # (N,) mode index of the source episode, -1 if unlabeled

    def __len__(self) -> int:
        return len(self.action)

    def batch(self, idx) -> dict:
        idx = torch.as_tensor(idx, dtype=torch.long)
        return {"obs": {k: v[idx] for k, v in self.obs.items()}, "action": self.action[idx],
                "mode": self.mode[idx], "episode": self.episode[idx], "step": self.step[idx]}

    def subset(self, mask) -> Windows:
        m = torch.as_tensor(mask)
        return Windows({k: take(v, m) for k, v in self.obs.items()}, self.action[m], self.episode[m],
                       self.step[m], self.mode[m])

    def with_obs(self, extra: dict[str, torch.Tensor]) -> Windows:
        """The same windows with more observation entries (``(N, ...)`` each); an existing key is refused."""
        clash = sorted(set(extra) & set(self.obs))
        if clash:
            raise ValueError(f"observation entries {clash} exist already")
        bad = {k: len(v) for k, v in extra.items() if len(v) != len(self)}
        if bad:
            raise ValueError(f"observation entries {bad} do not have one row per window ({len(self)})")
        return Windows({**self.obs, **extra}, self.action, self.episode, self.step, self.mode)


def make_windows(episodes: list[Episode], n_obs_steps: int, horizon: int,
                 modes: list[int] | None = None, obs_keys: list[str] | None = None) -> Windows:
    obs_keys = obs_keys or sorted(episodes[0].observations)
    obs = {k: [] for k in obs_keys}
    act, ep_idx, steps, mode_idx = [], [], [], []
    for i, e in enumerate(episodes):
        T = len(e)
        t = np.arange(T)
        obs_idx = np.clip(t[:, None] + np.arange(-n_obs_steps + 1, 1)[None], 0, T - 1)
        act_idx = np.clip(t[:, None] + np.arange(-n_obs_steps + 1, -n_obs_steps + 1 + horizon)[None], 0, T - 1)
        for k in obs_keys:
            v = e.observations[k]
            obs[k].append((v, obs_idx) if isinstance(v, LazyFrames) else v[obs_idx])
        act.append(e.actions[act_idx])
        ep_idx.append(np.full(T, i))
        steps.append(t)
        mode_idx.append(np.full(T, -1 if modes is None or modes[i] is None else modes[i]))
    return Windows(
        obs={k: _stack(v) for k, v in obs.items()},
        action=torch.from_numpy(np.concatenate(act)).float(),
        episode=torch.from_numpy(np.concatenate(ep_idx)).long(),
        step=torch.from_numpy(np.concatenate(steps)).long(),
        mode=torch.from_numpy(np.concatenate(mode_idx)).long(),
    )


def _stack(parts: list) -> torch.Tensor | WindowFrames:
    """Concatenate the windows of every episode; a lazily decoded stream stays lazy (frames are decoded when a
    batch is read)."""
    if parts and isinstance(parts[0], tuple):
        return WindowFrames([f for f, _ in parts], np.concatenate([np.full(len(i), e) for e, (_, i) in
                                                                   enumerate(parts)]),
                            np.concatenate([i for _, i in parts]))
    return torch.from_numpy(np.concatenate(parts))
