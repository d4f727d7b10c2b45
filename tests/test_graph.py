"""Tests of jcbf.model.graph: who senses whom (DESIGN 1), against hand cases and plain loops."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from jcbf.common.errors import InputError
from jcbf.model import graph

SIGMA = 2.0

agent_nbrs = jax.jit(graph.agent_neighbours)
obstacle_nbrs = jax.jit(graph.obstacle_neighbours)


def f32(x):
    return jnp.asarray(np.asarray(x, np.float32))


def test_agent_boundary_inclusive_and_never_self():
    # Distances from agent 0: 2.0 (exactly sigma), 2.0 (3-4-5 scaled), 2.001, 0.
    pos = f32([[0.0, 0.0], [2.0, 0.0], [1.2, 1.6], [0.0, -2.001], [0.0, 0.0]])
    nbr = np.asarray(agent_nbrs(pos, jnp.ones(5, bool), SIGMA))
    assert nbr[0].tolist() == [False, True, True, False, True]
    assert not np.any(np.diag(nbr))
    np.testing.assert_array_equal(nbr, nbr.T)  # symmetric (equal-radius sensing)


def test_agent_padding_is_nobodys_neighbour():
    pos = f32([[0.0, 0.0], [0.5, 0.0], [0.0, 0.5]])
    mask = jnp.array([True, True, False])
    nbr = np.asarray(agent_nbrs(pos, mask, SIGMA))
    assert nbr.tolist() == [[False, True, False], [True, False, False], [False, False, False]]


def test_obstacle_surface_distance_rule():
    # Agent at the origin; obstacle surfaces at 2.0 (boundary), 1.5, 2.5, 2.0 - with a
    # bigger obstacle whose centre is 3.0 away but surface 2.0 away; and a padded one.
    obs = f32([[2.5, 0.0], [0.0, 2.0], [-3.0, 0.0], [0.0, -3.0], [0.1, 0.0]])
    radii = f32([0.5, 0.5, 0.5, 1.0, 0.5])
    mask = jnp.array([True, True, True, True, False])
    pos = f32([[0.0, 0.0], [50.0, 50.0]])
    nbr = np.asarray(obstacle_nbrs(pos, jnp.ones(2, bool), obs, radii, mask, SIGMA))
    assert nbr[0].tolist() == [True, True, False, True, False]
    assert not np.any(nbr[1])
    # A padding agent senses no obstacle.
    nbr = np.asarray(obstacle_nbrs(pos, jnp.array([False, True]), obs, radii, mask, SIGMA))
    assert not np.any(nbr)


def test_no_obstacles():
    pos = f32([[0.0, 0.0], [1.0, 0.0]])
    nbr = obstacle_nbrs(pos, jnp.ones(2, bool), jnp.zeros((0, 2)), jnp.zeros(0),
                        jnp.zeros(0, bool), SIGMA)
    assert nbr.shape == (2, 0)


coords = st.floats(-4.0, 4.0, allow_nan=False, width=32)
points = st.lists(st.tuples(coords, coords), min_size=5, max_size=5)


@settings(max_examples=60, deadline=None)
@given(agents=points, obstacles=points,
       radii=st.lists(st.floats(0.125, 1.0, width=32), min_size=5, max_size=5),
       agent_mask=st.lists(st.booleans(), min_size=5, max_size=5),
       obstacle_mask=st.lists(st.booleans(), min_size=5, max_size=5))
def test_masks_match_plain_loops(agents, obstacles, radii, agent_mask, obstacle_mask):
    # Reference in float64 loops; skip draws within 1e-4 of the boundary (float32 rounding).
    for i, p in enumerate(agents):
        for j, q in enumerate(agents):
            assume(i == j or abs(math.dist(p, q) - SIGMA) > 1e-4)
        for o, r in zip(obstacles, radii, strict=True):
            assume(abs(math.dist(p, o) - r - SIGMA) > 1e-4)
    nbr_a = np.asarray(agent_nbrs(f32(agents), jnp.array(agent_mask), SIGMA))
    nbr_o = np.asarray(obstacle_nbrs(f32(agents), jnp.array(agent_mask), f32(obstacles),
                                     f32(radii), jnp.array(obstacle_mask), SIGMA))
    for i, p in enumerate(agents):
        for j, q in enumerate(agents):
            want = (i != j and agent_mask[i] and agent_mask[j]
                    and math.dist(p, q) <= SIGMA)
            assert nbr_a[i, j] == want
        for k, (o, r) in enumerate(zip(obstacles, radii, strict=True)):
            want = agent_mask[i] and obstacle_mask[k] and math.dist(p, o) - r <= SIGMA
            assert nbr_o[i, k] == want


def test_safe_norm_gradient_finite_at_zero():
    g = jax.grad(lambda x: graph.safe_norm(x))(jnp.zeros(2))
    assert np.all(np.isfinite(g))
    assert float(graph.safe_norm(jnp.array([3.0, 4.0]))) == 5.0
    off = graph.pairwise_offsets(f32([[1.0, 2.0], [0.0, 0.0]]), f32([[1.0, 1.0]]))
    np.testing.assert_array_equal(off, [[[0.0, 1.0]], [[-1.0, -1.0]]])


# --- Fixed-size edge arrays ---------------------------------------------------------------

agent_edges = jax.jit(graph.agent_edges, static_argnames="max_neighbours")
obstacle_edges = jax.jit(graph.obstacle_edges, static_argnames="max_neighbours")


def _real_pairs(edges) -> set[tuple[int, int]]:
    """The real edges as a set of (receiver, sender)."""
    r, s, m = (np.asarray(x) for x in (edges.receivers, edges.senders, edges.mask))
    pairs = list(zip(r[m].tolist(), s[m].tolist(), strict=True))
    assert len(pairs) == len(set(pairs))  # no duplicate real edges
    return set(pairs)


def _graph_inputs(agents, obstacles, radii, agent_mask, obstacle_mask):
    return (f32(agents), jnp.array(agent_mask), f32(obstacles), f32(radii),
            jnp.array(obstacle_mask))


@settings(max_examples=20, deadline=None)
@given(agents=points, obstacles=points,
       radii=st.lists(st.floats(0.125, 1.0, width=32), min_size=5, max_size=5),
       agent_mask=st.lists(st.booleans(), min_size=5, max_size=5),
       obstacle_mask=st.lists(st.booleans(), min_size=5, max_size=5))
def test_all_pairs_edges_match_dense_masks(agents, obstacles, radii, agent_mask,
                                           obstacle_mask):
    pos, am, obs, rad, om = _graph_inputs(agents, obstacles, radii, agent_mask, obstacle_mask)
    dense_a = np.asarray(agent_nbrs(pos, am, SIGMA))
    dense_o = np.asarray(obstacle_nbrs(pos, am, obs, rad, om, SIGMA))
    ea = agent_edges(pos, am, SIGMA)
    eo = obstacle_edges(pos, am, obs, rad, om, SIGMA)
    assert ea.mask.shape == (25,) and eo.mask.shape == (25,)
    assert ea.senders.dtype == jnp.int32 and ea.receivers.dtype == jnp.int32
    # Static row-major order: e = i * Q + j.
    np.testing.assert_array_equal(ea.receivers, np.repeat(np.arange(5), 5))
    np.testing.assert_array_equal(ea.senders, np.tile(np.arange(5), 5))
    np.testing.assert_array_equal(np.asarray(ea.mask).reshape(5, 5), dense_a)
    np.testing.assert_array_equal(np.asarray(eo.mask).reshape(5, 5), dense_o)
    assert _real_pairs(eo) == set(zip(*np.nonzero(dense_o), strict=True))


@settings(max_examples=20, deadline=None)
@given(agents=points, obstacles=points,
       radii=st.lists(st.floats(0.125, 1.0, width=32), min_size=5, max_size=5),
       agent_mask=st.lists(st.booleans(), min_size=5, max_size=5),
       obstacle_mask=st.lists(st.booleans(), min_size=5, max_size=5),
       k=st.sampled_from([1, 2]))
def test_k_nearest_edges_keep_the_nearest(agents, obstacles, radii, agent_mask,
                                          obstacle_mask, k):
    pos, am, obs, rad, om = _graph_inputs(agents, obstacles, radii, agent_mask, obstacle_mask)
    dense_a = np.asarray(agent_nbrs(pos, am, SIGMA))
    dense_o = np.asarray(obstacle_nbrs(pos, am, obs, rad, om, SIGMA))
    d_a = np.asarray(graph.safe_norm(graph.pairwise_offsets(pos, pos)))
    d_o = np.asarray(graph.safe_norm(graph.pairwise_offsets(pos, obs))) - np.asarray(rad)
    ea = agent_edges(pos, am, SIGMA, max_neighbours=k)
    eo = obstacle_edges(pos, am, obs, rad, om, SIGMA, max_neighbours=k)
    assert ea.mask.shape == (5 * k,) and eo.mask.shape == (5 * k,)
    for edges, dense, dist in ((ea, dense_a, d_a), (eo, dense_o, d_o)):
        real = _real_pairs(edges)
        for i in range(5):
            cands = np.nonzero(dense[i])[0]
            kept = {j for (r, j) in real if r == i}
            assert len(kept) == min(k, len(cands))
            order = cands[np.argsort(dist[i, cands], kind="stable")]
            if len(order) > k:  # skip near-ties at the cut (float32 ranking)
                assume(dist[i, order[k]] - dist[i, order[k - 1]] > 1e-5)
            assert kept == set(order[:k].tolist())
        # Every real edge is a real neighbour pair.
        assert all(dense[r, j] for (r, j) in real)


@settings(max_examples=15, deadline=None)
@given(agents=points, obstacles=points,
       radii=st.lists(st.floats(0.125, 1.0, width=32), min_size=5, max_size=5),
       agent_mask=st.lists(st.booleans(), min_size=5, max_size=5),
       obstacle_mask=st.lists(st.booleans(), min_size=5, max_size=5))
def test_k_at_least_count_gives_all_real_edges(agents, obstacles, radii, agent_mask,
                                               obstacle_mask):
    pos, am, obs, rad, om = _graph_inputs(agents, obstacles, radii, agent_mask, obstacle_mask)
    all_a = _real_pairs(agent_edges(pos, am, SIGMA))
    all_o = _real_pairs(obstacle_edges(pos, am, obs, rad, om, SIGMA))
    # K = 4 >= the most neighbours an agent can have (N - 1); K = 7 > Q is clamped to Q.
    for k in (4, 7):
        ea = agent_edges(pos, am, SIGMA, max_neighbours=k)
        eo = obstacle_edges(pos, am, obs, rad, om, SIGMA, max_neighbours=k)
        assert _real_pairs(ea) == all_a
        assert _real_pairs(eo) == all_o
    assert agent_edges(pos, am, SIGMA, max_neighbours=7).mask.shape == (25,)


def test_edges_without_obstacles_and_bad_k():
    pos = f32([[0.0, 0.0], [1.0, 0.0]])
    none = jnp.zeros((0, 2)), jnp.zeros(0), jnp.zeros(0, bool)
    for k in (None, 3):
        eo = graph.obstacle_edges(pos, jnp.ones(2, bool), *none, SIGMA, max_neighbours=k)
        assert eo.mask.shape == eo.senders.shape == eo.receivers.shape == (0,)
    for bad in (0, -1, 1.5, True):
        # An InputError (the CLIs' one-line report) naming the argument and its range.
        with pytest.raises(InputError) as err:
            graph.agent_edges(pos, jnp.ones(2, bool), SIGMA, max_neighbours=bad)
        assert err.value.field == "max_neighbours"
        assert str(err.value) == (f"max_neighbours must be None or an integer >= 1, "
                                  f"got {bad!r}")


@settings(max_examples=20, deadline=None)
@given(agents=points, obstacles=points,
       radii=st.lists(st.floats(0.125, 1.0, width=32), min_size=5, max_size=5),
       agent_mask=st.lists(st.booleans(), min_size=5, max_size=5),
       obstacle_mask=st.lists(st.booleans(), min_size=5, max_size=5),
       k=st.sampled_from([None, 2]), r=st.sampled_from([1, 3]))
def test_first_receivers_edges_are_the_first_rows_of_all(agents, obstacles, radii,
                                                         agent_mask, obstacle_mask, k, r):
    pos, am, obs, rad, om = _graph_inputs(agents, obstacles, radii, agent_mask, obstacle_mask)
    for build, args in ((graph.agent_edges, (pos, am, SIGMA)),
                        (graph.obstacle_edges, (pos, am, obs, rad, om, SIGMA))):
        whole = build(*args, max_neighbours=k)
        first = build(*args, max_neighbours=k, num_receivers=r)
        per_receiver = whole.mask.shape[0] // 5
        for name in ("senders", "receivers", "mask"):
            np.testing.assert_array_equal(getattr(first, name),
                                          getattr(whole, name)[:r * per_receiver])
