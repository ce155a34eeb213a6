"""Distributed evaluation: the closed-loop rollouts of :func:`~.rollout.rollout_policy` spread over Ray actors.

Each actor holds a contiguous share of the environments (an :class:`~.env_workers.EnvSet`) and a copy of the
policy, sent once per rollout through Ray's object store. The driver keeps the actors in lock-step as the local
evaluation keeps its environments: at every policy step it tells each actor how many environments of the whole
rollout are still active and at which row of that batch its own active ones start. The actor draws the sampling
noise of the *whole* active batch from its own generator, seeded with the same ``sample_seed``, and keeps its rows
(:meth:`~more_framework.plugin_api.Policy.noise_rows`, honoured by :meth:`~more_framework.plugin_api.Policy.
draw_noise`); it predicts its chunks, steps its simulators and reports how many of its episodes ended. So the
resets and the noise of every environment at every step are the local batched evaluation's, and so are the
episodes, up to the float effects of computing a batch in parts (a policy's outputs depend slightly on the batch
composition, ~1e-5 for the Push-T Diffusion Policy; the local evaluation has that effect too, as episodes end).

A policy that draws from the generator other than through ``draw_noise`` still runs, with a warning: its noise, and
so its episodes, differ from the local evaluation's.

It is used where a :class:`Cluster` is given: a spec's ``eval.ray`` section, or ``MORE_EVAL_ACTORS`` (actors),
``MORE_RAY_ADDRESS`` (``auto``: a running cluster; unset: the Ray instance this process has joined, else a new
local one) and ``MORE_EVAL_ACTOR_CPUS`` (CPUs reserved per actor, default 1). Ray is optional (``pip install -e
'.[ray]'``). Actors are kept for the next rollout of the same process (starting one imports torch, the policy's
plugin and the simulator).
"""

from __future__ import annotations

import dataclasses
import os
import time
import warnings
from collections import deque
from collections.abc import Callable, Sequence

import numpy as np
import torch

from ..data.episodes import Episode
from ..plugin_api.interfaces import Policy, Task
from ..progress import progress_bar
from .env_workers import EnvSet

RAY_MISSING = "distributed evaluation needs Ray: pip install -e '.[ray]' (or leave eval.ray and MORE_EVAL_ACTORS unset)"


@dataclasses.dataclass(frozen=True)
class Cluster:
    """Where a distributed evaluation runs: ``actors`` Ray actors (``None``: as many as the cluster's CPUs allow at
    ``cpus_per_actor`` each) on the cluster at ``address`` (``None``: the one this process has joined, else a new
    local one)."""

    actors: int | None = None
    address: str | None = None
    cpus_per_actor: float = 1.0
    gpus_per_actor: float = 0.0

    def __post_init__(self):
        if self.actors is not None and self.actors < 1:
            raise ValueError(f"a distributed evaluation needs at least one actor (got {self.actors})")
        if self.cpus_per_actor <= 0 or self.gpus_per_actor < 0:
            raise ValueError("cpus_per_actor must be positive and gpus_per_actor not negative")


def cluster_from_env() -> Cluster | None:
    """The cluster of ``MORE_EVAL_ACTORS`` / ``MORE_RAY_ADDRESS`` / ``MORE_EVAL_ACTOR_CPUS``; ``None`` when neither of
    the first two is set (or ``MORE_EVAL_ACTORS=0``): the local evaluation."""
    actors, address = os.environ.get("MORE_EVAL_ACTORS", "").strip(), os.environ.get("MORE_RAY_ADDRESS", "").strip()
    if actors == "0" or not (actors or address):
        return None
    try:
        return Cluster(actors=int(actors) if actors else None, address=address or None,
                       cpus_per_actor=float(os.environ.get("MORE_EVAL_ACTOR_CPUS") or 1.0))
    except ValueError as e:
        raise ValueError(f"MORE_EVAL_ACTORS / MORE_EVAL_ACTOR_CPUS: {e}") from None


def as_cluster(value) -> Cluster | None:
    """A :class:`Cluster` from ``value``: itself, a spec's ``eval.ray`` section, or (``None``) the environment."""
    if value is None:
        return cluster_from_env()
    if isinstance(value, Cluster):
        return value
    return Cluster(actors=value.actors, address=value.address, cpus_per_actor=value.cpus_per_actor,
                   gpus_per_actor=getattr(value, "gpus_per_actor", 0.0))


