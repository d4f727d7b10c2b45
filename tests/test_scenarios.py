"""Tests of jcbf.scenarios: named layouts (checked geometrically), files, validation, CLI."""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from jcbf.cli.common import (
    add_scenario_arguments,
    cli_main,
    scenario_from_args,
    scenario_name_from_args,
)
from jcbf.common.errors import InputError
from jcbf.scenarios import (
    NAMED_SCENARIOS,
    Scenario,
    ScenarioError,
    get_scenario,
    load_scenario_file,
    random_scenario,
    scenario_to_json,
    validate_scenario,
    write_scenario_file,
)

DATA = Path(__file__).parent / "data"
REPO = Path(__file__).resolve().parents[1]
AGENT_DIAMETER = 0.3
# Single integrator, |u| <= 0.5 m/s per axis, dt = 0.05 s (DESIGN 1).
TRAVEL_PER_STEP = 0.5 * 0.05


# ---------------------------------------------------------------------------------------
# Independent geometry helpers (plain Python, not the module's code)
# ---------------------------------------------------------------------------------------


def point_segment_distance(p, a, b) -> float:
    p, a, b = (np.asarray(v, dtype=float) for v in (p, a, b))
    ab = b - a
    t = float(np.clip(np.dot(p - a, ab) / np.dot(ab, ab), 0.0, 1.0))
    return float(np.linalg.norm(p - (a + t * ab)))


def segments_intersect(a, b, c, d) -> bool:
    def orient(p, q, r):
        return (q[0] - p[0]) * (r[1] - p[1]) - (q[1] - p[1]) * (r[0] - p[0])

    return orient(a, b, c) * orient(a, b, d) < 0 and orient(c, d, a) * orient(c, d, b) < 0


def surface_gap(s: Scenario, k: int, q: int) -> float:
    d = math.dist(s.obstacles[k], s.obstacles[q])
    return d - s.obstacle_radii[k] - s.obstacle_radii[q]


def clearances(s: Scenario):
    """Smallest agent-agent and agent-obstacle clearances (distance minus radii)."""
    aa, ao = math.inf, math.inf
    for pts in (s.starts, s.goals):
        for i in range(len(pts)):
            for j in range(i):
                gap = math.dist(pts[i], pts[j]) - s.agent_radii[i] - s.agent_radii[j]
                aa = min(aa, gap)
            for k in range(s.num_obstacles):
                gap = math.dist(pts[i], s.obstacles[k]) - s.agent_radii[i] - s.obstacle_radii[k]
                ao = min(ao, gap)
    return aa, ao


# ---------------------------------------------------------------------------------------
# Named scenarios
# ---------------------------------------------------------------------------------------


def test_registry_names():
    assert list(NAMED_SCENARIOS) == [
        "poc",
        "narrow_passage",
        "ordering_passage",
        "cross",
        "singularity",
        "generalization",
        "cross_dense",
        "singularity_collinear",
    ]


@pytest.mark.parametrize("name", list(NAMED_SCENARIOS))
def test_named_scenario_is_valid_and_well_formed(name):
    s = NAMED_SCENARIOS[name]()
    assert validate_scenario(s) is not s
    assert s.name == name
    n, m = s.num_agents, s.num_obstacles
    assert s.starts.shape == (n, 2) and s.goals.shape == (n, 2)
    assert s.obstacles.shape == (m, 2)
    assert s.agent_radii.shape == (n,) and s.obstacle_radii.shape == (m,)
    for arr in (s.starts, s.goals, s.obstacles, s.agent_radii, s.obstacle_radii):
        assert arr.dtype == np.float64
    np.testing.assert_array_equal(s.agent_radii, 0.15)
    # The ordering passage's walls are two 2 m disks (convex: no notch to trap an agent).
    np.testing.assert_array_equal(s.obstacle_radii, 2.0 if name == "ordering_passage" else 0.5)
    assert len(s.description) > 80 and "\n" not in s.description
    # Deterministic base layout.
    t = NAMED_SCENARIOS[name]()
    np.testing.assert_array_equal(s.starts, t.starts)
    np.testing.assert_array_equal(s.obstacles, t.obstacles)


