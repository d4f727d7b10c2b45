"""Tests of jcbf.scenarios.random_layout: seeded, overlap-free, constant-density layouts."""

from __future__ import annotations

import math
import re
import time

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial import cKDTree

import jcbf.scenarios
from jcbf.common.errors import InputError
from jcbf.scenarios import (
    ScenarioError,
    arena_side,
    get_scenario,
    load_scenario_file,
    parse_random_name,
    random_layout,
    random_scenario,
    random_scenario_name,
    validate_scenario,
    write_scenario_file,
)
from jcbf.scenarios.random_layout import DENSITY

ARRAYS = ("starts", "goals", "obstacles", "agent_radii", "obstacle_radii")


def min_gap(a, ra, b, rb):
    """Smallest surface gap between disks (a, ra) and (b, rb); a == b: distinct pairs."""
    d = np.linalg.norm(a[:, None, :] - b[None, :, :], axis=-1) - (ra[:, None] + rb[None, :])
    if a is b:
        d[np.diag_indices_from(d)] = np.inf
    return d.min() if d.size else np.inf


def assert_layout_ok(s, clearance, density=DENSITY):
    half = arena_side(s.num_agents, density) / 2
    r, big_r = s.agent_radii, s.obstacle_radii
    for points, radii in ((s.starts, r), (s.goals, r), (s.obstacles, big_r)):
        assert np.all(np.abs(points) + radii[:, None] <= half + 1e-12)  # inside the arena
    assert min_gap(s.starts, r, s.starts, r) >= clearance - 1e-9
    assert min_gap(s.goals, r, s.goals, r) >= clearance - 1e-9
    assert min_gap(s.starts, r, s.obstacles, big_r) >= clearance - 1e-9
    assert min_gap(s.goals, r, s.obstacles, big_r) >= clearance - 1e-9
    assert min_gap(s.obstacles, big_r, s.obstacles, big_r) >= -1e-9


def test_seed_fixes_the_layout():
    a, b = random_scenario(64, 8, 7), random_scenario(64, 8, 7)
    for field in ("starts", "goals", "obstacles", "agent_radii", "obstacle_radii"):
        np.testing.assert_array_equal(getattr(a, field), getattr(b, field))
    assert a.description == b.description and a.max_steps == b.max_steps
    c = random_scenario(64, 8, 8)
    assert not np.array_equal(a.starts, c.starts)
    assert "seed 7" in a.description and "64 agents" in a.description \
        and "8 obstacles" in a.description
    assert a.perturb == a.obstacle_perturb == a.shift == 0.0
    assert not a.starts.flags.writeable and a.starts.dtype == np.float64


@pytest.mark.parametrize("n, m, seed", [(1, 0, 0), (2, 1, 3), (8, 4, 0), (100, 20, 5),
                                        (300, 60, 11)])
def test_no_overlaps_and_valid(n, m, seed):
    s = random_scenario(n, m, seed)
    assert s.starts.shape == s.goals.shape == (n, 2) and s.obstacles.shape == (m, 2)
    assert_layout_ok(s, clearance=0.3)
    validate_scenario(s)  # the library's own check agrees


def test_custom_sizes_and_clearance():
    s = random_scenario(50, 10, 1, density=0.25, agent_radius=0.2, obstacle_radius=0.8,
                        clearance=0.5, max_steps=123)
    assert s.max_steps == 123
    assert np.all(s.agent_radii == 0.2) and np.all(s.obstacle_radii == 0.8)
    assert arena_side(50, 0.25) == pytest.approx(math.sqrt(200))
    assert_layout_ok(s, clearance=0.5, density=0.25)


def test_arena_grows_as_sqrt_n_at_constant_density():
    assert DENSITY == 0.5
    assert arena_side(8) == pytest.approx(4.0)
    assert arena_side(32) == pytest.approx(8.0)
    assert arena_side(1024) == pytest.approx(math.sqrt(2048))
    for n in (8, 32, 128, 512):
        s = random_scenario(n, 2, 0)
        half = arena_side(n) / 2
        assert np.all(np.abs(s.starts) <= half)
        if n >= 32:  # the layout fills the arena: it reaches its outer quarter on each side
            for points in (s.starts, s.goals):
                assert np.all(points.max(axis=0) > half / 2)
                assert np.all(points.min(axis=0) < -half / 2)
        assert f"{arena_side(n):.4g} m" in s.description
        assert s.max_steps == max(500, math.ceil(125 * arena_side(n)))


