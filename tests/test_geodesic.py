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


def test_a_closed_wall_leaves_the_far_side_unreached():
    """A row of overlapping disks across the whole box, 0.3 m (about 5 cells) thick at its
    notches: no free node below it is reached from a goal above it (a value must not
    ride several moves of one relaxation round through blocked nodes)."""
    xs = jnp.arange(-3.2, 3.21, 0.4)
    centres = jnp.stack([xs, jnp.zeros_like(xs)], axis=-1)
    radii, present = jnp.full(xs.shape, 0.25), jnp.ones(xs.shape, bool)
    field = optimised_jit(lambda: geodesic.distance_field(
        jnp.array([0.0, 2.0]), centres, radii, present, 0.0, LOWER, UPPER, size=SIZE))()
    values = np.asarray(field.values)
    nodes_y = np.asarray(field.origin)[1] + float(field.cell) * np.arange(SIZE)
    below = nodes_y < -0.3  # the wall's disks reach y = -0.25
    assert np.isfinite(values[:, ~below]).any()  # the goal's side is reached
    assert not np.isfinite(values[:, below]).any()


def test_narrow_passage_wall_at_64_cells_is_crossed_only_through_the_gap_or_round_an_end():
    """narrow_passage's wall on the ES fitness' 64 x 64 grid (cells of 0.14 m): a path
    from below the wall to above crosses y = 0 through the 0.1 m free channel at x = 0 or
    beyond an end disk (|x| >= 3.9 + 0.15), so its length is at least the shorter of the
    two broken lines through those points (less the grid's two-cell tolerance); and the
    channel, narrower than a cell, stays open: from just below the gap the distance is at
    most the free polyline's straight up the channel and on to the goal."""
    from jcbf.scenarios import get_scenario

    scenario = get_scenario("narrow_passage")
    obstacles = jnp.asarray(scenario.obstacles, jnp.float32)
    radii = jnp.asarray(scenario.obstacle_radii, jnp.float32)
    present = jnp.ones(obstacles.shape[:1], bool)
    points = jnp.asarray(np.concatenate([scenario.starts, scenario.goals]), jnp.float32)
    lower, upper = geodesic.layout_box(points, obstacles, radii, present)
    start, goal = np.array([-3.0, -0.7]), np.array([-1.0, 2.0])

    below_gap = np.array([0.0, -0.7])

    @optimised_jit
    def distances():
        field = geodesic.distance_field(jnp.asarray(goal), obstacles, radii, present, 0.15,
                                        lower, upper, size=64)
        at = lambda p: geodesic.geodesic_distance(field, jnp.asarray(p), jnp.asarray(goal))  # noqa: E731
        return at(start), at(below_gap), field.cell

    crossings = [np.array([x, 0.0]) for x in (-4.05, -0.05, 0.05, 4.05)]
    bound = min(np.linalg.norm(start - c) + np.linalg.norm(c - goal) for c in crossings)
    got, through, cell = (float(v) for v in distances())
    assert got >= bound - 2 * cell, (got, bound)
    # (0, -0.7) -> (0, 0.7) along x = 0 (0.7 m from both gap disks' centres, 0.05 m
    # clear of their 0.65 m inflation) -> the goal (0.99 m from the left disk's centre at
    # its closest): a free path of 1.4 + 1.64 m; round the wall's end is over 8 m.
    polyline = 1.4 + float(np.linalg.norm(goal - np.array([0.0, 0.7])))
    assert through <= 1.03 * polyline + 2 * cell, (through, polyline)