@pytest.mark.parametrize("name", list(NAMED_SCENARIOS))
def test_named_scenario_goals_are_reachable_in_time(name):
    s = NAMED_SCENARIOS[name]()
    # Worst-case jitter added to the per-axis travel; keep 20% of the step budget spare.
    per_axis = np.abs(s.goals - s.starts).max() + 2 * s.perturb
    assert per_axis <= 0.8 * TRAVEL_PER_STEP * s.max_steps
    lengths = np.linalg.norm(s.goals - s.starts, axis=1)
    if name == "generalization":
        assert lengths.min() >= 6.0  # the larger area
    elif name == "ordering_passage":
        assert np.all((lengths >= 6.0) & (lengths <= 6.5))  # around the 2 m disks' gap
    else:
        assert np.all((lengths >= 3.5) & (lengths <= 5.5))


@pytest.mark.parametrize("name", list(NAMED_SCENARIOS))
def test_named_scenario_survives_worst_case_perturbation(name):
    s = NAMED_SCENARIOS[name]()
    aa, ao = clearances(s)
    # Per-axis jitter of half-width p moves two points apart or together by <= 2 sqrt(2) p;
    # the common shift moves everything together and changes no distance.
    assert aa > 2 * math.sqrt(2) * s.perturb + 0.05
    assert ao > math.sqrt(2) * (s.perturb + s.obstacle_perturb) + 0.05
    rng = np.random.default_rng(0)
    for _ in range(50):
        jitter = lambda shape, h: rng.uniform(-h, h, size=shape)
        shift = jitter(2, s.shift)
        moved = dataclasses.replace(
            s,
            starts=s.starts + jitter(s.starts.shape, s.perturb) + shift,
            goals=s.goals + jitter(s.goals.shape, s.perturb) + shift,
            obstacles=s.obstacles + jitter(s.obstacles.shape, s.obstacle_perturb) + shift,
        )
        validate_scenario(moved)


def test_poc_layout():
    s = get_scenario("poc")
    assert (s.num_agents, s.num_obstacles) == (4, 4)
    top = s.obstacles[:, 1] + s.obstacle_radii
    bottom = s.obstacles[:, 1] - s.obstacle_radii
    assert s.starts[:, 1].min() - s.perturb > top.max() + 0.5
    assert s.goals[:, 1].max() + s.perturb < bottom.min() - 0.5
    assert s.perturb == pytest.approx(0.2, abs=0.05) and s.obstacle_perturb == 0
    # Obstacles form one row; neighbours in x order are 0-1, 1-2, 2-3.
    assert list(np.argsort(s.obstacles[:, 0])) == [0, 1, 2, 3]
    assert AGENT_DIAMETER < surface_gap(s, 2, 3) < 2 * AGENT_DIAMETER
    for k in (0, 1):
        assert surface_gap(s, k, k + 1) >= 2 * AGENT_DIAMETER + 0.1
    # The shuffled goal order makes some straight paths cross.
    crossings = [
        (i, j)
        for i in range(4)
        for j in range(i)
        if segments_intersect(s.starts[i], s.goals[i], s.starts[j], s.goals[j])
    ]
    assert len(crossings) >= 2
    # Some agent's straight path heads through the narrow gap.
    gap_centre = (s.obstacles[2] + s.obstacles[3]) / 2
    assert (
        min(
            point_segment_distance(gap_centre, a, b) for a, b in zip(s.starts, s.goals, strict=True)
        )
        < 0.1
    )


