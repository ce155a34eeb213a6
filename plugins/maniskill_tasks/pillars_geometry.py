"""Push-Pillars geometry: the scene's numbers (docs: shared/design/tasks.md, "Push-Pillars"), the resets and the
route rule. The state layout (cube pose, TCP position) and the observation are those of Push-Wall
(:mod:`.geometry`).

World frame as in Push-Wall: the table top is ``z = 0``, ``+x`` points away from the robot (Panda base at
``x = -0.615``), ``+y`` to the robot's left. The cube starts at ``(-0.18, 0)``; three thin vertical cylinders
(radius 0.006, 0.04 high) stand on the *pillar line* ``x = -0.06`` at ``y = -0.102, 0, +0.102``. The task is done
when the cube's centre crosses the *finish line* ``x = 0.06`` with the cube on the table. There are four ways past
the pillars, named by the cube's ``y`` where its centre first crosses the pillar line going forward:

==========  ==============================  ===================  ==========================
route       interval of the crossing ``y``  expert's route ``y``  where
==========  ==============================  ===================  ==========================
``"L"``     ``y < -0.108``                  ``-0.18``            outside the ``-y`` pillar
``"LG"``    ``-0.096 < y < -0.006``         ``-0.051``           the gap on the ``-y`` side
``"RG"``    ``+0.006 < y < +0.096``         ``+0.051``           the gap on the ``+y`` side
``"R"``     ``y > +0.108``                  ``+0.19``            outside the ``+y`` pillar
==========  ==============================  ===================  ==========================

The interval boundaries are the pillars' surfaces (centre +- radius). A crossing within a pillar's radius of its
centre (``|y - y_pillar| <= 0.006``) is unlabeled: a cube can only get there over or through a pillar, which is not
one of the routes; so is a trajectory that never crosses the pillar line. (A cube centre that passes a pillar
without touching it stays at least half a cube side, 0.02, plus the radius from the pillar's centre, so real
crossings lie well inside the intervals.)
"""

from __future__ import annotations

import numpy as np

from .geometry import (  # noqa: F401  (re-exported: the shared state layout)
    CUBE_HALF_SIZE,
    OBS_DIM,
    ROBOT_ROOT,
    STATE_CUBE_POS,
    STATE_CUBE_QUAT,
    STATE_DIM,
    STATE_TCP_POS,
    crossing_y,
    perturbed_pose,
)

#: the routes, in the order of the classifier's logits: from the -y side to the +y side
MODES = ("L", "LG", "RG", "R")

CUBE_START = np.array([-0.18, 0.0])
PILLAR_X = -0.06
PILLAR_YS = (-0.102, 0.0, 0.102)
PILLAR_RADIUS = 0.006
PILLAR_HEIGHT = 0.04
#: (3, 2) the pillars' axes in the xy plane
PILLAR_CENTERS = np.array([[PILLAR_X, y] for y in PILLAR_YS])
FINISH_X = 0.06

#: half-widths of the uniform reset perturbations per split: cube x, cube y (m), cube yaw (rad). The same as
#: Push-Wall's: the held-out evaluation resets move the cube sideways only, the demonstrations also a little
#: forward/back and in yaw.
PERTURBATIONS = {
    "eval": (0.0, 0.01, 0.0),
    "eval_wide": (0.0025, 0.01, 0.025),  # robustness checks: half the demonstrations' extra x and yaw range
    "demo": (0.005, 0.01, 0.05),
}

#: where the expert's route runs past the pillars (the cube's y on the pillar line), per mode: the gap routes
#: through the middle of their gap, the outer ones about 0.08 beyond the outer pillars
ROUTE_Y = {"L": -0.18, "LG": -0.051, "RG": 0.051, "R": 0.19}

#: the open intervals of the crossing y per route (see the module docstring)
MODE_INTERVALS = {
    "L": (-np.inf, PILLAR_YS[0] - PILLAR_RADIUS),
    "LG": (PILLAR_YS[0] + PILLAR_RADIUS, PILLAR_YS[1] - PILLAR_RADIUS),
    "RG": (PILLAR_YS[1] + PILLAR_RADIUS, PILLAR_YS[2] - PILLAR_RADIUS),
    "R": (PILLAR_YS[2] + PILLAR_RADIUS, np.inf),
}


def sample_cube_pose(split: str, rng: np.random.Generator) -> np.ndarray:
    """``(x, y, yaw)`` of the cube for one reset of ``split``."""
    return perturbed_pose(CUBE_START, PERTURBATIONS, split, rng, "Push-Pillars")


def mode_of_crossing(y: float | None) -> str | None:
    """The route of a crossing of the pillar line at ``y`` (``None``: no crossing, or over a pillar)."""
    if y is None:
        return None
    for mode, (lo, hi) in MODE_INTERVALS.items():
        if lo < y < hi:
            return mode
    return None


def mode_of_trajectory(cube_xy: np.ndarray) -> str | None:
    """The geometry mode rule: the route of the cube's first forward crossing of the pillar line ``x = -0.06``
    (its y linearly interpolated between samples), by :data:`MODE_INTERVALS`; ``None`` when the cube never
    crosses or crosses where a pillar stands."""
    return mode_of_crossing(crossing_y(np.asarray(cube_xy, dtype=float)[:, :2], x=PILLAR_X))
