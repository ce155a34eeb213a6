"""The ``geometry`` labeler: the task's own geometric mode rule applied to each trajectory."""

from __future__ import annotations

from collections.abc import Sequence

from more_framework.plugin_api import Episode, Labeler, Task


class GeometryLabeler(Labeler):
    """The task's geometry rule on the trajectory (e.g. Push-T: net angle of the agent about the T)."""

    name = "geometry"

    def __init__(self, require_success: bool = False):
        self.require_success = bool(require_success)

    def label(self, episodes: Sequence[Episode], task: Task) -> list[str | None]:
        out = []
        for e in episodes:
            if self.require_success and not e.success:
                out.append(None)
            else:
                out.append(task.geometry_mode(e))
        return out
