"""Closed-loop rollouts in a task's gymnasium environment: of a scripted expert, or of a policy (batched)."""

from __future__ import annotations

from collections import deque
from collections.abc import Callable, Sequence

import numpy as np
import torch

from ..data.episodes import Episode
from ..plugin_api.interfaces import Policy, Task
from ..progress import progress_bar


def _finish(obs_list, act_list, state_list, success, **meta) -> Episode:
    keys = obs_list[0].keys()
    return Episode(
        observations={k: np.stack([o[k] for o in obs_list]) for k in keys},
        actions=np.stack(act_list).astype(np.float32),
        states=np.stack(state_list),
        success=bool(success),
        meta=meta,
    )


def run_expert(task: Task, mode: str, seed: int, split: str = "demo") -> Episode:
    """One episode of the task's scripted expert for ``mode`` from the reset of ``seed``."""
    env = task.make_env(split=split)
    try:
        rng = np.random.default_rng(seed)
        expert = task.make_expert(mode, rng)
        obs, info = env.reset(seed=seed)
        O, A, S = [], [], []
        success = False
        for _ in range(task.max_episode_steps):
            action = np.asarray(expert(obs, info), dtype=np.float32)
            O.append(obs); A.append(action); S.append(info["state"])
            obs, _, terminated, truncated, info = env.step(action)
            if terminated or truncated:
                success = bool(info.get("is_success", False))
                break
        return _finish(O, A, S, success, seed=int(seed), intended_mode=mode, source="expert")
    finally:
        env.close()


@torch.no_grad()
def rollout_policy(task: Task, policy: Policy, seeds: Sequence[int], split: str = "eval",
                   sample_seed: int = 0, description: str | None = None,
                   on_step: Callable[[int], None] | None = None) -> list[Episode]:
    """Roll out ``policy`` from the resets of ``seeds``, all environments in lock-step so that every policy call
    is one batch. The policy's sampling noise comes from a generator seeded with ``sample_seed``."""
    policy.eval()
    device = next(policy.parameters()).device
    gen = torch.Generator(device=device).manual_seed(int(sample_seed))
    envs = [task.make_env(split=split) for _ in seeds]
    n = len(envs)
    hist, O, A, S = [], [[] for _ in envs], [[] for _ in envs], [[] for _ in envs]
    infos, done, success = [None] * n, [False] * n, [False] * n
    for i, (env, s) in enumerate(zip(envs, seeds)):
        obs, info = env.reset(seed=int(s))
        hist.append(deque([obs] * policy.n_obs_steps, maxlen=policy.n_obs_steps))
        infos[i] = (obs, info)
    steps = 0
    with progress_bar(total=n, description=description or f"rollouts ({split})") as bar:
        while not all(done) and steps < task.max_episode_steps:
            active = [i for i in range(n) if not done[i]]
            keys = hist[active[0]][0].keys()
            batch = {k: torch.as_tensor(np.stack([np.stack([o[k] for o in hist[i]]) for i in active]),
                                        device=device) for k in keys}
            chunk = policy.predict_action_chunk(batch, generator=gen).cpu().numpy()
            for j, i in enumerate(active):
                for a in chunk[j]:
                    obs, info = infos[i]
                    O[i].append(obs); A[i].append(a); S[i].append(info["state"])
                    obs, _, terminated, truncated, info = envs[i].step(a)
                    infos[i] = (obs, info)
                    hist[i].append(obs)
                    if terminated or truncated or len(A[i]) >= task.max_episode_steps:
                        done[i] = True
                        success[i] = bool(info.get("is_success", False))
                        bar.advance(1)
                        break
            steps += policy.n_action_steps
            if on_step:
                on_step(steps)
    for env in envs:
        env.close()
    return [_finish(O[i], A[i], S[i], success[i], seed=int(seeds[i]), source="rollout") for i in range(n)]
