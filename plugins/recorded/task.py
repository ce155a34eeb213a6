"""The ``recorded`` task: a data-only task, for recordings of a real robot (or any setting without a simulator).

It has modes and nothing else: no environment, no scripted expert, no geometry rule. A spec with it edits from
recorded data (``data.source: demos`` or ``lerobot``) and evaluates offline (``eval.mode: offline``); the checks
that a simulated task makes against its environment's spaces are made against the recorded data instead.

    task:
      name: recorded
      options: {modes: [handle_first, blade_first], name: knife_handover_robot}
"""

from __future__ import annotations

from more_framework.plugin_api import Task


class NoSimulatorError(RuntimeError):
    """What a data-only task answers when something asks it for an environment or an expert."""


class RecordedTask(Task):
    """Modes of recorded episodes; ``simulated`` is False."""

    name = "recorded"
    simulated = False
    max_episode_steps = 1

    def __init__(self, modes: list[str], name: str | None = None):
        modes = [str(m) for m in modes or []]
        if len(modes) < 2 or len(set(modes)) != len(modes):
            raise ValueError(f"modes must name at least two distinct modes, got {modes}")
        self.modes = tuple(modes)
        if name:
            self.name = str(name)

    def make_env(self, split: str = "eval", render: bool = False):
        raise NoSimulatorError(f"task {self.name!r} is data-only (task: recorded): it has no simulator; evaluate "
                               "with eval.mode: offline")

    def make_expert(self, mode: str, rng):
        raise NoSimulatorError(f"task {self.name!r} is data-only: it has no scripted expert; record demonstrations")

    def geometry_mode(self, episode):
        return None  # no geometry: modes come from the recordings' annotations or a learned labeler