def test_narrow_passage_layout():
    s = get_scenario("narrow_passage")
    assert s.num_agents == 4 and s.obstacle_perturb == 0
    assert s.perturb == pytest.approx(0.1, abs=0.05)
    wall = np.flatnonzero(np.abs(s.obstacles[:, 1]) < 1e-9)
    order = wall[np.argsort(s.obstacles[wall, 0])]
    gaps = [surface_gap(s, k, q) for k, q in zip(order[:-1], order[1:], strict=True)]
    open_gaps = [i for i, g in enumerate(gaps) if g > 0]
    assert len(open_gaps) == 1, gaps
    (gi,) = open_gaps
    assert AGENT_DIAMETER < gaps[gi] < 2 * AGENT_DIAMETER
    # Going around the wall is a big detour: it reaches well past every start and goal.
    left = s.obstacles[order[0], 0] - s.obstacle_radii[order[0]]
    right = s.obstacles[order[-1], 0] + s.obstacle_radii[order[-1]]
    xs = np.concatenate([s.starts[:, 0], s.goals[:, 0]])
    assert left < xs.min() - 2.5 and right > xs.max() + 2.5
    k, q = order[gi], order[gi + 1]
    gap_point = (s.obstacles[k] + s.obstacles[q]) / 2
    # Each agent crosses the wall.
    assert np.all(np.sign(s.starts[:, 1]) == -np.sign(s.goals[:, 1]))
    near = [
        point_segment_distance(gap_point, a, b) < 0.5
        for a, b in zip(s.starts, s.goals, strict=True)
    ]
    assert sum(near) >= 2


def test_cross_layout():
    s = get_scenario("cross")
    assert s.num_agents == 4
    # Least-squares meeting point of the 4 lines, then the segments' distance to it.
    a_rows, b_rows = [], []
    for a, b in zip(s.starts, s.goals, strict=True):
        d = (b - a) / np.linalg.norm(b - a)
        proj = np.eye(2) - np.outer(d, d)
        a_rows.append(proj)
        b_rows.append(proj @ a)
    c = np.linalg.solve(sum(a_rows), sum(b_rows))
    for a, b in zip(s.starts, s.goals, strict=True):
        assert point_segment_distance(c, a, b) < 0.1
    radius = np.linalg.norm(s.starts - c, axis=1)
    np.testing.assert_allclose(radius, 2.2, atol=0.2)
    angles = np.sort(np.degrees(np.arctan2(*(s.starts - c).T[::-1])) % 360)
    np.testing.assert_allclose(np.diff(angles), 90.0, atol=1.0)
    np.testing.assert_allclose(s.goals, 2 * c - s.starts, atol=1e-9)


def test_singularity_collinear_layout():
    s = get_scenario("singularity_collinear")
    assert s.perturb == 0 and s.obstacle_perturb == 0 and s.shift > 0
    used = set()
    for a, b in zip(s.starts, s.goals, strict=True):
        ab = b - a
        found = []
        for k, o in enumerate(s.obstacles):
            ao = o - a
            cross = ab[0] * ao[1] - ab[1] * ao[0]
            t = np.dot(ao, ab) / np.dot(ab, ab)
            if abs(cross) <= 1e-9 and 0 < t < 1:
                found.append(k)
        assert len(found) == 1
        used.add(found[0])
    assert len(used) == s.num_agents  # one obstacle per agent


def test_generalization_layout():
    s = get_scenario("generalization")
    assert s.num_obstacles == 8 and s.max_steps == 750
    assert s.perturb > 0 and s.obstacle_perturb > 0
    rows = sorted(set(np.round(s.obstacles[:, 1], 6)))
    assert len(rows) == 2
    row_x = [np.sort(s.obstacles[np.isclose(s.obstacles[:, 1], y), 0]) for y in rows]
    assert all(len(x) == 4 for x in row_x)
    # Staggered: no obstacle sits directly behind one in the other row.
    assert np.abs(row_x[0][:, None] - row_x[1][None, :]).min() > 0.5
    assert s.starts[:, 1].min() > max(rows) + 1 and s.goals[:, 1].max() < min(rows) - 1


# ---------------------------------------------------------------------------------------
# Files: round trip and fixtures
# ---------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", list(NAMED_SCENARIOS))
def test_json_round_trip(tmp_path, name):
    s = get_scenario(name)
    data = scenario_to_json(s)
    assert json.loads(json.dumps(data)) == data  # plain JSON types only
    path = tmp_path / f"{name}.json"
    write_scenario_file(s, path)
    back = load_scenario_file(path)
    for field in dataclasses.fields(Scenario):
        want, got = getattr(s, field.name), getattr(back, field.name)
        if isinstance(want, np.ndarray):
            assert got.dtype == np.float64
            np.testing.assert_array_equal(got, want)
        else:
            assert got == want
    assert get_scenario(path=str(path)).num_agents == s.num_agents


