"""Tests of jcbf.model.neighbours: the two backends agree, with each other and with graph.

Random layouts are padded to fixed sizes (N_MAX agents, M_MAX obstacles; the padding is
masked) and K is drawn from a few values, so that the jitted tables compile a few times
only.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from jcbf.common.errors import InputError
from jcbf.model import graph
from jcbf.model import neighbours as nb

SIGMA = 2.0
N_MAX = 40
M_MAX = 10
BOX = 5.0  # points in [-BOX, BOX]^2; the cell grid's arena is smaller, so some clamp
ARENA = (-4.0, -4.0, 4.0, 4.0)
K_VALUES = (1, 3, 8, N_MAX - 1, N_MAX + 2)
STATIC = ("k", "backend", "cell_capacity", "arena", "cell_size")

agent_table = jax.jit(nb.agent_table, static_argnames=STATIC)
obstacle_table = jax.jit(nb.obstacle_table, static_argnames=STATIC)
agent_nbrs = jax.jit(graph.agent_neighbours)
obstacle_nbrs = jax.jit(graph.obstacle_neighbours)


def f32(x):
    return jnp.asarray(np.asarray(x, np.float32))


def agents(pos, radii, mask, k, backend, **cells):
    """The jitted agent table (sigma traced, so the cell list gets a static grid)."""
    if backend == "cells":
        cells = dict(dict(arena=ARENA, cell_size=SIGMA), **cells)
    return agent_table(pos, radii, mask, SIGMA, k=k, backend=backend, **cells)


def obstacles_of(pos, radii, mask, obs, obs_radii, obs_mask, k, backend, **cells):
    if backend == "cells":
        cells = dict(dict(arena=ARENA, cell_size=SIGMA + 1.0), **cells)
    return obstacle_table(pos, radii, mask, obs, obs_radii, obs_mask, SIGMA, k=k,
                          backend=backend, **cells)


coords = st.floats(-BOX, BOX, width=32, allow_nan=False)
radius = st.floats(0.0625, 0.75, width=32)


@st.composite
def layouts(draw):
    """A padded random layout: n real agents of N_MAX, m real obstacles of M_MAX."""
    n = draw(st.integers(2, N_MAX))
    m = draw(st.integers(0, M_MAX))
    pos = draw(hnp.arrays(np.float32, (N_MAX, 2), elements=coords))
    radii = draw(hnp.arrays(np.float32, (N_MAX,), elements=radius))
    obs = draw(hnp.arrays(np.float32, (M_MAX, 2), elements=coords))
    obs_radii = draw(hnp.arrays(np.float32, (M_MAX,), elements=radius))
    # Some real entries masked too, besides the padding beyond n and m.
    mask = np.arange(N_MAX) < n
    mask &= ~draw(hnp.arrays(bool, (N_MAX,), elements=st.sampled_from([False, False, False,
                                                                       True])))
    obs_mask = np.arange(M_MAX) < m
    obs_mask &= ~draw(hnp.arrays(bool, (M_MAX,), elements=st.sampled_from([False, False, True])))
    # Crowd a few agents inside 1 m so that some have more than K neighbours.
    crowd = draw(st.integers(0, min(n, 20)))
    centre = draw(st.tuples(coords, coords))
    pos[:crowd] = np.clip(np.asarray(centre, np.float32) + 0.05 * pos[:crowd], -BOX, BOX)
    return dict(positions=f32(pos), radii=f32(radii), mask=jnp.asarray(mask),
                obstacles=f32(obs), obstacle_radii=f32(obs_radii),
                obstacle_mask=jnp.asarray(obs_mask))


def agent_tables(layout, k, capacity=N_MAX):
    args = (layout["positions"], layout["radii"], layout["mask"], SIGMA)
    dense = agent_table(*args, k=k, backend="dense")
    cells = agent_table(*args, k=k, backend="cells", cell_capacity=capacity, arena=ARENA,
                        cell_size=SIGMA)
    return dense, cells


def obstacle_tables(layout, k, capacity=M_MAX):
    args = (layout["positions"], layout["radii"], layout["mask"], layout["obstacles"],
            layout["obstacle_radii"], layout["obstacle_mask"], SIGMA)
    dense = obstacle_table(*args, k=k, backend="dense")
    cells = obstacle_table(*args, k=k, backend="cells", cell_capacity=capacity, arena=ARENA,
                           cell_size=SIGMA + 0.75)
    return dense, cells


def assert_tables_equal(a: nb.NeighbourTable, b: nb.NeighbourTable):
    for field in ("idx", "valid", "count", "truncated"):
        np.testing.assert_array_equal(np.asarray(getattr(a, field)),
                                      np.asarray(getattr(b, field)), err_msg=field)
    np.testing.assert_allclose(np.asarray(a.clearance), np.asarray(b.clearance), rtol=0,
                               atol=1e-6)


def assert_table_matches(table: nb.NeighbourTable, neighbour: np.ndarray,
                         clearance: np.ndarray, fill: np.ndarray):
    """`table` against a neighbour mask [N, Q] and clearances [N, Q] (NumPy, float32)."""
    k = table.k
    idx, valid = np.asarray(table.idx), np.asarray(table.valid)
    count = neighbour.sum(axis=1)
    np.testing.assert_array_equal(np.asarray(table.count), count)
    np.testing.assert_array_equal(np.asarray(table.truncated), count > k)
    for i in range(neighbour.shape[0]):
        kept = idx[i][valid[i]]
        assert valid[i].tolist() == sorted(valid[i].tolist(), reverse=True)  # valid first
        assert len(kept) == min(count[i], k) == len(set(kept.tolist()))
        assert np.all(idx[i][~valid[i]] == fill[i])
        assert np.all(np.isinf(np.asarray(table.clearance)[i][~valid[i]]))
        true = set(np.flatnonzero(neighbour[i]).tolist())
        assert set(kept.tolist()) <= true
        if count[i] <= k:
            assert set(kept.tolist()) == true
        # Nearest first, and nothing left out is nearer than what was kept.
        c = clearance[i][kept]
        assert np.all(np.diff(c) >= -1e-6)
        np.testing.assert_allclose(np.asarray(table.clearance)[i][valid[i]], c, atol=1e-5)
        left = sorted(true - set(kept.tolist()))
        if len(left) and len(kept):
            assert clearance[i][left].min() >= c.max() - 1e-6


def np_agent_clearance(layout):
    p = np.asarray(layout["positions"])
    r = np.asarray(layout["radii"])
    d = np.sqrt(np.sum((p[:, None] - p[None]) ** 2, axis=-1))
    return d - (r[:, None] + r[None, :])


def np_obstacle_clearance(layout):
    p, o = np.asarray(layout["positions"]), np.asarray(layout["obstacles"])
    d = np.sqrt(np.sum((p[:, None] - o[None]) ** 2, axis=-1))
    return d - np.asarray(layout["obstacle_radii"])[None] - np.asarray(layout["radii"])[:, None]


@settings(max_examples=40, deadline=None)
@given(layout=layouts(), k=st.sampled_from(K_VALUES))
def test_backends_agree_with_each_other_and_with_graph(layout, k):
    dense, cells = agent_tables(layout, k)
    assert int(cells.cell_overflow) == 0 and int(dense.cell_overflow) == 0
    assert_tables_equal(dense, cells)
    nbr = np.asarray(agent_nbrs(layout["positions"], layout["mask"], SIGMA))
    assert_table_matches(dense, nbr, np_agent_clearance(layout), np.arange(N_MAX))

    dense, cells = obstacle_tables(layout, k)
    assert int(cells.cell_overflow) == 0
    assert_tables_equal(dense, cells)
    nbr = np.asarray(obstacle_nbrs(layout["positions"], layout["mask"], layout["obstacles"],
                                   layout["obstacle_radii"], layout["obstacle_mask"], SIGMA))
    assert_table_matches(dense, nbr, np_obstacle_clearance(layout), np.zeros(N_MAX, int))


def test_crowded_layout_is_truncated_and_reported():
    # 12 agents within 0.5 m of each other: each has 11 neighbours, K = 3 keeps 3.
    rng = np.random.default_rng(0)
    pos = f32(rng.uniform(-0.25, 0.25, (12, 2)))
    radii, mask = f32(np.full(12, 0.05)), jnp.ones(12, bool)
    for backend in nb.BACKENDS:
        t = agents(pos, radii, mask, 3, backend, cell_capacity=12)
        assert np.all(np.asarray(t.count) == 11)
        assert np.all(np.asarray(t.truncated)) and np.all(np.asarray(t.valid))
        assert int(t.cell_overflow) == 0


def test_cell_capacity_overflow_is_counted_not_silent():
    # 10 agents in one cell, capacity 4: 6 do not fit, and the table says so.
    rng = np.random.default_rng(1)
    pos = f32(np.concatenate([rng.uniform(0.1, 0.9, (10, 2)), [[6.0, 6.0]]]))
    radii, mask = f32(np.full(11, 0.05)), jnp.ones(11, bool)
    arena = (0.0, 0.0, 8.0, 8.0)
    dense = agents(pos, radii, mask, 16, "dense")
    cells = agents(pos, radii, mask, 16, "cells", cell_capacity=4, arena=arena)
    assert int(dense.cell_overflow) == 0
    assert int(cells.cell_overflow) == 6
    # count is exact only without overflow: here the cell list saw 4 of the 10.
    assert np.all(np.asarray(dense.count)[:10] == 9)
    assert np.all(np.asarray(cells.count)[:10] <= 4)
    # A capacity that fits: no overflow, and the same table as the dense one.
    cells = agents(pos, radii, mask, 16, "cells", cell_capacity=10, arena=arena)
    assert int(cells.cell_overflow) == 0
    assert_tables_equal(dense, cells)
    # Padding agents are not counted against the capacity (they are in no cell).
    pad = jnp.asarray(np.arange(11) < 4)
    cells = agents(pos, radii, pad, 16, "cells", cell_capacity=4, arena=arena)
    assert int(cells.cell_overflow) == 0
    # Obstacles: 5 in one cell, capacity 2.
    obs = f32(np.concatenate([rng.uniform(0.0, 1.0, (5, 2)), [[7.0, 7.0]]]))
    t = obstacles_of(pos, radii, mask, obs, f32(np.full(6, 0.1)), jnp.ones(6, bool), 4,
                     "cells", cell_capacity=2, arena=arena)
    assert int(t.cell_overflow) == 3


def test_ranking_is_by_clearance_not_centre_distance():
    # From agent 0: agent 1's centre is nearer (1.0 m) but agent 2 (radius 0.9) is
    # closer surface to surface (clearance 0.5 m against 0.8 m).
    pos = f32([[0.0, 0.0], [1.0, 0.0], [-1.5, 0.0]])
    radii = f32([0.1, 0.1, 0.9])
    mask = jnp.ones(3, bool)
    for backend in nb.BACKENDS:
        t = agents(pos, radii, mask, 1, backend)
        assert int(t.idx[0, 0]) == 2
        np.testing.assert_allclose(float(t.clearance[0, 0]), 0.5, atol=1e-6)
        assert bool(t.truncated[0]) and int(t.count[0]) == 2
    # graph's K-nearest edges rank by centre distance and keep agent 1.
    edges = graph.agent_edges(pos, mask, SIGMA, max_neighbours=1)
    assert int(edges.senders[0]) == 1
    # Obstacles: the big one's surface is nearer although its centre is farther.
    obs = f32([[1.5, 0.0], [0.0, -2.0]])
    obs_radii = f32([0.2, 1.0])
    for backend in nb.BACKENDS:
        t = obstacles_of(pos, radii, mask, obs, obs_radii, jnp.ones(2, bool), 2, backend)
        assert t.idx[0].tolist() == [1, 0]
        np.testing.assert_allclose(np.asarray(t.clearance[0]), [0.9, 1.2], atol=1e-6)


def test_ties_go_to_the_lower_index_and_unused_slots_are_defined():
    # Agents 3 and 1 at the same clearance from agent 0 (mirror images), agent 2 farther.
    pos = f32([[0.0, 0.0], [1.0, 0.0], [0.0, 1.5], [-1.0, 0.0], [9.0, 9.0]])
    radii, mask = f32(np.full(5, 0.1)), jnp.array([True, True, True, True, False])
    for backend in nb.BACKENDS:
        t = agents(pos, radii, mask, 6, backend)
        assert t.idx.shape == (5, 6)
        assert t.idx[0].tolist() == [1, 3, 2, 0, 0, 0]
        assert t.valid[0].tolist() == [True] * 3 + [False] * 3
        assert np.all(np.isinf(np.asarray(t.clearance[0, 3:])))
        # The padding agent has no neighbour and its slots point at itself.
        assert int(t.count[4]) == 0 and t.idx[4].tolist() == [4] * 6
        assert not np.any(np.asarray(t.valid[4]))


def test_no_obstacles():
    pos, radii, mask = f32([[0.0, 0.0], [1.0, 0.0]]), f32([0.1, 0.1]), jnp.ones(2, bool)
    for backend in nb.BACKENDS:
        t = obstacles_of(pos, radii, mask, jnp.zeros((0, 2)), jnp.zeros(0), jnp.zeros(0, bool),
                         3, backend)
        assert t.idx.shape == (2, 3) and not np.any(np.asarray(t.valid))
        assert np.all(np.asarray(t.count) == 0) and np.all(np.asarray(t.idx) == 0)


def test_jit_and_vmap_over_environments():
    rng = np.random.default_rng(2)
    e, n, m, k = 3, 24, 6, 5
    pos = f32(rng.uniform(-4, 4, (e, n, 2)))
    radii = f32(rng.uniform(0.1, 0.3, (e, n)))
    mask = jnp.asarray(rng.random((e, n)) > 0.1)
    obs = f32(rng.uniform(-4, 4, (e, m, 2)))
    obs_radii = f32(rng.uniform(0.2, 0.6, (e, m)))
    obs_mask = jnp.ones((e, m), bool)
    sigma = jnp.full(e, SIGMA, jnp.float32)  # traced sigma: the cell size is static
    for backend in nb.BACKENDS:
        opts = dict(k=k, backend=backend)
        if backend == "cells":
            opts.update(arena=ARENA, cell_size=SIGMA, cell_capacity=n)
        fa = jax.jit(jax.vmap(functools.partial(nb.agent_table, **opts)))
        batched = fa(pos, radii, mask, sigma)
        assert batched.idx.shape == (e, n, k) and batched.cell_overflow.shape == (e,)
        obs_opts = dict(opts, cell_size=SIGMA + 0.6) if backend == "cells" else opts
        fo = jax.jit(jax.vmap(functools.partial(nb.obstacle_table, **obs_opts)))
        batched_o = fo(pos, radii, mask, obs, obs_radii, obs_mask, sigma)
        for env in range(e):
            one = nb.agent_table(pos[env], radii[env], mask[env], SIGMA, k)
            assert_tables_equal(one, jax.tree.map(lambda x, env=env: x[env], batched))
            one = nb.obstacle_table(pos[env], radii[env], mask[env], obs[env], obs_radii[env],
                                    obs_mask[env], SIGMA, k)
            assert_tables_equal(one, jax.tree.map(lambda x, env=env: x[env], batched_o))


def test_host_defaults_for_the_grid():
    # Concrete inputs: the arena is the bounding box of the real agents and the cell size
    # sigma (+ the largest obstacle radius). Closed over by jit, the inputs stay concrete.
    rng = np.random.default_rng(3)
    pos, radii = f32(rng.uniform(-6, 6, (30, 2))), f32(np.full(30, 0.15))
    mask = jnp.asarray(np.arange(30) < 28)
    obs, obs_r, obs_mask = f32(rng.uniform(-6, 6, (8, 2))), f32(rng.uniform(0.2, 1.0, 8)), \
        jnp.ones(8, bool)
    a = jax.jit(lambda: nb.agent_table(pos, radii, mask, SIGMA, 4))()
    b = jax.jit(lambda: nb.agent_table(pos, radii, mask, SIGMA, 4, backend="cells",
                                       cell_capacity=30))()
    assert_tables_equal(a, b)
    args = (pos, radii, mask, obs, obs_r, obs_mask, SIGMA, 4)
    a = jax.jit(lambda: nb.obstacle_table(*args))()
    b = jax.jit(lambda: nb.obstacle_table(*args, backend="cells", cell_capacity=8))()
    assert_tables_equal(a, b)
    real = np.asarray(pos)[:28]
    x_min, y_min, gx, gy = nb._grid(None, SIGMA, pos, mask)
    assert (x_min, y_min) == (real[:, 0].min(), real[:, 1].min())
    assert gx == int(np.ceil(np.ptp(real[:, 0]) / SIGMA))


@pytest.mark.parametrize("kwargs, field", [
    (dict(k=0), "k"),
    (dict(k=2.0), "k"),
    (dict(k=True), "k"),
    (dict(k=2, backend="kd-tree"), "backend"),
    (dict(k=2, backend="cells", cell_capacity=0), "cell_capacity"),
    (dict(k=2, backend="cells", cell_size=-1.0), "cell_size"),
    (dict(k=2, backend="cells", arena=(0.0, 0.0, -1.0, 1.0)), "arena"),
    (dict(k=2, backend="cells", arena="box"), "arena"),
])
def test_bad_arguments_name_the_field(kwargs, field):
    pos, radii, mask = f32([[0.0, 0.0], [1.0, 0.0]]), f32([0.1, 0.1]), jnp.ones(2, bool)
    with pytest.raises(InputError) as err:
        nb.agent_table(pos, radii, mask, SIGMA, **kwargs)
    assert err.value.field == field


def test_traced_inputs_need_a_static_grid():
    pos, radii, mask = f32([[0.0, 0.0], [1.0, 0.0]]), f32([0.1, 0.1]), jnp.ones(2, bool)
    no_arena = jax.jit(functools.partial(nb.agent_table, k=2, backend="cells", cell_size=2.0))
    with pytest.raises(InputError) as err:
        no_arena(pos, radii, mask, SIGMA)
    assert err.value.field == "arena"
    no_size = jax.jit(functools.partial(nb.agent_table, k=2, backend="cells",
                                        arena=(0.0, 0.0, 1.0, 1.0)))
    with pytest.raises(InputError) as err:
        no_size(pos, radii, mask, SIGMA)
    assert err.value.field == "cell_size"
