"""Demonstration sets from a task's scripted experts, with per-episode mode annotations."""

from __future__ import annotations

from ..eval.rollout import run_expert
from ..plugin_api.interfaces import Task
from ..progress import progress_bar
from .episodes import Episode


def generate_demos(task: Task, per_mode: dict[str, int], seed: int = 0, split: str = "demo",
                   max_attempts_factor: int = 3) -> tuple[list[Episode], dict]:
    """Run the expert of each mode until ``per_mode[mode]`` episodes are kept.

    An episode is kept only if it completed the task *and* the task's geometry rule gives it the intended
    mode, so the annotation stored with it is trustworthy. Reset seeds are ``seed * 1_000_000 + i`` and are
    recorded in each episode's metadata. Returns the episodes and a summary of what was rejected."""
    for m in per_mode:
        if m not in task.modes:
            raise ValueError(f"unknown mode {m!r} for task {task.name!r}; modes are {list(task.modes)}")
    kept: list[Episode] = []
    stats = {m: {"kept": 0, "failed": 0, "wrong_mode": 0} for m in per_mode}
    counter = 0
    total = sum(per_mode.values())
    with progress_bar(total=total, description=f"demos ({task.name})") as bar:
        for mode, n in per_mode.items():
            attempts = 0
            while stats[mode]["kept"] < n:
                attempts += 1
                if attempts > max_attempts_factor * n + 10:
                    raise RuntimeError(f"the {mode!r} expert of {task.name!r} keeps failing: {stats[mode]}")
                reset_seed = seed * 1_000_000 + counter
                counter += 1
                ep = run_expert(task, mode, reset_seed, split=split)
                if not ep.success:
                    stats[mode]["failed"] += 1
                    continue
                if task.geometry_mode(ep) != mode:
                    stats[mode]["wrong_mode"] += 1
                    continue
                ep.annotation = mode
                kept.append(ep)
                stats[mode]["kept"] += 1
                bar.advance(1)
    return kept, stats