def test_fixture_file_loads_with_defaults():
    s = get_scenario(path=DATA / "swap4.json")
    assert s.name == "swap4" and s.num_agents == 4 and s.num_obstacles == 0
    assert s.obstacles.shape == (0, 2) and s.obstacle_radii.shape == (0,)
    np.testing.assert_array_equal(s.agent_radii, 0.15)
    assert (s.max_steps, s.perturb, s.obstacle_perturb, s.shift) == (500, 0.0, 0.0, 0.0)


def test_per_item_radii_override_scalars(tmp_path):
    path = tmp_path / "radii.json"
    data = dict(
        GOOD, agent_radius=0.2, agent_radii=[0.1, 0.2, 0.3, 0.15], obstacle_radii=[0.4, 0.6]
    )
    path.write_text(json.dumps(data))
    s = load_scenario_file(path)
    np.testing.assert_array_equal(s.agent_radii, [0.1, 0.2, 0.3, 0.15])
    np.testing.assert_array_equal(s.obstacle_radii, [0.4, 0.6])


def test_touching_is_not_overlapping(tmp_path):
    path = tmp_path / "touch.json"
    data = dict(GOOD, starts=[[0.0, 2.0], [0.5, 2.0]], goals=[[0.0, -2.0], [0.5, -2.0]])
    data["agent_radii"] = [0.25, 0.25]
    path.write_text(json.dumps(data))
    assert load_scenario_file(path).num_agents == 2


def test_obstacles_may_overlap(tmp_path):
    path = tmp_path / "wall.json"
    path.write_text(json.dumps(dict(GOOD, obstacles=[[0.0, 0.0], [0.3, 0.0], [0.3, 0.0]])))
    assert load_scenario_file(path).num_obstacles == 3


# ---------------------------------------------------------------------------------------
# Bad files
# ---------------------------------------------------------------------------------------

GOOD = {
    "name": "good",
    "starts": [[-1.5, 2.0], [-0.5, 2.0], [0.5, 2.0], [1.5, 2.0]],
    "goals": [[-1.5, -2.0], [-0.5, -2.0], [0.5, -2.0], [1.5, -2.0]],
    "obstacles": [[-1.0, 0.0], [1.0, 0.0]],
}


def edit(**changes):
    """GOOD with keys replaced (value None deletes the key), serialised to JSON text."""
    data = json.loads(json.dumps(GOOD))
    for key, value in changes.items():
        if value is None:
            data.pop(key)
        else:
            data[key] = value
    return json.dumps(data)


def edit_point(field, i, point, **extra):
    data = json.loads(json.dumps(GOOD))
    data[field][i] = point
    data.update(extra)
    return json.dumps(data)


