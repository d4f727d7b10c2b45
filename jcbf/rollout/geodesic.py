"""How far an agent still is from its goal around the obstacles, not through them.

The straight-line distance to the goal calls an agent pressed against the wall beside
``narrow_passage``'s gap *closer* than one that has started the detour through the gap,
so a score built on it (the ES trainer's ``remaining`` term, :mod:`jcbf.train.es`)
punishes every first step out of the static trap. The geodesic distance -- the length of
the shortest path that keeps the agent's disk off every obstacle -- gets shorter along
the detour.

It is computed on a square grid of ``size x size`` nodes over the layout: nodes within
``obstacle radius + clearance - cell / sqrt(2)`` of an obstacle centre are blocked (a
node stands for its cell, and is free when a point of the cell may be: otherwise a
channel the disk fits through closes whenever no node falls inside it, as
narrow_passage's 0.1 m channel for the agent's centre does at 64 x 64, cells of 0.14 m;
the price is that a channel up to 0.7 cell too narrow may count as open), the goal's free nodes
within 1.5 cells start at their straight-line distance, and ``iterations`` rounds of
relaxation over the 16 moves (4 straight, 4 diagonal, 8 knight's moves) give every free
node the length of its shortest grid path (a Bellman-Ford/Dijkstra fixed point, written
as array shifts so that it jits and vmaps). A point's distance is the best of its 3 x 3
nearest nodes' plus the straight hop to that node. With the knight's moves the grid
metric overestimates a free straight line by at most ~2.7%; a move's two end nodes are
checked, not the segment between them, and a node counts as free 0.7 cell inside the
clearance, so a path may clip the clearance's boundary by up to about two cells
(tests/test_geodesic.py measures both against the exact length of the shortest path
around one disk, and checks that a closed wall stays closed and narrow_passage's gap open).
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
from flax import struct

# The 16 grid moves (dx, dy), in cells.
MOVES = ((1, 0), (-1, 0), (0, 1), (0, -1), (1, 1), (1, -1), (-1, 1), (-1, -1),
         (1, 2), (1, -2), (-1, 2), (-1, -2), (2, 1), (2, -1), (-2, 1), (-2, -1))


@struct.dataclass
class DistanceField:
    """values [size, size]: shortest-path length (m) from node (ix, iy) at
    ``origin + cell (ix, iy)`` to the goal, inf where blocked or unreached; origin [2]
    (m); cell [] (m)."""

    values: jax.Array
    origin: jax.Array
    cell: jax.Array


def layout_box(points: jax.Array, obstacles: jax.Array, obstacle_radii: jax.Array,
               obstacle_mask: jax.Array, margin: float = 0.5):
    """(lower [2], upper [2]) of a box around the points [P, 2] (starts, goals) and the
    real obstacles' disks [M, 2] / [M], widened by `margin` m."""
    inf = jnp.float32(jnp.inf)
    low = jnp.where(obstacle_mask[:, None], obstacles - obstacle_radii[:, None], inf)
    high = jnp.where(obstacle_mask[:, None], obstacles + obstacle_radii[:, None], -inf)
    lower = jnp.minimum(jnp.min(points, axis=0), jnp.min(low, axis=0, initial=inf))
    upper = jnp.maximum(jnp.max(points, axis=0), jnp.max(high, axis=0, initial=-inf))
    return lower - margin, upper + margin


def _shift(values: jax.Array, dx: int, dy: int) -> jax.Array:
    """out[ix, iy] = values[ix - dx, iy - dy], inf off the grid."""
    pad = 2
    padded = jnp.pad(values, pad, constant_values=jnp.inf)
    n, m = values.shape
    return jax.lax.dynamic_slice(padded, (pad - dx, pad - dy), (n, m))


def distance_field(goal: jax.Array, obstacles: jax.Array, obstacle_radii: jax.Array,
                   obstacle_mask: jax.Array, clearance, lower: jax.Array,
                   upper: jax.Array, size: int = 128,
                   iterations: int | None = None) -> DistanceField:
    """The geodesic distance field to `goal` [2] of a disk of radius `clearance` (m)
    among the obstacles (centres [M, 2], radii [M], mask [M]) on a size x size grid over
    the box [lower, upper] (square cells: the longer side sets the spacing).
    `iterations` (default 2 size) bounds the grid path length, in moves, that it
    resolves. Jit with size and iterations static."""
    iterations = 2 * size if iterations is None else iterations
    cell = jnp.max(upper - lower) / (size - 1)
    axis = jnp.arange(size, dtype=jnp.float32)
    nodes = lower + cell * jnp.stack(jnp.meshgrid(axis, axis, indexing="ij"), -1)  # [G,G,2]
    gap = jnp.linalg.norm(nodes[:, :, None] - obstacles, axis=-1) - obstacle_radii
    free = ~jnp.any(obstacle_mask & (gap < clearance - cell / math.sqrt(2.0)), axis=-1)
    to_goal = jnp.linalg.norm(nodes - goal, axis=-1)
    inf = jnp.float32(jnp.inf)
    values = jnp.where(free & (to_goal <= 1.5 * cell), to_goal, inf)
    lengths = [cell * math.hypot(dx, dy) for dx, dy in MOVES]

    def relax(_, v):
        # Blocked nodes are reset after every move, not once a round: a value left on a
        # blocked node between moves would ride the round's next moves through the
        # obstacle (the 7 moves with a downward part add up to 9 cells), so a wall
        # thinner than 9 cells leaked (narrow_passage's wall at 64 x 64, cells of 0.14 m).
        for (dx, dy), length in zip(MOVES, lengths, strict=True):
            v = jnp.where(free, jnp.minimum(v, _shift(v, dx, dy) + length), inf)
        return v

    values = jax.lax.fori_loop(0, iterations, relax, values)
    return DistanceField(values=values, origin=lower, cell=cell)


def geodesic_distance(field: DistanceField, point: jax.Array, goal: jax.Array) -> jax.Array:
    """Distance (m) [] from `point` [2] to the field's goal around the obstacles: the
    best of its 3 x 3 nearest nodes' values plus the straight hop to that node; the
    straight-line distance to `goal` [2] when none of them is reached (a point inside an
    obstacle's clearance)."""
    size = field.values.shape[0]
    base = jnp.round((point - field.origin) / field.cell).astype(jnp.int32)
    best = jnp.float32(jnp.inf)
    for dx in (-1, 0, 1):
        for dy in (-1, 0, 1):
            index = base + jnp.array([dx, dy])
            inside = jnp.all((index >= 0) & (index < size))
            index = jnp.clip(index, 0, size - 1)
            node = field.origin + field.cell * index.astype(jnp.float32)
            value = field.values[index[0], index[1]] + jnp.linalg.norm(point - node)
            best = jnp.minimum(best, jnp.where(inside, value, jnp.inf))
    return jnp.where(jnp.isfinite(best), best, jnp.linalg.norm(point - goal))