def _ray():
    try:
        import ray
    except ImportError:
        raise RuntimeError(RAY_MISSING) from None
    return ray


class ShardActor:
    """One actor's share of a distributed rollout (made a Ray actor by :func:`_actors`): the environments of its
    seeds, a copy of the policy and a generator seeded as the local evaluation's."""

    def __init__(self, threads: int):
        torch.set_num_threads(threads)
        self.envs: EnvSet | None = None

    def open(self, task: Task, seeds: list[int], split: str, policy: Policy, sample_seed: int, record: bool) -> int:
        """Build and reset the environments of ``seeds``; -> how many there are."""
        self.close()
        self.policy, self.record = policy.eval(), record
        self.gen = torch.Generator(device=policy.device).manual_seed(int(sample_seed))
        self.envs = EnvSet(task, seeds, split)
        k = policy.n_obs_steps
        self.hist = [deque([o] * k, maxlen=k) for o in self.envs.reset()]
        self.done = [False] * len(seeds)
        return len(seeds)

    @torch.no_grad()
    def step(self, total: int, start: int) -> dict:
        """One policy call for this share's active environments, rows ``start ..`` of a batch of ``total``, and
        their chunks executed; -> episodes ended, whether the noise was drawn as a share, seconds spent."""
        from .rollout import obs_batch

        t0 = time.perf_counter()
        active = [i for i, d in enumerate(self.done) if not d]
        batch = obs_batch(self.hist, active, self.policy.device)
        with self.policy.noise_rows(total, start, self.gen, record=self.record) as rows:
            chunk = self.policy.predict_action_chunk(batch, generator=self.gen).cpu().numpy()
        t1 = time.perf_counter()
        finished = 0
        for i, (new_obs, ended) in self.envs.step_chunks({i: chunk[j] for j, i in enumerate(active)}).items():
            self.hist[i].extend(new_obs)
            if ended:
                self.done[i] = True
                finished += 1
        return {"finished": finished, "foreign": rows.foreign, "noise": rows.drawn if self.record else None,
                "policy_s": t1 - t0, "env_s": time.perf_counter() - t1}

    def episodes(self) -> list[Episode]:
        return self.envs.episodes()

    def close(self) -> bool:
        if self.envs is not None:
            self.envs.close()
        self.envs, self.policy = None, None
        return True


#: actors kept for the next rollout: the Ray job they belong to and, for one (CPUs, GPUs) per actor, the handles
_pool: dict = {"job": None, "actors": {}}


def _actors(ray, cluster: Cluster, n: int) -> list:
    job = ray.get_runtime_context().get_job_id()
    if _pool["job"] != job:  # a new Ray session: the old handles are gone
        _pool.update(job=job, actors={})
    key = (cluster.cpus_per_actor, cluster.gpus_per_actor)
    cpus, total = _usable_cpus(ray), ray.cluster_resources().get("CPU", 0)
    if n * key[0] > cpus:  # Ray would wait for the CPUs forever
        held = f" ({total - cpus:g} of its {total:g} are held by other work)" if total > cpus else ""
        raise ValueError(f"{n} actors of {key[0]:g} CPUs each do not fit the {cpus:g} CPUs the cluster can give "
                         f"them{held}: set fewer actors, or a smaller cpus_per_actor")
    for other in [k for k in _pool["actors"] if k != key]:  # kept actors of another shape would hold the CPUs
        _drop_actors(ray, list(_pool["actors"].pop(other)[1]))
    cls, have = _pool["actors"].setdefault(key, (ray.remote(num_cpus=key[0], num_gpus=key[1])(ShardActor), []))
    while len(have) < n:
        have.append(cls.remote(max(1, int(cluster.cpus_per_actor))))
    return have[:n]


def _usable_cpus(ray) -> float:
    """The CPUs this process's rollout actors can have: those free now plus those its kept actors hold (kept
    actors of another shape are stopped to make room). Work of others (a sweep's cells, other drivers' actors)
    holds the rest, and Ray would wait for it without end."""
    mine = _pool["job"] == ray.get_runtime_context().get_job_id()
    held = sum(k[0] * len(have) for k, (_, have) in _pool["actors"].items()) if mine else 0
    return ray.available_resources().get("CPU", 0) + held


