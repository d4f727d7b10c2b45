"""Who senses whom: neighbourhoods within the sensing radius sigma (DESIGN section 1).

Agent j is a neighbour of agent i when ``||p_i - p_j|| <= sigma``; obstacle l when its
surface is within sigma, ``||p_i - o_l|| - R_l <= sigma``. Padding entries (mask False)
are nobody's neighbours. Shapes are static: dense boolean masks [N, N] and [N, M].

The GNN policy uses the same neighbourhoods as fixed-size edge arrays (:class:`Edges`):
either all N*N (N*M) pairs in a static order, or, with ``max_neighbours=K``, the K nearest
candidates of each receiver (N*K edges), always masked by the same rule.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from jcbf.common.arrays import safe_norm
from jcbf.common.errors import InputError


def pairwise_offsets(a: jax.Array, b: jax.Array) -> jax.Array:
    """a [P, 2], b [Q, 2] -> offsets a_p - b_q, shape [P, Q, 2]."""
    return a[:, None, :] - b[None, :, :]


def _receiving(n: int, num_receivers: int | None) -> int:
    """How many receivers (the first ones): all n, or a static count in [1, n]."""
    if num_receivers is None:
        return n
    if isinstance(num_receivers, bool) or not isinstance(num_receivers, int) \
            or not 1 <= num_receivers <= n:
        raise InputError.for_field("num_receivers", f"must be None or an integer in "
                                   f"[1, {n}], got {num_receivers!r}")
    return num_receivers


def agent_neighbours(positions, agent_mask, sigma, num_receivers: int | None = None
                     ) -> jax.Array:
    """[R, N] bool: entry (i, j) is True when j is a neighbour of i (never i itself), for
    the first R = `num_receivers` agents (None: all N). A row is the same whatever R."""
    n = positions.shape[0]
    r = _receiving(n, num_receivers)
    dist = safe_norm(pairwise_offsets(positions[:r], positions))
    real_pair = agent_mask[:r, None] & agent_mask[None, :]
    return (dist <= sigma) & real_pair & ~jnp.eye(r, n, dtype=bool)


def obstacle_neighbours(positions, agent_mask, obstacles, obstacle_radii, obstacle_mask,
                        sigma, num_receivers: int | None = None) -> jax.Array:
    """[R, M] bool: entry (i, l) is True when obstacle l's surface is within sigma of i,
    for the first R = `num_receivers` agents (None: all N)."""
    r = _receiving(positions.shape[0], num_receivers)
    surface_dist = safe_norm(pairwise_offsets(positions[:r], obstacles)) \
        - obstacle_radii[None, :]
    return (surface_dist <= sigma) & agent_mask[:r, None] & obstacle_mask[None, :]


@struct.dataclass
class Edges:
    """Fixed-size directed edges sender -> receiver, E of them.

    senders [E] int32: the sensed agent j (or obstacle l); receivers [E] int32: the sensing
    agent i; mask [E] bool: True for a real edge (sender within sigma of the receiver,
    both real). Masked edges are padding: their indices are valid but meaningless.
    """

    senders: jax.Array
    receivers: jax.Array
    mask: jax.Array


def _all_pairs(neighbours: jax.Array) -> Edges:
    """Edges of every (receiver i, sender j) pair of an [N, Q] mask, row-major (e = i*Q + j)."""
    n, q = neighbours.shape
    return Edges(senders=jnp.tile(jnp.arange(q, dtype=jnp.int32), n),
                 receivers=jnp.repeat(jnp.arange(n, dtype=jnp.int32), q),
                 mask=neighbours.reshape(-1))


def _nearest(neighbours: jax.Array, distance: jax.Array, max_neighbours: int) -> Edges:
    """For each receiver (row), its min(K, Q) nearest candidates; real neighbours first.

    Non-neighbours are ranked last (distance +inf), so when a receiver has at least K
    neighbours the K nearest of them are kept, and otherwise all of them are.
    """
    if isinstance(max_neighbours, bool) or not isinstance(max_neighbours, int) \
            or max_neighbours < 1:
        raise InputError.for_field(
            "max_neighbours", f"must be None or an integer >= 1, got {max_neighbours!r}")
    n, q = neighbours.shape
    k = min(max_neighbours, q)
    if k == 0:
        empty = jnp.zeros(0, jnp.int32)
        return Edges(senders=empty, receivers=empty, mask=jnp.zeros(0, bool))
    key = jnp.where(neighbours, distance, jnp.inf)
    _, senders = jax.lax.top_k(-key, k)  # [N, k], nearest first
    mask = jnp.take_along_axis(neighbours, senders, axis=1)
    return Edges(senders=senders.reshape(-1).astype(jnp.int32),
                 receivers=jnp.repeat(jnp.arange(n, dtype=jnp.int32), k),
                 mask=mask.reshape(-1))


def agent_edges(positions, agent_mask, sigma, max_neighbours: int | None = None,
                num_receivers: int | None = None) -> Edges:
    """Agent-agent edges j -> i under the rule of :func:`agent_neighbours`.

    positions [N, 2], agent_mask [N], sigma []. ``max_neighbours=None``: all N*N pairs,
    e = i*N + j (self-pairs masked). ``max_neighbours=K`` (static int): the min(K, N)
    nearest neighbours of each receiver, E = N*min(K, N), nearest first. The candidate
    ranking reads the N x N distances; everything downstream (messages) is O(N K).
    num_receivers (static): only the edges into the first R agents (R N or R min(K, N) of
    them, the first ones of the full list); one robot's controller uses R = 1.
    """
    neighbours = agent_neighbours(positions, agent_mask, sigma, num_receivers)
    if max_neighbours is None:
        return _all_pairs(neighbours)
    r = neighbours.shape[0]
    distance = safe_norm(pairwise_offsets(positions[:r], positions))
    return _nearest(neighbours, distance, max_neighbours)


def obstacle_edges(positions, agent_mask, obstacles, obstacle_radii, obstacle_mask, sigma,
                   max_neighbours: int | None = None, num_receivers: int | None = None
                   ) -> Edges:
    """Obstacle-agent edges l -> i under the rule of :func:`obstacle_neighbours`.

    positions [N, 2], agent_mask [N], obstacles [M, 2], obstacle_radii [M],
    obstacle_mask [M], sigma []. ``max_neighbours=None``: all N*M pairs, e = i*M + l.
    ``max_neighbours=K`` (static int): the min(K, M) obstacles of each receiver whose
    surfaces are nearest, E = N*min(K, M), nearest first. num_receivers: as
    :func:`agent_edges`.
    """
    neighbours = obstacle_neighbours(positions, agent_mask, obstacles, obstacle_radii,
                                     obstacle_mask, sigma, num_receivers)
    if max_neighbours is None:
        return _all_pairs(neighbours)
    r = neighbours.shape[0]
    surface = safe_norm(pairwise_offsets(positions[:r], obstacles)) \
        - obstacle_radii[None, :]
    return _nearest(neighbours, surface, max_neighbours)


def sensed_agent_edges(positions, seen_positions, agent_mask, sigma,
                       max_neighbours: int | None = None) -> Edges:
    """:func:`agent_edges` from each receiver's own view: j is a neighbour of i when
    ``||seen_positions[i, j] - p_i|| <= sigma``. positions [N, 2] (own, exact),
    seen_positions [N, N, 2] (receiver, agent)."""
    n = positions.shape[0]
    distance = safe_norm(seen_positions - positions[:, None, :])
    real_pair = agent_mask[:, None] & agent_mask[None, :]
    neighbours = (distance <= sigma) & real_pair & ~jnp.eye(n, dtype=bool)
    if max_neighbours is None:
        return _all_pairs(neighbours)
    return _nearest(neighbours, distance, max_neighbours)


def sensed_obstacle_edges(positions, agent_mask, seen_obstacles, obstacle_radii,
                          obstacle_mask, sigma, max_neighbours: int | None = None) -> Edges:
    """:func:`obstacle_edges` from each receiver's own view, seen_obstacles [N, M, 2]."""
    surface = safe_norm(seen_obstacles - positions[:, None, :]) - obstacle_radii[None, :]
    neighbours = (surface <= sigma) & agent_mask[:, None] & obstacle_mask[None, :]
    if max_neighbours is None:
        return _all_pairs(neighbours)
    return _nearest(neighbours, surface, max_neighbours)


def table_edges(table) -> Edges:
    """The edges of a :class:`jcbf.model.neighbours.NeighbourTable` [N, K]: sender
    ``idx[i, k]`` -> receiver i for every slot, e = i * K + k, masked by ``valid``."""
    n, k = table.idx.shape
    return Edges(senders=table.idx.reshape(-1).astype(jnp.int32),
                 receivers=jnp.repeat(jnp.arange(n, dtype=jnp.int32), k),
                 mask=table.valid.reshape(-1))
