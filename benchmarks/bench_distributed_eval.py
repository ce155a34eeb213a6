"""Speed benchmark of the distributed evaluation (more_framework/eval/distributed.py): wall time of the closed-loop
evaluation of the shipped Push-T base on a local Ray cluster of this machine's CPUs (loopback) with 1, 2, ... actors,
beside the local batched evaluation, and the episodes' agreement with the local ones.

    python benchmarks/bench_distributed_eval.py                      # 50 rollouts, 1 2 4 actors
    python benchmarks/bench_distributed_eval.py --rollouts 8 --actors 1 2 --results-dir /tmp/bench

Each configuration is run once cold (actors started), then timed ``--repeats`` times warm (actors kept, as the
engine's later rollouts find them); the median run is reported. The local evaluation is timed with torch's threads
(its default) and with one thread (an actor's). The actors report the seconds they compute (policy and simulators), so the lock-step protocol's own
cost per policy step is the step's wall time less its slowest actor's compute. With the policy's per-call time
against batch size measured in this process on one thread (an actor's), this gives what N single-core actors would
take, projected from these measurements (the ``projection`` of the record). Writes <results-dir>/<name>.json (the
record: numbers, machine, the code fingerprint taken at the start; refuses an existing one unless --overwrite)
and <name>.md rendered from it (scripts/bench_render.py).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import statistics
import sys
import time
from collections import deque
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "scripts"))

from bench_render import render  # noqa: E402
from machine import cpu_name  # noqa: E402

from more_framework.atomic import write_text_atomic  # noqa: E402
from more_framework.eval.distributed import Cluster, rollout_distributed  # noqa: E402
from more_framework.eval.env_workers import EnvSet  # noqa: E402
from more_framework.eval.rollout import obs_batch, rollout_policy  # noqa: E402
from more_framework.plugin_api.manager import default_registry  # noqa: E402
from more_framework.records import modules_used  # noqa: E402
from more_framework.zoo.provenance import code_fingerprint  # noqa: E402
from more_framework.zoo.store import ZooStore  # noqa: E402

#: the benchmark kind scripts/bench_render.py renders this record with
KIND = "distributed_eval"
SEED_START = 100_000


def parse(argv: list[str]) -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--base", default="push_t/dp-base@2", help="zoo entry of the policy")
    ap.add_argument("--rollouts", type=int, default=50, help="evaluation seeds (from 100000)")
    ap.add_argument("--actors", type=int, nargs="+", default=[1, 2, 4], help="actor counts to time")
    ap.add_argument("--repeats", type=int, default=3, help="timed runs of each configuration (the median is used)")
    ap.add_argument("--cpus", type=int, default=os.cpu_count() or 1, help="CPUs of the local Ray cluster")
    ap.add_argument("--name", default="distributed_eval", help="record name: <results-dir>/<name>.json and .md")
    ap.add_argument("--results-dir", default=str(ROOT / "benchmarks" / "results"))
    ap.add_argument("--overwrite", action="store_true", help="replace an existing record of that name")
    return ap.parse_args(argv)


def agreement(local: list, dist: list, task) -> dict:
    """How far the distributed episodes are from the local ones, per seed."""
    max_da = 0.0
    for a, b in zip(local, dist):
        n = min(len(a), len(b))
        if n:
            max_da = max(max_da, float(np.abs(a.actions[:n] - b.actions[:n]).max()))
    return {"same_reset": sum(bool(np.array_equal(a.states[0], b.states[0])) for a, b in zip(local, dist)),
            "same_length": sum(len(a) == len(b) for a, b in zip(local, dist)),
            "same_success": sum(a.success == b.success for a, b in zip(local, dist)),
            "same_mode": sum(task.geometry_mode(a) == task.geometry_mode(b) for a, b in zip(local, dist)),
            "max_abs_action_diff": max_da, "n": len(local)}


@torch.no_grad()
def policy_seconds(task, policy, seeds: list[int], sizes: list[int], repeats: int = 3) -> dict[int, float]:
    """Median seconds of one policy call at each batch size, on one thread (an actor's), on reset observations."""
    envs = EnvSet(task, seeds, "eval")
    try:
        hist = [deque([o] * policy.n_obs_steps, maxlen=policy.n_obs_steps) for o in envs.reset()]
    finally:
        envs.close()
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        out = {}
        for b in sizes:
            batch = obs_batch(hist, list(range(b)), policy.device)
            g = torch.Generator().manual_seed(0)
            policy.predict_action_chunk(batch, generator=g)  # warm-up
            ts = []
            for _ in range(repeats):
                t0 = time.perf_counter()
                policy.predict_action_chunk(batch, generator=g)
                ts.append(time.perf_counter() - t0)
            out[b] = statistics.median(ts)
        return out
    finally:
        torch.set_num_threads(threads)


def timed(repeats: int, fn) -> tuple[list[float], object]:
    """Wall seconds of ``repeats`` calls of ``fn`` and the last result."""
    walls, out = [], None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        walls.append(time.perf_counter() - t0)
    return walls, out


def interpolate(table: dict[int, float], b: int) -> float:
    xs = sorted(table)
    return float(np.interp(b, xs, [table[x] for x in xs]))


def projection(active: list[int], t_policy: dict[int, float], env_s_per_step: float, overhead_s: float,
               n_action_steps: int, actors: list[int]) -> dict:
    """Seconds of the timed rollouts' policy steps on N single-core actors: per step the slowest share's policy
    call and simulator steps, plus the measured protocol cost per step (the active counts are the local run's)."""
    out = {}
    for n in actors:
        total = 0.0
        for a in active:
            share = math.ceil(a / n)
            total += interpolate(t_policy, share) + env_s_per_step * share * n_action_steps + overhead_s
        out[str(n)] = total
    return out


def main(argv: list[str] | None = None) -> int:
    a = parse(sys.argv[1:] if argv is None else argv)
    os.environ.setdefault("MORE_PROGRESS", "0")
    res_dir = Path(a.results_dir)
    record = res_dir / f"{a.name}.json"
    if record.exists() and not a.overwrite:  # checked before any work; a record is never replaced silently
        print(f"{record} exists: choose another --name, or pass --overwrite")
        return 2
    import ray

    reg = default_registry()
    task, backbone = reg.create("task", "push_t"), reg.create("backbone", "diffusion_policy")
    code = code_fingerprint([task, backbone])  # before any work
    started = time.strftime("%Y-%m-%dT%H:%M:%S%z")
    entry = ZooStore(ROOT / "zoo").resolve(a.base)
    policy = backbone.load(entry.path)
    seeds = list(range(SEED_START, SEED_START + a.rollouts))

    rollout_policy(task, policy, seeds, workers=0)  # warm-up: the simulator's and torch's first calls
    local_runs, local = timed(a.repeats, lambda: rollout_policy(task, policy, seeds, workers=0))
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    local1_runs, _ = timed(a.repeats, lambda: rollout_policy(task, policy, seeds, workers=0))
    torch.set_num_threads(threads)
    local_s = statistics.median(local_runs)
    k = policy.n_action_steps
    lengths = [len(e) for e in local]
    active = [sum(n > s * k for n in lengths) for s in range(math.ceil(max(lengths) / k))]

    t0 = time.perf_counter()
    ray.init(num_cpus=a.cpus, include_dashboard=False, _node_ip_address="127.0.0.1", log_to_driver=False)
    init_s = time.perf_counter() - t0
    runs = []
    try:
        for n in a.actors:
            cluster = Cluster(actors=n, cpus_per_actor=min(1.0, a.cpus / n))
            t0 = time.perf_counter()
            rollout_distributed(task, policy, seeds, cluster)
            cold_s = time.perf_counter() - t0
            trials = []
            for _ in range(a.repeats):
                stats: dict = {}
                eps = rollout_distributed(task, policy, seeds, cluster, stats=stats)
                trials.append(stats)
            stats = sorted(trials, key=lambda t: t["wall_s"])[len(trials) // 2]  # the median run
            steps = stats["policy_steps"]
            step_wall = stats.pop("step_wall_s")
            runs.append({"actors": n, "cpus_per_actor": cluster.cpus_per_actor, "cold_wall_s": cold_s,
                         "wall_s_runs": [t["wall_s"] for t in trials],
                         **stats, "speedup_vs_local": local_s / stats["wall_s"],
                         "protocol_s_per_step": (sum(step_wall) - stats["critical_s"]) / steps,
                         "critical_s_per_step": stats["critical_s"] / steps,
                         "agreement": agreement(local, eps, task)})
    finally:
        ray.shutdown()

    sizes = sorted({1, *(math.ceil(a.rollouts / n) for n in (1, 2, 4, 8, 16, 32, 64))})
    t_policy = policy_seconds(task, policy, seeds, sizes)
    one = next((r for r in runs if r["actors"] == 1), runs[0])
    env_s_per_step = one["env_s"] / sum(len(e) for e in local)
    overhead = statistics.median(r["protocol_s_per_step"] for r in runs)
    proj_actors = sorted({n for n in (1, 2, 4, 8, 16, 32) if n < a.rollouts} | {a.rollouts})  # <= 1 env each
    out = {
        "benchmark": KIND,
        "machine": {"cpu": cpu_name(), "cpus": os.cpu_count(), "torch": torch.__version__, "ray": ray.__version__,
                    "python": platform.python_version(), "torch_threads_local": torch.get_num_threads(),
                    "load_average_1min_at_end": os.getloadavg()[0]},
        "base": entry.ref, "rollouts": a.rollouts, "env_steps": sum(lengths), "n_action_steps": k,
        "local": {"wall_s": local_s, "wall_s_runs": local_runs, "wall_s_1_thread": statistics.median(local1_runs),
                  "wall_s_1_thread_runs": local1_runs, "policy_steps": len(active), "active_per_step": active,
                  "successes": sum(e.success for e in local)},
        "ray_cluster_cpus": a.cpus, "ray_init_s": init_s,
        "distributed": runs,
        "policy_s_by_batch_1_thread": {str(b): t for b, t in t_policy.items()},
        "projection": {"env_s_per_env_step": env_s_per_step, "protocol_s_per_step": overhead,
                       "wall_s_by_actors": projection(active, t_policy, env_s_per_step, overhead, k, proj_actors)},
        "command": "python benchmarks/bench_distributed_eval.py " + " ".join(sys.argv[1:] if argv is None else argv),
        "date": time.strftime("%Y-%m-%d"),
        "code": code, "started": started, "modules_used": modules_used(),
    }
    res_dir.mkdir(parents=True, exist_ok=True)
    write_text_atomic(record, json.dumps(out, indent=1, default=float) + "\n", replace=a.overwrite)
    md = render(out, a.name)
    write_text_atomic(res_dir / f"{a.name}.md", md, replace=True)  # the page is rendered from the record
    print(md)
    return 0


if __name__ == "__main__":
    sys.exit(main())
