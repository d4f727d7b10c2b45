"""Basin maps (jcbf.paper.basins) on a layout whose answer is known by hand: a lone agent
with one disk exactly between it and its goal."""

from __future__ import annotations

import numpy as np
from conftest import make_scenario

from jcbf.paper.basins import approach_starts, basin_map, lone_scenario
from jcbf.rollout.causes import CAUSES

# The disk sits on the line from start to goal; another agent that the map removes.
SCENARIO = make_scenario([[-2.0, 0.0], [3.0, 3.0]], [[2.0, 0.0], [3.0, 4.0]], [[0.0, 0.0]],
                         max_steps=300, perturb=0.1)


def test_approach_starts_avoid_obstacles_and_the_goal():
    starts = approach_starts(SCENARIO, 0, points=9, half_width=1.0)
    assert len(starts) == 81  # nothing to leave out around (-2, 0)
    near = make_scenario([[-0.8, 0.0]], [[2.0, 0.0]], [[0.0, 0.0]])
    starts = approach_starts(near, 0, points=9, half_width=1.0)
    gap = np.linalg.norm(starts - [0.0, 0.0], axis=1) - 0.15 - 0.5
    assert len(starts) < 81 and np.all(gap > 0)
    lone = lone_scenario(SCENARIO, 1)
    assert lone.num_agents == 1 and lone.perturb == 0.0
    np.testing.assert_array_equal(lone.starts, [[3.0, 3.0]])


def test_a_disk_on_the_line_traps_exactly_the_starts_on_the_line():
    # From a start on the axis the goal direction is the disk's normal: the QP's control
    # is 0 at the boundary (the static trap). Any start off the axis slides round it.
    result = basin_map(SCENARIO, cbfs={"(1, 1)": (1.0, 1.0, 1.0, 1.0)}, points=3,
                       half_width=0.5)
    starts, causes = result.starts[0], result.causes[0][0]
    on_axis = np.isclose(starts[:, 1], 0.0)
    names = np.array([CAUSES[k] for k in causes])
    assert set(names[on_axis]) == {"trapped"}
    assert set(names[~on_axis]) == {"reached"}
    shares = result.shares()["(1, 1)"]
    # Agent 1 (no obstacle in its way) reaches from all 9 of its starts.
    assert set(CAUSES[k] for k in result.causes[1][0]) == {"reached"}
    assert shares["trapped"] == 3 / 18 and shares["points"] == 18
