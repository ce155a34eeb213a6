"""Push-Pillars specifics: the route rule (no simulator), the demo-split resets, and the pillars and the finish
line in the simulation. What it shares with Push-Wall (resets, expert on every route, lavapipe, rendering) is
tested in test_maniskill_tasks.py.

The simulation tests need ``mani-skill`` (skipped without it)."""

import numpy as np
import pytest

from more_plugins.maniskill_tasks import pillars_geometry as PG


@pytest.fixture(scope="module")
def task():
    from more_plugins.maniskill_tasks.task import PushPillarsTask

    return PushPillarsTask()


def _route(y_route: float, y0: float = 0.0, n: int = 40) -> np.ndarray:
    """A hand-made cube path like the expert's: sideways to ``y_route`` behind the pillars, then forward."""
    a = np.stack([np.linspace(-0.18, -0.13, n // 4), np.linspace(y0, y_route, n // 4)], 1)
    b = np.stack([np.linspace(-0.13, 0.10, n - n // 4), np.full(n - n // 4, y_route)], 1)
    return np.vstack([a, b])


# ------------------------------------------------------------------------------------------ no simulator
def test_route_rule_reads_the_first_crossing_of_the_pillar_line_by_intervals():
    """The geometry rule: the interval of the cube's y where it first crosses x = -0.06 going forward gives the
    route; None if it never crosses or crosses where a pillar stands; the boundaries are the pillar surfaces."""
    assert PG.MODES == ("L", "LG", "RG", "R")
    for mode, y in [("L", -0.18), ("LG", -0.051), ("RG", 0.051), ("R", 0.19), ("L", -0.25), ("R", 0.12),
                    ("LG", -0.09), ("RG", 0.01)]:
        assert PG.mode_of_trajectory(_route(y)) == mode, (mode, y)
    # a z column (the privileged states' cube position) is ignored
    xyz = np.hstack([_route(0.051), np.full((40, 1), 0.02)])
    assert PG.mode_of_trajectory(xyz) == "RG"
    # never reaches the pillar line: unlabeled (also a path that only moves sideways, or one sample)
    assert PG.mode_of_trajectory(_route(-0.18)[:12]) is None
    assert PG.mode_of_trajectory(np.stack([np.full(20, -0.18), np.linspace(0, 0.2, 20)], 1)) is None
    assert PG.mode_of_trajectory(np.array([[-0.18, 0.0]])) is None
    # over a pillar (within its radius of its centre): unlabeled
    for y in PG.PILLAR_YS:
        assert PG.mode_of_trajectory(_route(y + 0.005)) is None
    # the interval boundaries
    r = PG.PILLAR_RADIUS
    assert PG.mode_of_crossing(-0.102 - r - 1e-4) == "L" and PG.mode_of_crossing(-0.102 + r + 1e-4) == "LG"
    assert PG.mode_of_crossing(-r - 1e-4) == "LG" and PG.mode_of_crossing(r + 1e-4) == "RG"
    assert PG.mode_of_crossing(0.102 - r - 1e-4) == "RG" and PG.mode_of_crossing(0.102 + r + 1e-4) == "R"
    # the first forward crossing counts, interpolated between samples (a later crossing elsewhere does not)
    xy = np.array([[-0.07, -0.04], [-0.05, -0.06], [-0.07, 0.19], [-0.05, 0.19]])
    assert PG.crossing_y(xy, x=PG.PILLAR_X) == pytest.approx(-0.05)
    assert PG.mode_of_trajectory(xy) == "LG"


# ------------------------------------------------------------------------------------------- simulation
@pytest.mark.maniskill
def test_demo_resets_perturb_the_start_and_other_splits_are_refused(task):
    """The demo split perturbs the cube's start within (+-0.005, +-0.01), differently per seed; an unknown split
    is refused by name."""
    env = task.make_env("demo")
    try:
        starts = np.stack([env.reset(seed=s)[1]["state"][:2] for s in range(5)])
        assert np.all(np.abs(starts - PG.CUBE_START) <= [0.005 + 1e-4, 0.01 + 1e-4])
        assert len({round(float(x), 5) for x in starts[:, 0]}) == 5
    finally:
        env.close()
    with pytest.raises(ValueError, match="Push-Pillars reset split"):
        task.make_env("train")


@pytest.mark.maniskill
def test_the_pillars_block_the_cube_and_success_is_the_finish_line(task):
    """A cube pushed straight at the centre pillar stops against it (until the pusher gives up the push);
    a cube put down just beyond the finish line succeeds (and ends the episode), one just before it does not."""
    from more_plugins.maniskill_tasks.expert import PolylinePusher, PusherStyle, push_pillars_obstacles

    env = task.make_env("eval")
    try:
        _, info = env.reset(seed=0, options={"cube_pose": (-0.18, 0.0, 0.0)})
        pusher = PolylinePusher([[-0.18, 0.0], [0.10, 0.0]], push_pillars_obstacles(), PusherStyle())
        xs, pushed = [], False
        for _ in range(80):
            _, _, terminated, _, info = env.step(pusher(info["state"]))
            assert not terminated
            pushed = pushed or pusher.phase == "push"
            if pushed and pusher.phase != "push":  # the push along the centre line ended: the cube is stuck
                break
            xs.append(info["state"][0])
        touching = PG.PILLAR_X - PG.PILLAR_RADIUS - PG.CUBE_HALF_SIZE  # the cube's centre when it touches it
        assert pushed and touching - 0.01 < max(xs) < touching + 0.003
        idle = np.array([0.0, 0.0, 0.0, -1.0], dtype=np.float32)
        env.reset(seed=0, options={"cube_pose": (PG.FINISH_X - 0.01, 0.0, 0.0)})
        _, _, terminated, _, info = env.step(idle)
        assert not terminated and info["is_success"] is False
        assert info["goal_dist"] == pytest.approx(0.01, abs=2e-3)
        env.reset(seed=0, options={"cube_pose": (PG.FINISH_X + 0.01, 0.2, 0.3)})
        _, _, terminated, _, info = env.step(idle)
        assert terminated and info["is_success"] is True and info["goal_dist"] == 0.0
    finally:
        env.close()
