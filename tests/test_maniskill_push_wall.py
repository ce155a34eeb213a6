"""The Push-Wall mode rule (no simulator). What Push-Wall shares with Push-Pillars (resets, expert, lavapipe,
rendering) is tested in test_maniskill_tasks.py."""

import numpy as np
import pytest

from more_plugins.maniskill_tasks import geometry as G


def test_mode_rule_is_the_side_where_the_cube_crosses_the_wall_plane():
    """The geometry rule: the sign of the cube's y where it first crosses x = 0; None if it never crosses or
    crosses where the wall stands."""
    xs = np.linspace(-0.12, 0.1, 30)
    bump = np.sin(np.linspace(0, np.pi, 30))
    assert G.mode_of_trajectory(np.stack([xs, -0.2 * bump], 1)) == "left"
    assert G.mode_of_trajectory(np.stack([xs, 0.2 * bump], 1)) == "right"
    assert G.mode_of_trajectory(np.stack([np.full(30, -0.12), np.linspace(0, 0.2, 30)], 1)) is None
    assert G.mode_of_trajectory(np.stack([xs, 0.01 * bump], 1)) is None
    # the first crossing counts, interpolated between samples
    y = G.crossing_y(np.array([[-0.01, -0.18], [0.01, -0.22], [-0.01, 0.2], [0.01, 0.2]]))
    assert y == pytest.approx(-0.20)