def test_file_round_trip(tmp_path):
    s = random_scenario(40, 6, 2)
    path = tmp_path / "random.json"
    write_scenario_file(s, path)
    back = load_scenario_file(path)
    for field in ("starts", "goals", "obstacles", "agent_radii", "obstacle_radii"):
        np.testing.assert_array_equal(getattr(back, field), getattr(s, field))
    assert (back.name, back.description, back.max_steps) == (s.name, s.description,
                                                              s.max_steps)


def test_4096_agents_in_seconds():
    t0 = time.perf_counter()
    s = random_scenario(4096, 256, 0)
    elapsed = time.perf_counter() - t0
    assert elapsed < 10.0, elapsed
    # No overlaps (k-d tree: the pairs closer than the least allowed centre distance).
    r, gap = 0.15, 0.3
    for points in (s.starts, s.goals):
        assert not cKDTree(points).query_pairs(2 * r + gap - 1e-9)
        near = cKDTree(s.obstacles).query_ball_point(points, r + 0.5 + gap - 1e-9)
        assert not any(near)
    assert not cKDTree(s.obstacles).query_pairs(1.0 - 1e-9)
    assert np.all(np.abs(s.starts) <= arena_side(4096) / 2 - r)


@pytest.mark.parametrize("kwargs, field", [
    (dict(num_agents=0), "num_agents"),
    (dict(num_agents=2.5), "num_agents"),
    (dict(num_agents=True), "num_agents"),
    (dict(num_obstacles=-1), "num_obstacles"),
    (dict(seed=-1), "seed"),
    (dict(seed=2**32), "seed"),
    (dict(density=0.0), "density"),
    (dict(density=float("nan")), "density"),
    (dict(agent_radius=0.0), "agent_radius"),
    (dict(obstacle_radius=-0.5), "obstacle_radius"),
    (dict(clearance=-0.1), "clearance"),
    (dict(max_steps=0), "max_steps"),
    (dict(goal_distance=0.0), "goal_distance"),
    (dict(goal_distance=-1.0), "goal_distance"),
    (dict(goal_distance=float("nan")), "goal_distance"),
    (dict(goal_distance="far"), "goal_distance"),
    (dict(perturb=-0.1), "perturb"),
    (dict(perturb=float("inf")), "perturb"),
    (dict(name=""), "name"),
    # Cannot place them: too many obstacles, too dense a team, disks bigger than the arena.
    (dict(num_agents=8, num_obstacles=200), "num_obstacles"),
    (dict(num_agents=100, density=20.0), "num_agents"),
    (dict(num_agents=1, density=1.0, agent_radius=0.6), "agent_radius"),
    (dict(num_agents=1, num_obstacles=1, density=1.0, obstacle_radius=0.6), "obstacle_radius"),
])
def test_bad_arguments_name_the_field(kwargs, field):
    args = dict(num_agents=8, num_obstacles=2, seed=0)
    args.update(kwargs)
    n, m, seed = args.pop("num_agents"), args.pop("num_obstacles"), args.pop("seed")
    with pytest.raises(InputError) as err:
        random_scenario(n, m, seed, **args)
    assert err.value.field == field
    assert str(err.value).startswith(field)


# ---------------------------------------------------------------------------------------
# goal_distance and perturb
# ---------------------------------------------------------------------------------------


def trips(s):
    return np.linalg.norm(s.goals - s.starts, axis=1)


@pytest.mark.parametrize("n, m, seed, reach", [(1, 0, 0, 0.5), (8, 1, 0, 1.0),
                                               (50, 5, 2, 2.0), (200, 20, 1, 0.5),
                                               (30, 3, 4, 100.0)])
def test_goals_within_goal_distance_of_their_starts(n, m, seed, reach):
    s = random_scenario(n, m, seed, goal_distance=reach)
    assert np.all(trips(s) <= reach + 1e-9)
    assert_layout_ok(s, clearance=0.3)  # inside the arena, gap rules
    validate_scenario(s)
    assert f"each goal within {reach:g} m of its start" in s.description
    assert f"goal_distance={reach!r}" in s.description


@settings(max_examples=25, deadline=None)
@given(n=st.integers(8, 40), m=st.integers(0, 2), seed=st.integers(0, 2**32 - 1),
       reach=st.floats(0.01, 20.0))
