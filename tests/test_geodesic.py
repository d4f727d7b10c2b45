"""The geodesic distance field (jcbf.rollout.geodesic) against exact lengths: the straight
line with no obstacle in the way, and the shortest path around one disk (two tangents and
the arc between them)."""

from __future__ import annotations

import math

import jax.numpy as jnp
import numpy as np
from conftest import optimised_jit
from hypothesis import given, settings
from hypothesis import strategies as st

from jcbf.rollout import geodesic

SIZE = 96
LOWER, UPPER = jnp.array([-3.0, -3.0]), jnp.array([3.0, 3.0])
CELL = 6.0 / (SIZE - 1)


@optimised_jit  # each example relaxes a whole field: run time, not compile time
def _distance(point, goal, centre, radius, present, clearance):
    field = geodesic.distance_field(goal, centre[None], radius[None], present[None],
                                    clearance, LOWER, UPPER, size=SIZE)
    return geodesic.geodesic_distance(field, point, goal)


def around_disk(a, b, centre, radius):
    """The exact shortest path from a to b that stays outside the disk (centre, radius):
    the segment when it misses the disk, else tangent + arc + tangent."""
    a, b, c = (np.asarray(x, float) for x in (a, b, centre))
    ab = b - a
    t = np.clip(np.dot(c - a, ab) / np.dot(ab, ab), 0.0, 1.0)
    if np.linalg.norm(a + t * ab - c) >= radius:
        return float(np.linalg.norm(ab))
    da, db = np.linalg.norm(a - c), np.linalg.norm(b - c)
    angle = math.acos(np.clip(np.dot(a - c, b - c) / (da * db), -1.0, 1.0))
    arc = angle - math.acos(radius / da) - math.acos(radius / db)
    return math.sqrt(da**2 - radius**2) + math.sqrt(db**2 - radius**2) + radius * arc


points = st.tuples(st.floats(-2.5, 2.5), st.floats(-2.5, 2.5))


@settings(max_examples=20, deadline=None)
@given(points, points)
def test_free_space_is_the_straight_line(point, goal):
    got = float(_distance(jnp.array(point), jnp.array(goal), jnp.zeros(2), jnp.float32(0.5),
                          jnp.bool_(False), jnp.float32(0.15)))
    straight = math.dist(point, goal)
    # The 16-move grid metric overestimates a line by at most ~2.7%, plus the hops.
    assert straight - 1e-5 <= got <= 1.03 * straight + 2 * CELL


@settings(max_examples=20, deadline=None)
@given(st.floats(-0.6, 0.6), st.floats(-0.6, 0.6), st.floats(0.3, 0.8))
def test_around_one_disk_is_the_tangent_arc_tangent_length(ya, yb, radius):
    a, b, centre, clearance = (-2.2, ya), (2.2, yb), (0.0, 0.0), 0.15
    exact = around_disk(a, b, centre, radius + clearance)
    got = float(_distance(jnp.array(a), jnp.array(b), jnp.array(centre),
                          jnp.float32(radius), jnp.bool_(True), jnp.float32(clearance)))
    # Ends checked, not segments: a path may clip the disk by less than a cell.
    assert exact - 2 * CELL <= got <= 1.03 * exact + 2 * CELL
    assert got > math.dist(a, b) + 0.05  # the disk is in the way: longer than the line


def test_the_first_step_of_a_detour_is_shorter_around_and_longer_straight():
    """Pressed against a disk straight between it and its goal, an agent that moves
    sideways gets farther in a straight line and closer around the disk."""
    centre, radius, clearance, goal = (0.0, 0.0), 0.5, 0.15, (0.0, -2.0)
    pressed, aside = (0.0, 0.7), (0.45, 0.75)  # aside: sideways and a little back
    dist = lambda p: float(_distance(jnp.array(p), jnp.array(goal), jnp.array(centre),  # noqa: E731
                                     jnp.float32(radius), jnp.bool_(True),
                                     jnp.float32(clearance)))
    assert math.dist(aside, goal) > math.dist(pressed, goal)
    assert dist(aside) < dist(pressed) - 0.1
    exact = [around_disk(p, goal, centre, radius + clearance) for p in (pressed, aside)]
    assert exact[1] < exact[0]


def test_a_point_inside_an_obstacle_falls_back_to_the_straight_line():
    got = _distance(jnp.array([0.05, 0.0]), jnp.array([2.0, 0.0]), jnp.zeros(2),
                    jnp.float32(0.5), jnp.bool_(True), jnp.float32(0.15))
    np.testing.assert_allclose(float(got), 1.95, rtol=1e-6)


def test_layout_box_covers_points_and_disks():
    lower, upper = geodesic.layout_box(
        jnp.array([[0.0, 0.0], [1.0, 2.0]]), jnp.array([[3.0, 0.0], [9.0, 9.0]]),
        jnp.array([0.5, 1.0]), jnp.array([True, False]), margin=0.25)
    np.testing.assert_allclose(lower, [-0.25, -0.75])
    np.testing.assert_allclose(upper, [3.75, 2.25])
