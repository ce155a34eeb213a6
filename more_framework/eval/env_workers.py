"""Groups of environments that execute action chunks, in this process or in worker processes.

:func:`more_framework.eval.rollout.rollout_policy` keeps every environment of a rollout batch in lock-step: the
policy predicts one chunk for all active environments, then each environment executes its chunk until the chunk
ends or the episode does. :class:`EnvSet` does the execution in this process; :class:`WorkerEnvSet` does it for
its share of the environments in a worker process, so that simulators that run one environment per process on
the CPU (ManiSkill3's SAPIEN) step in parallel while the policy waits. Both record each episode's observations,
actions and privileged states where the environment lives and hand back only what the policy needs next (the new
observations), and the finished episodes at the end.

The number of workers is a task's ``eval_workers`` (1: no worker process), overridden by the environment
variable ``MORE_EVAL_WORKERS``. Results do not depend on it: the policy sees the same batches in the same order.
"""

from __future__ import annotations

import atexit
import os
import subprocess
import sys
from collections.abc import Sequence
from multiprocessing.connection import Connection

import numpy as np

from ..data.episodes import Episode
from ..plugin_api.interfaces import Task


def finish_episode(obs_list, act_list, state_list, success, **meta) -> Episode:
    keys = obs_list[0].keys()
    return Episode(
        observations={k: np.stack([o[k] for o in obs_list]) for k in keys},
        actions=np.stack(act_list).astype(np.float32),
        states=np.stack(state_list),
        success=bool(success),
        meta=meta,
    )


class EnvSet:
    """The environments of ``seeds`` (of ``split``) in this process; indices are positions in ``seeds``."""

    def __init__(self, task: Task, seeds: Sequence[int], split: str):
        self.task, self.seeds = task, [int(s) for s in seeds]
        self.envs = [task.make_env(split=split) for _ in self.seeds]
        n = len(self.envs)
        self.O, self.A, self.S = [[] for _ in range(n)], [[] for _ in range(n)], [[] for _ in range(n)]
        self.last: list = [None] * n
        self.success = [False] * n
        self._pending: dict | None = None

    def reset(self) -> list[dict]:
        """Reset every environment to its seed; -> the first observations."""
        out = []
        for i, (env, s) in enumerate(zip(self.envs, self.seeds)):
            self.last[i] = env.reset(seed=s)
            out.append(self.last[i][0])
        return out

    def step_chunks(self, chunks: dict[int, np.ndarray]) -> dict[int, tuple[list[dict], bool]]:
        """Execute ``chunks[i]`` in environment ``i``; -> ``{i: (observations after each step, episode done)}``.
        An episode ends on termination, truncation or the task's step limit; the rest of its chunk is dropped."""
        out = {}
        for i, chunk in chunks.items():
            new, done = [], False
            for a in chunk:
                obs, info = self.last[i]
                self.O[i].append(obs); self.A[i].append(a); self.S[i].append(info["state"])
                obs, _, terminated, truncated, info = self.envs[i].step(a)
                self.last[i] = (obs, info)
                new.append(obs)
                if terminated or truncated or len(self.A[i]) >= self.task.max_episode_steps:
                    done = True
                    self.success[i] = bool(info.get("is_success", False))
                    break
            out[i] = (new, done)
        return out

    # the same two-phase interface as WorkerEnvSet: in this process the step runs at send time
    def send_step(self, chunks: dict[int, np.ndarray]) -> None:
        self._pending = self.step_chunks(chunks)

    def recv_step(self) -> dict[int, tuple[list[dict], bool]]:
        out, self._pending = self._pending, None
        return out

    def episodes(self) -> list[Episode]:
        return [finish_episode(self.O[i], self.A[i], self.S[i], self.success[i], seed=self.seeds[i],
                               source="rollout") for i in range(len(self.envs))]

    def close(self) -> None:
        for env in self.envs:
            env.close()


def _serve(rfd: int, wfd: int) -> None:
    """A worker process's loop (see :class:`_WorkerProcess`): ``open`` builds the environments of a rollout,
    ``reset`` / ``step`` / ``episodes`` drive them, ``release`` closes them (the task's own env pool may keep
    the scenes for the next rollout); an error is sent back and the worker stays usable."""
    rx, tx = Connection(rfd, writable=False), Connection(wfd, readable=False)
    try:
        import torch

        torch.set_num_threads(1)  # the simulator's own tensors; the policy runs in the parent
    except ImportError:
        pass
    envs = None
    while True:
        try:
            cmd, arg = rx.recv()
        except EOFError:
            break
        if cmd == "exit":
            break
        try:
            if cmd == "open":
                if envs is not None:
                    envs.close()
                    envs = None
                envs = EnvSet(*arg)
                tx.send(("ok", None))
            elif cmd == "reset":
                tx.send(("ok", envs.reset()))
            elif cmd == "step":
                tx.send(("ok", envs.step_chunks(arg)))
            elif cmd == "episodes":
                tx.send(("ok", envs.episodes()))
            elif cmd == "release":
                if envs is not None:
                    envs.close()
                    envs = None
                tx.send(("ok", None))
        except Exception as e:  # reported to the parent, which raises it
            tx.send(("error", f"{type(e).__name__}: {e}"))
    if envs is not None:
        envs.close()


