"""Tests of jcbf.scenarios.random_layout: seeded, overlap-free, constant-density layouts."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest
from scipy.spatial import cKDTree

from jcbf.common.errors import InputError
from jcbf.scenarios import (
    arena_side,
    load_scenario_file,
    random_scenario,
    validate_scenario,
    write_scenario_file,
)
from jcbf.scenarios.random_layout import DENSITY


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