BAD_FILES = [
    ("malformed", '{"name": "x",\n "starts": [[0, 0]]\n "goals": []}', "malformed JSON at line 3"),
    ("trailing_comma", '{"name": "x", }', "malformed JSON at line 1, column"),
    ("top_level_list", "[[0, 0]]", "top level must be a JSON object, got an array"),
    ("missing_goals", edit(goals=None), "missing required keys 'goals'"),
    ("missing_obstacles", edit(obstacles=None), "missing required keys 'obstacles'"),
    ("unknown_key", edit(start=[[0, 0]], radius=1), "unknown keys 'radius', 'start'"),
    ("name_not_string", edit(name=5), "name must be a non-empty string"),
    ("starts_not_list", edit(starts={"x": 0}), "starts must be an array of [x, y] points"),
    ("point_of_three", edit_point("starts", 1, [0, 1, 2]), "starts[1] must be [x, y]"),
    ("point_not_list", edit_point("obstacles", 1, 3.0), "obstacles[1] must be [x, y]"),
    ("coord_string", edit_point("goals", 0, [0, "1"]), "goals[0][1] must be a number"),
    ("coord_bool", edit_point("obstacles", 1, [True, 0]), "obstacles[1][0] must be a number"),
    ("coord_nan", edit_point("starts", 2, [0.5, math.nan]), "starts[2][1] is not finite"),
    ("coord_inf", edit_point("goals", 0, [-math.inf, 0]), "goals[0][0] is not finite"),
    (
        "coord_overflow",
        edit(obstacles=[[0, 0], [1e308, 0]]).replace("1e+308", "1e999"),
        "obstacles[1][0] is not finite",
    ),
    ("count_mismatch", edit(goals=GOOD["goals"][:3]), "goals has 3 entries but starts has 4"),
    ("zero_agents", edit(starts=[], goals=[]), "starts is empty"),
    (
        "negative_radius",
        edit(agent_radii=[0.15, -0.1, 0.15, 0.15]),
        "agent_radii[1] must be > 0, got -0.1",
    ),
    ("radii_count", edit(agent_radii=[0.15] * 3), "agent_radii has 3 entries but starts has 4"),
    (
        "obstacle_radii_count",
        edit(obstacle_radii=[0.5]),
        "obstacle_radii has 1 entries but obstacles has 2",
    ),
    (
        "obstacle_radius_nan",
        edit(obstacle_radii=[0.5, math.nan]),
        "obstacle_radii[1] is not finite",
    ),
    ("zero_scalar_radius", edit(obstacle_radius=0), "obstacle_radius must be > 0, got 0"),
    ("radius_bool", edit(agent_radius=True), "agent_radius must be a number, got a boolean"),
    ("negative_perturb", edit(perturb=-0.1), "perturb must be >= 0, got -0.1"),
    ("shift_string", edit(shift="0.5"), "shift must be a number, got a string"),
    ("obstacle_perturb_inf", edit(obstacle_perturb=math.inf), "obstacle_perturb is not finite"),
    ("max_steps_zero", edit(max_steps=0), "max_steps must be >= 1, got 0"),
    ("max_steps_float", edit(max_steps=2.5), "max_steps must be an integer >= 1"),
    ("max_steps_bool", edit(max_steps=True), "max_steps must be an integer >= 1"),
    ("description_list", edit(description=["a"]), "description must be a string"),
    (
        "starts_overlap",
        edit_point("starts", 2, [-1.3, 2.0]),
        "starts[2] overlaps starts[0] (distance 0.200 m < 0.300 m)",
    ),
    (
        "start_in_obstacle",
        edit_point("starts", 1, [-0.6, 0.3]),
        "starts[1] overlaps obstacles[0]",
    ),
    ("goals_overlap", edit_point("goals", 3, [-0.5, -2.1]), "goals[3] overlaps goals[1]"),
    ("goal_in_obstacle", edit_point("goals", 0, [1.0, -0.6]), "goals[0] overlaps obstacles[1]"),
]


@pytest.mark.parametrize(
    ("text", "expected"), [b[1:] for b in BAD_FILES], ids=[b[0] for b in BAD_FILES]
)
def test_bad_file_is_refused_naming_the_field(tmp_path, text, expected):
    path = tmp_path / "bad.json"
    path.write_text(text)
    with pytest.raises(ScenarioError) as info:
        load_scenario_file(path)
    message = str(info.value)
    assert isinstance(info.value, InputError)
    assert message.startswith(f"scenario file {path}: "), message
    assert expected in message, message
    assert "\n" not in message


def test_bad_file_table_is_large_enough():
    assert len(BAD_FILES) >= 15


def test_unreadable_files(tmp_path):
    missing = tmp_path / "nope.json"
    with pytest.raises(ScenarioError, match=r"nope\.json: no such file"):
        load_scenario_file(missing)
    with pytest.raises(ScenarioError, match="is a directory"):
        load_scenario_file(tmp_path)
    binary = tmp_path / "bin.json"
    binary.write_bytes(b'{"name": "\xff\xfe"}')
    with pytest.raises(ScenarioError, match="not UTF-8"):
        load_scenario_file(binary)


# ---------------------------------------------------------------------------------------
# validate_scenario on Scenario objects built in code
# ---------------------------------------------------------------------------------------