def test_goal_distance_property(n, m, seed, reach):
    # n >= 8 and m <= 2: room for the obstacles at the default density (1 agent and 1
    # obstacle do not fit in a 1.41 m arena, whatever the goals).
    s = random_scenario(n, m, seed, goal_distance=reach)
    assert np.all(trips(s) <= reach + 1e-9)
    assert_layout_ok(s, clearance=0.3)


def test_goal_distance_is_seeded():
    a, b = (random_scenario(64, 4, 5, goal_distance=1.5) for _ in range(2))
    for field in ARRAYS:
        np.testing.assert_array_equal(getattr(a, field), getattr(b, field))
    c = random_scenario(64, 4, 6, goal_distance=1.5)
    assert not np.array_equal(a.goals, c.goals)
    # Same seed, the same starts and obstacles as without goal_distance: only goals move.
    d = random_scenario(64, 4, 5)
    np.testing.assert_array_equal(a.starts, d.starts)
    np.testing.assert_array_equal(a.obstacles, d.obstacles)
    assert not np.array_equal(a.goals, d.goals)


def test_trip_lengths_do_not_grow_with_the_team():
    # Uniform in a disc of radius L the mean distance from the centre is 2L/3; the arena's
    # edge and the gap rules bend that only a little once the arena is large.
    reach = 2.0
    for n in (256, 1024):
        s = random_scenario(n, n // 8, 0, goal_distance=reach)
        assert abs(trips(s).mean() - 2 * reach / 3) < 0.1
        assert trips(s).max() > 0.9 * reach
    # Without it the trips grow with the side (about 0.52 side for two uniform points).
    assert trips(random_scenario(1024, 128, 0)).mean() > 10 * reach


def test_default_max_steps_with_goal_distance():
    assert random_scenario(8, 1, 0, goal_distance=2.0).max_steps == 500
    assert random_scenario(8, 1, 0, goal_distance=10.0).max_steps == 1250
    assert random_scenario(8, 1, 0, goal_distance=4.01).max_steps == math.ceil(125 * 4.01)
    # 1,024 agents: the side (45.3 m) would give 5,657 steps; the trips are 4 m at most.
    assert random_scenario(1024, 0, 0, goal_distance=4.0).max_steps == 500
    assert random_scenario(8, 1, 0, goal_distance=10.0, max_steps=77).max_steps == 77


def test_perturb_is_stored_and_obstacles_stay():
    s = random_scenario(16, 2, 0, perturb=0.25)
    assert s.perturb == 0.25 and s.obstacle_perturb == 0.0 and s.shift == 0.0
    assert "perturb=0.25" in s.description and "jitter by up to 0.25 m" in s.description
    base = random_scenario(16, 2, 0)
    for field in ARRAYS:  # the base layout does not depend on perturb
        np.testing.assert_array_equal(getattr(s, field), getattr(base, field))
    assert validate_scenario(s).perturb == 0.25


def test_goals_that_cannot_be_placed_name_goal_distance(monkeypatch):
    monkeypatch.setattr(random_layout, "MAX_GOAL_ROUNDS", 1)
    with pytest.raises(InputError) as err:
        random_scenario(300, 30, 0, goal_distance=0.5)
    assert err.value.field == "goal_distance"
    assert str(err.value).startswith("goal_distance = 0.5: could place only ")


# ---------------------------------------------------------------------------------------
# Names
# ---------------------------------------------------------------------------------------


def test_name_format():
    assert random_scenario_name(8, 1, 0) == "random(agents=8,obstacles=1,seed=0)"
    assert random_scenario_name(1024, 128, 3, goal_distance=4, perturb=0.5) == \
        "random(agents=1024,obstacles=128,seed=3,goal_distance=4,perturb=0.5)"
    assert random_scenario_name(8, 0, 1, perturb=0.1) == \
        "random(agents=8,obstacles=0,seed=1,perturb=0.1)"
    assert "random_scenario_name" in jcbf.scenarios.__all__
    assert "parse_random_name" in jcbf.scenarios.__all__


def test_name_round_trip_builds_the_same_layout():
    name = random_scenario_name(8, 1, 3, goal_distance=4.0)
    got, want = get_scenario(name=name), random_scenario(8, 1, 3, goal_distance=4.0)
    for field in ARRAYS:
        np.testing.assert_array_equal(getattr(got, field), getattr(want, field))
    assert (got.max_steps, got.perturb, got.description) == (want.max_steps, want.perturb,
                                                             want.description)
    assert got.name == name == "random(agents=8,obstacles=1,seed=3,goal_distance=4)"
    s = get_scenario("random(agents=20,obstacles=2,seed=1,perturb=0.2)")
    assert s.perturb == 0.2 and s.num_agents == 20 and s.num_obstacles == 2


@pytest.mark.parametrize("typed, canonical", [
    ("random(agents=8,obstacles=1,seed=0)", "random(agents=8,obstacles=1,seed=0)"),
    (" random( seed=3 , obstacles=1, agents=8 ) ", "random(agents=8,obstacles=1,seed=3)"),
    ("random(agents=8,obstacles=1,seed=0,perturb=0)", "random(agents=8,obstacles=1,seed=0)"),
    ("random(agents=8,obstacles=1,seed=0,goal_distance=4.0,perturb=0.50)",
     "random(agents=8,obstacles=1,seed=0,goal_distance=4,perturb=0.5)"),
    ("random(agents=8,obstacles=1,seed=0,goal_distance=1e-3)",
     "random(agents=8,obstacles=1,seed=0,goal_distance=0.001)"),
])
def test_canonical_name_of_a_parsed_name(typed, canonical):
    assert random_scenario_name(**parse_random_name(typed)) == canonical
    assert random_scenario_name(**parse_random_name(canonical)) == canonical
    assert get_scenario(typed).name == canonical


@settings(max_examples=200, deadline=None)
@given(reach=st.floats(1e-6, 1e6), perturb=st.floats(0.0, 1e3),
       typed=st.decimals(min_value="0.001", max_value="1000", places=3))
def test_names_keep_the_floats_exactly(reach, perturb, typed):
    parsed = parse_random_name(random_scenario_name(8, 1, 0, goal_distance=reach,
                                                    perturb=perturb))
    assert parsed["goal_distance"] == reach and parsed["perturb"] == perturb
    text = str(typed)  # what a person types, e.g. 0.125 or 12.300
    name = f"random(agents=8,obstacles=1,seed=0,goal_distance={text})"
    assert parse_random_name(name)["goal_distance"] == float(text)
    canonical = random_scenario_name(**parse_random_name(name))
    assert parse_random_name(canonical)["goal_distance"] == float(text)


@pytest.mark.parametrize("name, needle", [
    ("random(agents=8,obstacles=1,seed=0,speed=2)", "unknown key 'speed'"),
    ("random(agents=8,obstacles=1)", "missing key 'seed'"),
    ("random(obstacles=1,seed=0)", "missing key 'agents'"),
    ("random(agents=0,obstacles=1,seed=0)", "agents must be an integer >= 1, got 0"),
    ("random(agents=x,obstacles=1,seed=0)", "agents must be an integer >= 1, got 'x'"),
    ("random(agents=8.0,obstacles=1,seed=0)", "agents must be an integer"),
    ("random(agents=8,obstacles=-1,seed=0)", "obstacles must be an integer >= 0"),
    ("random(agents=8,obstacles=1,seed=4294967296)", "seed must be an integer in [0, 2**32)"),
    ("random(agents=8,obstacles=1,seed=0,goal_distance=0)", "goal_distance must be"),
    ("random(agents=8,obstacles=1,seed=0,perturb=nan)", "perturb must be"),
    ("random(agents=8,agents=9,obstacles=1,seed=0)", "key 'agents' given twice"),
    ("random(agents=8,obstacles=1,seed)", "'seed' is not key=value"),
    ("random(agents=8,obstacles=1,seed=0", "the form is random(agents=N"),
    # The library names the form, not a CLI's flags (those are jcbf.cli.common's).
    ("random", "needs its size; the form is random(agents=N,obstacles=M,seed=S"),
    # Drawn, but it does not fit: the key of the name, not random_scenario's field.
    ("random(agents=8,obstacles=200,seed=0)", "obstacles = 200: could place only"),
])
def test_bad_names_name_the_key(name, needle):
    with pytest.raises(ScenarioError) as err:
        get_scenario(name)
    message = str(err.value)
    assert needle in message, message
    assert message.startswith(f"scenario {name!r}: ")
    assert len(message.splitlines()) == 1
    if "obstacles=200" not in name:  # refused before anything is drawn
        with pytest.raises(ScenarioError, match=re.escape(needle)):
            parse_random_name(name)