def _drop_actors(ray, actors: list) -> None:
    """Forget (and stop) actors after a failure, so that the next rollout starts fresh ones."""
    for have in (h for _, h in _pool["actors"].values()):
        have[:] = [a for a in have if all(a is not b for b in actors)]
    for a in actors:
        try:
            ray.kill(a)
        except Exception:  # already gone
            pass


def connect(cluster: Cluster):
    """The ``ray`` module, connected: the instance this process has joined, else ``cluster.address``."""
    ray = _ray()
    if not ray.is_initialized():
        ray.init(address=cluster.address, include_dashboard=False)
    return ray


def actor_count(ray, cluster: Cluster, n_envs: int) -> int:
    """How many actors a rollout of ``n_envs`` environments uses (never more than environments)."""
    k = cluster.actors
    if k is None:
        k = int(max(_usable_cpus(ray), 1) // cluster.cpus_per_actor)
    return max(1, min(k, n_envs))


def rollout_distributed(task: Task, policy: Policy, seeds: Sequence[int], cluster: Cluster, split: str = "eval",
                        sample_seed: int = 0, description: str | None = None,
                        on_step: Callable[[int], None] | None = None, trace: list | None = None,
                        stats: dict | None = None) -> list[Episode]:
    """The episodes of :func:`~.rollout.rollout_policy` for the same arguments, computed on ``cluster``'s actors.
    ``trace``, if given, gets per policy step the noise of each draw for the whole active batch; ``stats`` gets the
    wall time and the actors' seconds (policy, simulators, and per step the slowest actor's: the critical path)."""
    ray = connect(cluster)
    seeds = [int(s) for s in seeds]
    n = len(seeds)
    cuts = np.linspace(0, n, actor_count(ray, cluster, n) + 1).round().astype(int)
    bounds = [(int(a), int(b)) for a, b in zip(cuts[:-1], cuts[1:]) if b > a]
    t_start = time.perf_counter()
    actors = _actors(ray, cluster, len(bounds))
    policy.eval()
    policy_ref, task_ref = ray.put(policy), ray.put(task)
    totals = {"policy_s": 0.0, "env_s": 0.0, "critical_s": 0.0, "policy_steps": 0, "step_wall_s": []}
    warned = False
    try:
        active = ray.get([a.open.remote(task_ref, seeds[lo:hi], split, policy_ref, int(sample_seed), trace is not None)
                          for a, (lo, hi) in zip(actors, bounds)])
        t_open = time.perf_counter()
        steps = 0
        with progress_bar(total=n, description=description or f"rollouts ({split}, {len(actors)} actors)") as bar:
            while sum(active) and steps < task.max_episode_steps:
                total, starts = sum(active), np.cumsum([0, *active[:-1]])
                t_step = time.perf_counter()
                calls = [(j, actors[j].step.remote(total, int(starts[j]))) for j in range(len(actors)) if active[j]]
                results = ray.get([c for _, c in calls])
                for (j, _), res in zip(calls, results):
                    active[j] -= res["finished"]
                    bar.advance(res["finished"])
                    if res["foreign"] and not warned:
                        warned = True
                        warnings.warn(f"{type(policy).__name__} draws sampling noise other than through "
                                      "Policy.draw_noise: the distributed evaluation's episodes differ from the local "
                                      "evaluation's", RuntimeWarning, stacklevel=2)
                totals["policy_s"] += sum(r["policy_s"] for r in results)
                totals["env_s"] += sum(r["env_s"] for r in results)
                totals["critical_s"] += max(r["policy_s"] + r["env_s"] for r in results)
                totals["policy_steps"] += 1
                totals["step_wall_s"].append(time.perf_counter() - t_step)
                if trace is not None:
                    trace.append([torch.cat(parts) for parts in zip(*(r["noise"] for r in results))])
                steps += policy.n_action_steps
                if on_step:
                    on_step(steps)
        t_loop = time.perf_counter()
        episodes = [e for share in ray.get([a.episodes.remote() for a in actors]) for e in share]
        ray.get([a.close.remote() for a in actors])
    except BaseException:
        _drop_actors(ray, actors)
        raise
    if stats is not None:
        stats.update(totals, actors=len(actors), open_s=t_open - t_start, loop_s=t_loop - t_open,
                     wall_s=time.perf_counter() - t_start)
    return episodes