def make(**changes) -> Scenario:
    base = Scenario(
        name="code",
        starts=np.array(GOOD["starts"]),
        goals=np.array(GOOD["goals"]),
        obstacles=np.array(GOOD["obstacles"]),
        agent_radii=np.full(4, 0.15),
        obstacle_radii=np.full(2, 0.5),
    )
    return dataclasses.replace(base, **changes)


def test_validate_returns_read_only_float64():
    s = validate_scenario(make(starts=[[-1.5, 2], [-0.5, 2], [0.5, 2], [1.5, 2]]))
    assert s.starts.dtype == np.float64 and not s.starts.flags.writeable
    with pytest.raises(ValueError):
        s.goals[0, 0] = 1.0


@pytest.mark.parametrize(
    ("changes", "expected"),
    [
        ({"starts": np.zeros((4, 3))}, "starts must have shape [n, 2], got [4, 3]"),
        ({"obstacles": np.zeros(2)}, "obstacles must have shape [n, 2], got [2]"),
        ({"goals": np.ones((4, 2), dtype=bool)}, "goals must hold numbers, got booleans"),
        ({"agent_radii": np.full(3, 0.15)}, "agent_radii has 3 entries but starts has 4"),
        ({"max_steps": True}, "max_steps must be an integer"),
        ({"max_steps": 10.0}, "max_steps must be an integer"),
        ({"max_steps": -1}, "max_steps must be >= 1"),
        ({"shift": -0.5}, "shift must be >= 0"),
        ({"perturb": math.nan}, "perturb is not finite"),
        ({"name": ""}, "name must be a non-empty string"),
        ({"obstacle_radii": np.array([0.5, 0.0])}, "obstacle_radii[1] must be > 0, got 0"),
    ],
)
def test_validate_scenario_refuses(changes, expected):
    with pytest.raises(ScenarioError) as info:
        validate_scenario(make(**changes))
    assert expected in str(info.value)
    assert "\n" not in str(info.value)


# ---------------------------------------------------------------------------------------
# Property tests
# ---------------------------------------------------------------------------------------

coord = st.floats(-3.0, 3.0, allow_nan=False, allow_infinity=False)
point = st.tuples(coord, coord)


@st.composite
def layouts(draw):
    n = draw(st.integers(1, 5))
    m = draw(st.integers(0, 3))
    return dict(
        starts=draw(st.lists(point, min_size=n, max_size=n)),
        goals=draw(st.lists(point, min_size=n, max_size=n)),
        obstacles=draw(st.lists(point, min_size=m, max_size=m)),
        agent_radii=draw(st.lists(st.floats(0.05, 0.4), min_size=n, max_size=n)),
        obstacle_radii=draw(st.lists(st.floats(0.1, 0.8), min_size=m, max_size=m)),
    )


def oracle_overlaps(layout) -> list[tuple[str, int, str, int, float]]:
    """Every overlapping pair as (field, i, other_field, j, margin), by brute force."""
    out = []
    r, big_r = layout["agent_radii"], layout["obstacle_radii"]
    for field in ("starts", "goals"):
        pts = layout[field]
        for i in range(len(pts)):
            for j in range(i):
                out.append((field, i, field, j, math.dist(pts[i], pts[j]) - r[i] - r[j]))
            for k, o in enumerate(layout["obstacles"]):
                out.append((field, i, "obstacles", k, math.dist(pts[i], o) - r[i] - big_r[k]))
    return out


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(layouts())
def test_validation_agrees_with_brute_force(layout):
    pairs = oracle_overlaps(layout)
    assume(all(abs(p[-1]) > 1e-9 for p in pairs))  # no tie at exactly touching
    overlapping = {p[:4] for p in pairs if p[-1] < 0}
    s = Scenario(
        name="prop",
        **{
            k: np.array(v, dtype=float).reshape(-1, 2)
            if k in ("starts", "goals", "obstacles")
            else np.array(v, dtype=float)
            for k, v in layout.items()
        },
    )
    if not overlapping:
        out = validate_scenario(s)
        np.testing.assert_array_equal(out.starts, s.starts)
        return
    with pytest.raises(ScenarioError) as info:
        validate_scenario(s)
    message = str(info.value)
    named = [p for p in overlapping if f"{p[0]}[{p[1]}] overlaps {p[2]}[{p[3]}] " in message]
    assert len(named) == 1, (message, overlapping)


