"""Closed-loop rollouts in a task's gymnasium environment: of a scripted expert, or of a policy (batched)."""

from __future__ import annotations

from collections import deque
from collections.abc import Callable, Sequence

import numpy as np
import torch

from ..data.episodes import Episode
from ..plugin_api.interfaces import Policy, Task
from ..progress import progress_bar
from .env_workers import EnvGroup, eval_workers, finish_episode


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
        return finish_episode(O, A, S, success, seed=int(seed), intended_mode=mode, source="expert")
    finally:
        env.close()


def obs_batch(hist: Sequence[deque], active: Sequence[int], device) -> dict[str, torch.Tensor]:
    """The policy's input for the environments ``active``: their observation histories stacked, ``(B, n_obs, ...)``."""
    keys = hist[active[0]][0].keys()
    return {k: torch.as_tensor(np.stack([np.stack([o[k] for o in hist[i]]) for i in active]), device=device)
            for k in keys}


@torch.no_grad()
def rollout_policy(task: Task, policy: Policy, seeds: Sequence[int], split: str = "eval",
                   sample_seed: int = 0, description: str | None = None,
                   on_step: Callable[[int], None] | None = None, workers: int | None = None,
                   cluster=None) -> list[Episode]:
    """Roll out ``policy`` from the resets of ``seeds``, all environments in lock-step so that every policy call
    is one batch. The policy's sampling noise comes from a generator seeded with ``sample_seed``. The
    environments step in ``workers`` worker processes (default: the task's ``eval_workers``, or
    ``MORE_EVAL_WORKERS``; :mod:`.env_workers`); the episodes do not depend on it.

    With a ``cluster`` (a :class:`~.distributed.Cluster`, a spec's ``eval.ray`` section, or else from
    ``MORE_EVAL_ACTORS`` / ``MORE_RAY_ADDRESS``) the rollouts run on Ray actors instead, with the same resets and
    sampling noise (:mod:`.distributed`)."""
    from .distributed import as_cluster, rollout_distributed

    cluster = as_cluster(cluster)
    if cluster is not None:
        return rollout_distributed(task, policy, seeds, cluster, split=split, sample_seed=sample_seed,
                                   description=description, on_step=on_step)
    policy.eval()
    device = next(policy.parameters()).device
    gen = torch.Generator(device=device).manual_seed(int(sample_seed))
    n = len(seeds)
    group = EnvGroup(task, seeds, split, eval_workers(task, n) if workers is None else workers)
    try:
        hist = [deque([o] * policy.n_obs_steps, maxlen=policy.n_obs_steps) for o in group.reset()]
        done = [False] * n
        steps = 0
        with progress_bar(total=n, description=description or f"rollouts ({split})") as bar:
            while not all(done) and steps < task.max_episode_steps:
                active = [i for i in range(n) if not done[i]]
                batch = obs_batch(hist, active, device)
                chunk = policy.predict_action_chunk(batch, generator=gen).cpu().numpy()
                results = group.step_chunks({i: chunk[j] for j, i in enumerate(active)})
                for i, (new_obs, finished) in results.items():
                    hist[i].extend(new_obs)
                    if finished:
                        done[i] = True
                        bar.advance(1)
                steps += policy.n_action_steps
                if on_step:
                    on_step(steps)
        return group.episodes()
    finally:
        group.close()