class _WorkerProcess:
    """A fresh interpreter running :func:`_serve`, talking over a pair of pipes. Unlike multiprocessing's
    ``spawn`` it does not re-run the caller's main script, and it shares nothing with the policy's process.
    Workers are kept for the next rollout (importing a simulator and building its first scene takes seconds)
    and stopped at exit."""

    def __init__(self):
        r1, w1 = os.pipe()  # parent -> worker
        r2, w2 = os.pipe()  # worker -> parent
        env = dict(os.environ, PYTHONPATH=os.pathsep.join(p for p in sys.path if p))
        self.proc = subprocess.Popen(
            [sys.executable, "-c", f"from more_framework.eval.env_workers import _serve; _serve({r1}, {w2})"],
            pass_fds=(r1, w2), env=env, stdin=subprocess.DEVNULL)
        os.close(r1)
        os.close(w2)
        self.tx, self.rx = Connection(w1, readable=False), Connection(r2, writable=False)

    def alive(self) -> bool:
        return self.proc.poll() is None

    def send(self, cmd: str, arg=None) -> None:
        self.tx.send((cmd, arg))

    def recv(self):
        try:
            status, value = self.rx.recv()
        except EOFError:
            raise RuntimeError(f"an environment worker exited (exit code {self.proc.poll()})") from None
        if status == "error":
            raise RuntimeError(f"environment worker: {value}")
        return value

    def stop(self) -> None:
        try:
            self.send("exit")
        except (BrokenPipeError, OSError):
            pass
        try:
            self.proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        self.tx.close()
        self.rx.close()


_idle: list[_WorkerProcess] = []


def _acquire() -> _WorkerProcess:
    while _idle:
        w = _idle.pop()
        if w.alive():
            return w
    return _WorkerProcess()


@atexit.register
def stop_workers() -> None:
    """Stop every idle worker process (run at exit)."""
    while _idle:
        _idle.pop().stop()


class WorkerEnvSet:
    """An :class:`EnvSet` living in a worker process. ``send_step`` / ``recv_step`` let several workers execute
    their chunks at the same time."""

    def __init__(self, task: Task, seeds: Sequence[int], split: str):
        self.worker = _acquire()
        try:
            self.worker.send("open", (task, [int(s) for s in seeds], split))
            self.worker.recv()
        except BaseException:
            self.close()
            raise

    def reset(self) -> list[dict]:
        self.worker.send("reset")
        return self.worker.recv()

    def send_step(self, chunks: dict[int, np.ndarray]) -> None:
        self.worker.send("step", chunks)

    def recv_step(self) -> dict[int, tuple[list[dict], bool]]:
        return self.worker.recv()

    def step_chunks(self, chunks: dict[int, np.ndarray]) -> dict[int, tuple[list[dict], bool]]:
        self.send_step(chunks)
        return self.recv_step()

    def episodes(self) -> list[Episode]:
        self.worker.send("episodes")
        return self.worker.recv()

    def close(self) -> None:
        """Release the environments; the worker goes back to the idle pool (or is stopped if it is broken)."""
        w, self.worker = self.worker, None
        if w is None:
            return
        try:
            w.send("release")
            w.recv()
            _idle.append(w)
        except (RuntimeError, BrokenPipeError, OSError):
            w.stop()


def eval_workers(task: Task, n_envs: int) -> int:
    """How many worker processes a rollout of ``n_envs`` environments of ``task`` uses (0: none)."""
    env = os.environ.get("MORE_EVAL_WORKERS")
    w = int(env) if env else int(getattr(task, "eval_workers", 1))
    w = min(w, n_envs)
    return w if w > 1 else 0


class EnvGroup:
    """All environments of a rollout: in this process, or split over ``workers`` processes (contiguous shares, so
    that the global order, and with it every policy batch, is the same either way)."""

    def __init__(self, task: Task, seeds: Sequence[int], split: str, workers: int = 0):
        seeds = list(seeds)
        if workers <= 1:
            self.parts = [EnvSet(task, seeds, split)]
            self.bounds = [(0, len(seeds))]
        else:
            cuts = np.linspace(0, len(seeds), workers + 1).round().astype(int)
            self.bounds = [(int(a), int(b)) for a, b in zip(cuts[:-1], cuts[1:]) if b > a]
            self.parts = []
            try:
                for a, b in self.bounds:
                    self.parts.append(WorkerEnvSet(task, seeds[a:b], split))
            except BaseException:
                self.close()
                raise

    def reset(self) -> list[dict]:
        return [o for p in self.parts for o in p.reset()]

    def step_chunks(self, chunks: dict[int, np.ndarray]) -> dict[int, tuple[list[dict], bool]]:
        """``chunks`` and the result are keyed by global environment index."""
        shares = [{i - a: c for i, c in chunks.items() if a <= i < b} for a, b in self.bounds]
        out: dict[int, tuple[list[dict], bool]] = {}
        for p, share in zip(self.parts, shares):  # every worker steps at once ...
            if share:
                p.send_step(share)
        for p, share, (a, _) in zip(self.parts, shares, self.bounds):  # ... then the results are gathered
            if share:
                out.update({a + i: r for i, r in p.recv_step().items()})
        return out

    def episodes(self) -> list[Episode]:
        return [e for p in self.parts for e in p.episodes()]

    def close(self) -> None:
        for p in self.parts:
            p.close()