@st.composite
def grid_layouts(draw):
    """Non-overlapping starts: distinct 1 m cells, jitter <= 0.3 m, so >= 0.4 m apart."""
    n = draw(st.integers(2, 8))
    cells = draw(
        st.lists(
            st.tuples(st.integers(0, 5), st.integers(0, 5)), min_size=n, max_size=n, unique=True
        )
    )
    jitter = st.floats(-0.3, 0.3)
    starts = [[cx + draw(jitter), cy + draw(jitter)] for cx, cy in cells]
    return np.array(starts)


@settings(max_examples=100, deadline=None)
@given(grid_layouts(), st.data())
def test_moving_a_start_onto_another_names_both(starts, data):
    n = len(starts)
    base = Scenario(
        name="grid",
        starts=starts,
        goals=starts + 10.0,
        obstacles=np.array([[-5.0, -5.0]]),
        agent_radii=np.full(n, 0.15),
        obstacle_radii=np.array([0.5]),
    )
    validate_scenario(base)
    k = data.draw(st.integers(0, n - 1), label="moved")
    j = data.draw(st.integers(0, n - 1).filter(lambda x: x != k), label="target")
    offset = data.draw(st.floats(0.0, 0.29), label="offset")
    moved = starts.copy()
    moved[k] = starts[j] + [offset, 0.0]
    with pytest.raises(ScenarioError) as info:
        validate_scenario(dataclasses.replace(base, starts=moved))
    hi, lo = max(j, k), min(j, k)
    assert f"starts[{hi}] overlaps starts[{lo}] (distance {offset:.3f} m < 0.300 m)" in str(
        info.value
    )


# ---------------------------------------------------------------------------------------
# Lookup and CLI
# ---------------------------------------------------------------------------------------


def test_get_scenario_errors():
    with pytest.raises(ScenarioError) as info:
        get_scenario("nope")
    message = str(info.value)
    assert "'nope'" in message and all(name in message for name in NAMED_SCENARIOS)
    assert "random(agents=N,obstacles=M,seed=S" in message
    with pytest.raises(ScenarioError, match="exactly one"):
        get_scenario()
    with pytest.raises(ScenarioError, match="exactly one"):
        get_scenario("poc", path=DATA / "swap4.json")


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="tiny")
    add_scenario_arguments(p)
    return p


def test_arguments_select_a_scenario():
    assert scenario_from_args(parser().parse_args(["--scenario", "cross"])).name == "cross"
    args = parser().parse_args(["--scenario-file", str(DATA / "swap4.json")])
    assert scenario_from_args(args).name == "swap4"
    for argv in ([], ["--scenario", "poc", "--scenario-file", "x.json"]):
        with pytest.raises(SystemExit) as info:
            parser().parse_args(argv)
        assert info.value.code == 2


@cli_main
def tiny_main(argv):
    scenario = scenario_from_args(parser().parse_args(argv))
    print(scenario.name)


def test_cli_bad_file_exits_2_with_one_line(tmp_path, capsys):
    path = tmp_path / "bad.json"
    path.write_text(edit_point("starts", 2, [-1.3, 2.0]))
    assert tiny_main(["--scenario-file", str(path)]) == 2
    captured = capsys.readouterr()
    assert captured.out == ""
    lines = captured.err.splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: scenario file ")
    assert "starts[2] overlaps starts[0]" in lines[0]
    assert tiny_main(["--scenario", "poc"]) == 0
    assert capsys.readouterr().out == "poc\n"


def test_random_layout_flags_select_a_random_scenario():
    args = parser().parse_args(["--scenario", "random", "--agents", "8", "--obstacles", "1"])
    assert scenario_name_from_args(args) == "random(agents=8,obstacles=1,seed=0)"
    got, want = scenario_from_args(args), random_scenario(8, 1, 0)
    for field in ("starts", "goals", "obstacles", "agent_radii", "obstacle_radii"):
        np.testing.assert_array_equal(getattr(got, field), getattr(want, field))
    assert got.name == "random(agents=8,obstacles=1,seed=0)"
    args = parser().parse_args(["--scenario", "random", "--agents", "12", "--obstacles", "0",
                                "--layout-seed", "3", "--goal-distance", "2",
                                "--layout-perturb", "0.1"])
    name = "random(agents=12,obstacles=0,seed=3,goal_distance=2,perturb=0.1)"
    assert scenario_name_from_args(args) == name
    s = scenario_from_args(args)
    assert s.name == name and s.perturb == 0.1
    assert np.all(np.linalg.norm(s.goals - s.starts, axis=1) <= 2.0 + 1e-9)
    # Named scenarios and files pass through unchanged.
    assert scenario_name_from_args(parser().parse_args(["--scenario", "poc"])) == "poc"
    args = parser().parse_args(["--scenario-file", str(DATA / "swap4.json")])
    assert scenario_name_from_args(args) is None


@pytest.mark.parametrize("argv, start", [
    (["--scenario", "random", "--obstacles", "1"],
     "error: --agents is required with --scenario random"),
    (["--scenario", "random", "--agents", "8"],
     "error: --obstacles is required with --scenario random"),
    (["--scenario", "poc", "--agents", "8"], "error: --agents sets a random layout"),
    (["--scenario-file", "x.json", "--goal-distance", "2"],
     "error: --goal-distance sets a random layout"),
    (["--scenario", "random", "--agents", "0", "--obstacles", "1"],
     "error: --agents must be an integer >= 1, got 0"),
    (["--scenario", "random", "--agents", "8", "--obstacles", "1", "--layout-seed", "-1"],
     "error: --layout-seed must be an integer in [0, 2**32)"),
    (["--scenario", "random", "--agents", "8", "--obstacles", "1", "--goal-distance", "0"],
     "error: --goal-distance must be a finite number > 0"),
    (["--scenario", "random", "--agents", "8", "--obstacles", "1", "--layout-perturb", "-1"],
     "error: --layout-perturb must be a finite number >= 0"),
    (["--scenario", "random(agents=8)"], "error: scenario 'random(agents=8)': missing key"),
])
def test_random_layout_flag_errors_name_the_flag(argv, start, capsys):
    assert tiny_main(argv) == 2
    captured = capsys.readouterr()
    assert captured.out == ""
    lines = captured.err.splitlines()
    assert len(lines) == 1 and lines[0].startswith(start), lines


def test_train_records_the_canonical_random_name():
    from jcbf.cli import train as train_cli
    from jcbf.config import TrainConfig

    argv = ["--scenario", "random", "--agents", "8", "--obstacles", "1", "--layout-seed",
            "2", "--goal-distance", "3.0", "--out", "unused"]
    config = train_cli.config_from_args(train_cli.build_parser().parse_args(argv),
                                        TrainConfig())
    assert config.scenario == "random(agents=8,obstacles=1,seed=2,goal_distance=3)"
    assert config.scenario_file is None
    assert get_scenario(config.scenario).num_agents == 8  # the saved name rebuilds it
    with pytest.raises(InputError) as err:
        train_cli.config_from_args(
            train_cli.build_parser().parse_args(["--agents", "8", "--out", "unused"]),
            TrainConfig())
    assert err.value.field == "--agents"


def test_cli_subprocess_has_no_traceback(tmp_path):
    path = tmp_path / "bad.json"
    path.write_text('{"name": "x", "starts": [[0, NaN]], "goals": [[1, 1]], "obstacles": []}')
    code = (
        "import sys\n"
        "from jcbf.cli.common import cli_main\n"
        "from jcbf.scenarios import get_scenario\n"
        "main = cli_main(lambda: print(get_scenario(path=sys.argv[1]).name))\n"
        "sys.exit(main())\n"
    )
    proc = subprocess.run(
        [sys.executable, "-c", code, str(path)],
        capture_output=True,
        text=True,
        cwd=REPO,
        timeout=60,
    )
    assert proc.returncode == 2
    assert proc.stdout == ""
    assert proc.stderr.splitlines() == [f"error: scenario file {path}: starts[0][1] is not finite"]
