"""One neighbour table per step: each agent's K most critical neighbours, at O(N K) cost.

:func:`agent_table` and :func:`obstacle_table` give, for every agent i, the fixed-size
table of its neighbours under the rule of :mod:`jcbf.model.graph` (agent j when
``||p_i - p_j|| <= sigma``, never i itself; obstacle l when its surface is within sigma,
``||p_i - o_l|| - R_l <= sigma``; padding entries, mask False, are nobody's neighbours and
have none), ranked by *clearance*, the gap between the two disks (m):

* agents: ``c_ij = ||p_i - p_j|| - (R_i + R_j)``;
* obstacles: ``c_il = ||p_i - o_l|| - R_i - R_l``.

Its sign is the sign of the barrier ``h = ||p_i - p_j||^2 - (R_i + R_j)^2`` of
:func:`jcbf.model.cbf.barrier` (``h = c (c + 2 (R_i + R_j))``), and for one pair it grows
with h; unlike the centre distance it ranks neighbours of unequal radii by how close their
surfaces are. (Between pairs of different radius sums, h itself can order differently: the
table ranks by clearance, a distance in metres.) The
K neighbours of smallest clearance are kept, smallest first, ties broken by the lower
index. A table always has K columns; unused slots have ``valid = False``, ``idx = i``
(the receiver itself, a safe gather index for agents) or ``0`` for obstacles, and
clearance ``+inf``.

Nothing is dropped silently: ``count`` is the number of neighbours within sigma (it may
exceed K; ``truncated = count > K``), and the cell list reports in ``cell_overflow`` how
many items did not fit a cell's static capacity.

Two backends, equal (idx, valid, count, clearance) wherever the cell list does not
overflow (``tests/test_neighbours.py``); with overflow the cell list misses the items
that did not fit, and its ``count`` counts only those it saw:

* ``"dense"``: ``jax.lax.top_k`` over the [N, N] ([N, M]) clearances: O(N^2) work and
  memory; the simplest, and the fastest for small teams.
* ``"cells"``: a cell list. Items (agents, or obstacles) are sorted by the id of their
  grid cell (``jnp.argsort``), each cell holds at most ``cell_capacity`` of them (the
  first ones by index; the rest are counted in ``cell_overflow``), and each agent gathers
  the 3 x 3 cells around its own: 9 * capacity candidates, ranked by two float top_k's
  over those candidates only (see :func:`_ranked` for the tie rule), so the work is
  O(N * 9 * capacity) (plus the argsort) instead of O(N^2). The grid is static:
  ``arena = (x_min, y_min, x_max, y_max)`` (m) and ``cell_size`` (m) fix its
  ``ceil(width / cell_size) x ceil(height / cell_size)`` cells (at least 1 x 1).
  The width actually used is ``max(reach, cell_size) * (1 + 1e-3)`` with reach = sigma
  for agents and ``sigma + max R_l`` for obstacles (the margin absorbs float rounding of
  the cell coordinates), so a neighbour is always in one of the 3 x 3 cells; agents or
  obstacles outside the arena are clamped into its border cells, which keeps the result
  exact but may crowd those cells (overflow, reported). Choose ``cell_size >= reach``:
  a smaller one only leaves grid cells unused; a larger one makes fuller cells.

Both are pure functions of arrays plus static Python arguments (``k``, ``backend``,
``cell_capacity``, ``arena``, ``cell_size``); they work under ``jax.jit`` (with those
arguments static) and ``jax.vmap`` over environments.

jax-md's ``partition.neighbor_list`` (0.2.29, with jax 0.10.2) was tried first: its
``update`` runs under jit and vmap, but ``allocate`` is host-only and sizes every buffer
from one layout, an overflow is one flag per call whose remedy is a new allocation (new
shapes, a recompile) rather than a count, its lists are not ranked, and it brings a large
dependency tree (pymatgen, e3nn-jax, jraph, ...). Hence this cell list.
"""

from __future__ import annotations

import math
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from jcbf.common.arrays import safe_norm
from jcbf.common.errors import InputError
from jcbf.model.graph import pairwise_offsets

BACKENDS = ("dense", "cells")

# The default cell capacity is max(MIN_CELL_CAPACITY, 2 k).
MIN_CELL_CAPACITY = 8

# Relative margin of the cell width over the reach (see the module docstring).
_CELL_MARGIN = 1e-3


@struct.dataclass
class NeighbourTable:
    """Each agent's K neighbours of smallest clearance, for one step.

    idx [N, K] int32: the neighbour (agent j or obstacle l), smallest clearance first;
      unused slots hold i itself (agent tables) or 0 (obstacle tables).
    valid [N, K] bool: True for a real neighbour; the valid slots come first.
    count [N] int32: how many neighbours agent i has within sigma; may exceed K. With the
      cell list it counts only the neighbours that fitted their cell (exact when
      ``cell_overflow == 0``).
    clearance [N, K]: the ranking key (m): centre distance minus both radii; +inf in
      unused slots.
    truncated [N] bool: ``count > K``: agent i had neighbours that did not fit the table.
    cell_overflow [] int32: how many items (agents, or obstacles) did not fit their cell's
      static capacity this step (always 0 for the dense backend).
    """

    idx: jax.Array
    valid: jax.Array
    count: jax.Array
    clearance: jax.Array
    truncated: jax.Array
    cell_overflow: jax.Array

    @property
    def k(self) -> int:
        return int(self.idx.shape[-1])


@struct.dataclass
class Candidates:
    """Everything a search looked at, for each agent: idx [N, C] int32 (a safe gather
    index everywhere) and within [N, C] bool (a real neighbour within sigma). The dense
    backend looks at all C = N agents (M obstacles), the cell list at C = 9 * capacity.
    Every neighbour the search saw is one ``within`` entry, exactly once."""

    idx: jax.Array
    within: jax.Array


def _all_candidates(neighbour: jax.Array) -> Candidates:
    """The dense backend's candidates: every column of the [N, Q] neighbour mask."""
    n, q = neighbour.shape
    return Candidates(idx=jnp.broadcast_to(jnp.arange(q, dtype=jnp.int32), (n, q)),
                      within=neighbour)


def dropped(table: NeighbourTable, candidates: Candidates) -> jax.Array:
    """[N, C] bool: the candidates within sigma that are not in the table (count > K)."""
    kept = jnp.any((candidates.idx[:, :, None] == table.idx[:, None, :])
                   & table.valid[:, None, :], axis=-1)
    return candidates.within & ~kept


# --- argument checks (host side, static) -------------------------------------------------


def _check_k(k: Any) -> int:
    if isinstance(k, bool) or not isinstance(k, int | np.integer) or k < 1:
        raise InputError.for_field("k", f"must be an integer >= 1, got {k!r}")
    return int(k)


def _check_backend(backend: Any) -> str:
    if backend not in BACKENDS:
        raise InputError.for_field(
            "backend", f"must be one of {', '.join(map(repr, BACKENDS))}, got {backend!r}")
    return backend


def _static_float(value: Any) -> float | None:
    """`value` as a Python float when it is concrete (not traced), else None."""
    try:
        return float(value)
    except (jax.errors.ConcretizationTypeError, jax.errors.TracerArrayConversionError,
            TypeError):
        return None


def _host_array(value: Any) -> np.ndarray | None:
    try:
        return np.asarray(value)
    except (jax.errors.ConcretizationTypeError, jax.errors.TracerArrayConversionError):
        return None


def _grid(arena: Any, cell_size: float, positions, mask) -> tuple[float, float, int, int]:
    """(x_min, y_min, gx, gy): the static grid of `cell_size` cells over `arena`, or over
    the bounding box of the real positions when arena is None (concrete inputs only)."""
    if arena is None:
        pos, real = _host_array(positions), _host_array(mask)
        if pos is None or real is None:
            raise InputError.for_field(
                "arena", "must be given (x_min, y_min, x_max, y_max) when positions are "
                "traced (under jit or vmap): the cell grid is static")
        pos = pos[real.astype(bool)]
        if pos.shape[0] == 0:
            arena = (0.0, 0.0, 0.0, 0.0)
        else:
            lo, hi = pos.min(axis=0), pos.max(axis=0)
            arena = (float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1]))
    try:
        x_min, y_min, x_max, y_max = (float(v) for v in arena)
    except (TypeError, ValueError):
        raise InputError.for_field(
            "arena", f"must be 4 numbers (x_min, y_min, x_max, y_max), got {arena!r}") from None
    if not all(math.isfinite(v) for v in (x_min, y_min, x_max, y_max)) \
            or x_max < x_min or y_max < y_min:
        raise InputError.for_field(
            "arena", f"must be finite with x_max >= x_min and y_max >= y_min, got {arena!r}")
    gx = max(1, math.ceil((x_max - x_min) / cell_size))
    gy = max(1, math.ceil((y_max - y_min) / cell_size))
    return x_min, y_min, gx, gy


def _cell_size(cell_size: Any, default: float | None, what: str) -> float:
    if cell_size is None:
        if default is None:
            raise InputError.for_field(
                "cell_size", f"must be given (a static number >= {what}) when sigma or the "
                "radii are traced")
        cell_size = default
    size = _static_float(cell_size)
    if size is None or not math.isfinite(size) or size <= 0:
        raise InputError.for_field("cell_size", f"must be a static number > 0, got {cell_size!r}")
    return size


def _capacity(cell_capacity: Any, k: int) -> int:
    if cell_capacity is None:
        return max(MIN_CELL_CAPACITY, 2 * k)
    if isinstance(cell_capacity, bool) or not isinstance(cell_capacity, int | np.integer) \
            or cell_capacity < 1:
        raise InputError.for_field(
            "cell_capacity", f"must be None or an integer >= 1, got {cell_capacity!r}")
    return int(cell_capacity)


# --- the two backends --------------------------------------------------------------------


def _pad_columns(table: NeighbourTable, k: int, fill_idx: jax.Array) -> NeighbourTable:
    """Pad a table with fewer than k columns by unused slots (idx fill_idx [N])."""
    have = table.idx.shape[1]
    if have == k:
        return table
    n, extra = table.idx.shape[0], k - have
    return table.replace(
        idx=jnp.concatenate(
            [table.idx, jnp.broadcast_to(fill_idx[:, None], (n, extra)).astype(jnp.int32)], 1),
        valid=jnp.concatenate([table.valid, jnp.zeros((n, extra), bool)], 1),
        clearance=jnp.concatenate(
            [table.clearance, jnp.full((n, extra), jnp.inf, table.clearance.dtype)], 1),
    )


def _finish(idx, valid, key, count, k, fill_idx, overflow) -> NeighbourTable:
    """The table from ranked columns idx/valid/key [N, k'] (k' <= k) and count [N]."""
    idx = jnp.where(valid, idx, fill_idx[:, None]).astype(jnp.int32)
    table = NeighbourTable(idx=idx, valid=valid, count=count.astype(jnp.int32),
                           clearance=jnp.where(valid, key, jnp.inf),
                           truncated=count > k, cell_overflow=jnp.asarray(overflow, jnp.int32))
    return _pad_columns(table, k, fill_idx)


def _dense(neighbour: jax.Array, clearance: jax.Array, k: int, fill_idx) -> NeighbourTable:
    """Top-k of the [N, Q] clearances among the neighbours (lower index first on ties)."""
    n, q = neighbour.shape
    count = jnp.sum(neighbour, axis=1)
    if q == 0:
        empty = jnp.zeros((n, 0))
        return _finish(empty.astype(jnp.int32), empty.astype(bool), empty.astype(clearance.dtype),
                       count, k, fill_idx, 0)
    key = jnp.where(neighbour, clearance, jnp.inf)
    neg, idx = jax.lax.top_k(-key, min(k, q))
    valid = jnp.take_along_axis(neighbour, idx, axis=1)
    return _finish(idx, valid, -neg, count, k, fill_idx, 0)


def _ranked(cand: jax.Array, ok: jax.Array, clearance: jax.Array, k: int, fill_idx,
            overflow) -> NeighbourTable:
    """The k candidates [N, Q] of smallest clearance among the ok ones, ties by index."""
    count = jnp.sum(ok, axis=1)
    key = jnp.where(ok, clearance, jnp.inf)
    big = jnp.iinfo(jnp.int32).max
    index = jnp.where(ok, cand, big).astype(jnp.int32)
    keep = min(k, cand.shape[1])
    # jax.lax.top_k breaks ties by candidate position, not by index, and on CPU sorting
    # the Q candidates (or a top_k of integers) costs ~10x a float top_k. So: the top
    # `keep` by key; every entry strictly below the last kept key belongs to the answer,
    # and the rest of it is the lowest-index entries equal to that key (a second float
    # top_k, on -index: exact for indices < 2**24); these 2 * keep entries are then put in
    # (key, index) order by counting, for each, the entries that precede it.
    neg, pos = jax.lax.top_k(-key, keep)
    first_key = -neg
    last = first_key[:, -1:]  # [N, 1]: +inf when fewer than `keep` are real
    below = first_key < last
    tie = ok & (key == last)
    tie_neg, tie_pos = jax.lax.top_k(jnp.where(tie, -index.astype(key.dtype), -jnp.inf), keep)
    tie_real = tie_neg > -jnp.inf
    slot = jnp.arange(2 * keep, dtype=jnp.int32)
    both_key = jnp.concatenate([jnp.where(below, first_key, jnp.inf),
                                jnp.where(tie_real, jnp.take_along_axis(key, tie_pos, 1),
                                          jnp.inf)], axis=1)
    both_real = jnp.concatenate([below, tie_real], axis=1)
    both_idx = jnp.concatenate([jnp.take_along_axis(index, pos, 1),
                                jnp.take_along_axis(index, tie_pos, 1)], axis=1)
    # Unused entries get distinct indices above every real one, so all pairs differ.
    both_idx = jnp.where(both_real, both_idx, big - 2 * keep + slot[None, :])
    precedes = ((both_key[:, :, None] < both_key[:, None, :])
                | ((both_key[:, :, None] == both_key[:, None, :])
                   & (both_idx[:, :, None] < both_idx[:, None, :])))  # [N, t, s]: t before s
    rank = jnp.sum(precedes, axis=1)  # [N, 2 keep], a permutation of 0 .. 2 keep - 1
    at = jnp.argmax(rank[:, None, :] == slot[None, :keep, None], axis=-1)  # [N, keep]
    key = jnp.take_along_axis(both_key, at, axis=1)
    valid = jnp.take_along_axis(both_real, at, axis=1)
    index = jnp.take_along_axis(both_idx, at, axis=1)
    return _finish(index, valid, key, count, k, fill_idx, overflow)


def _cell_of(points, x_min, y_min, width, gx, gy):
    """Clamped integer cell coordinates (cx, cy) [P] of points [P, 2]."""
    cx = jnp.clip(jnp.floor((points[:, 0] - x_min) / width), 0, gx - 1).astype(jnp.int32)
    cy = jnp.clip(jnp.floor((points[:, 1] - y_min) / width), 0, gy - 1).astype(jnp.int32)
    return cx, cy


def _cell_candidates(query, query_mask, items, item_mask, width, grid, capacity):
    """Items in the 3 x 3 cells around each query point.

    query [N, 2], query_mask [N]; items [P, 2], item_mask [P]; width [] (m, traced);
    grid (x_min, y_min, gx, gy) static. Returns candidates [N, 9 * capacity] int32 (item
    index, -1 for an empty slot) and the overflow [] int32 (real items beyond capacity).
    Each item lies in exactly one cell, so no candidate repeats.
    """
    x_min, y_min, gx, gy = grid
    num_cells = gx * gy
    n, p = query.shape[0], items.shape[0]
    if p == 0:
        return jnp.full((n, 9 * capacity), -1, jnp.int32), jnp.zeros((), jnp.int32)
    icx, icy = _cell_of(items, x_min, y_min, width, gx, gy)
    cell = jnp.where(item_mask, icy * gx + icx, num_cells)  # padding after every real cell
    order = jnp.argsort(cell, stable=True).astype(jnp.int32)
    counts = jnp.zeros(num_cells + 1, jnp.int32).at[cell].add(1)[:num_cells]
    starts = jnp.cumsum(counts) - counts
    overflow = jnp.sum(jnp.maximum(counts - capacity, 0))

    qcx, qcy = _cell_of(query, x_min, y_min, width, gx, gy)
    offsets = jnp.array([-1, 0, 1], jnp.int32)
    ncx = (qcx[:, None, None] + offsets[None, None, :])  # [N, 1, 3]
    ncy = (qcy[:, None, None] + offsets[None, :, None])  # [N, 3, 1]
    inside = (ncx >= 0) & (ncx < gx) & (ncy >= 0) & (ncy < gy)  # [N, 3, 3]
    ncell = jnp.where(inside, ncy * gx + ncx, 0).reshape(n, 9)
    inside = inside.reshape(n, 9) & query_mask[:, None]
    slot = jnp.arange(capacity, dtype=jnp.int32)
    filled = inside[:, :, None] & (slot[None, None, :] < counts[ncell][:, :, None])
    where_sorted = jnp.clip(starts[ncell][:, :, None] + slot[None, None, :], 0, p - 1)
    cand = jnp.where(filled, order[where_sorted], -1)
    return cand.reshape(n, 9 * capacity), overflow.astype(jnp.int32)


# --- public API --------------------------------------------------------------------------


def agent_table(positions, radii, mask, sigma, k: int, backend: str = "dense",
                cell_capacity: int | None = None, arena=None,
                cell_size: float | None = None) -> NeighbourTable:
    """Each agent's K agent neighbours of smallest clearance (:func:`agent_search`'s
    table)."""
    return agent_search(positions, radii, mask, sigma, k, backend, cell_capacity, arena,
                        cell_size)[0]


def agent_search(positions, radii, mask, sigma, k: int, backend: str = "dense",
                 cell_capacity: int | None = None, arena=None,
                 cell_size: float | None = None) -> tuple[NeighbourTable, Candidates]:
    """Each agent's K agent neighbours of smallest clearance, and every candidate the
    search looked at (the dropped-row certificate of jcbf.model.controller reads them).

    positions [N, 2] (m); radii [N] (m); mask [N] bool (False = padding); sigma [] (m,
    may be traced). Static: k >= 1 (the table's width, even when K > N - 1); backend
    ``"dense"`` or ``"cells"``; for the cell list, cell_capacity (agents per cell, default
    max(8, 2 k)), arena (x_min, y_min, x_max, y_max) m (default: the bounding box of the real
    positions, which must then be concrete) and cell_size (m, default sigma, which must
    then be concrete). Unused slots: idx i, valid False, clearance +inf.
    """
    k = _check_k(k)
    backend = _check_backend(backend)
    positions = jnp.asarray(positions)
    radii = jnp.asarray(radii, positions.dtype)
    mask = jnp.asarray(mask, bool)
    n = positions.shape[0]
    self_idx = jnp.arange(n, dtype=jnp.int32)
    if backend == "dense":
        dist = safe_norm(pairwise_offsets(positions, positions))
        clearance = dist - (radii[:, None] + radii[None, :])
        neighbour = ((dist <= sigma) & mask[:, None] & mask[None, :]
                     & ~jnp.eye(n, dtype=bool))
        return _dense(neighbour, clearance, k, self_idx), _all_candidates(neighbour)

    capacity = _capacity(cell_capacity, k)
    size = _cell_size(cell_size, _static_float(sigma), "sigma")
    grid = _grid(arena, size, positions, mask)
    width = jnp.maximum(sigma, size) * (1.0 + _CELL_MARGIN)
    cand, overflow = _cell_candidates(positions, mask, positions, mask, width, grid, capacity)
    safe = jnp.maximum(cand, 0)
    dist = safe_norm(positions[:, None, :] - positions[safe])
    clearance = dist - (radii[:, None] + radii[safe])
    ok = (cand >= 0) & (cand != self_idx[:, None]) & (dist <= sigma)
    return (_ranked(cand, ok, clearance, k, self_idx, overflow),
            Candidates(idx=safe, within=ok))


def obstacle_table(positions, radii, mask, obstacles, obstacle_radii, obstacle_mask, sigma,
                   k: int, backend: str = "dense", cell_capacity: int | None = None,
                   arena=None, cell_size: float | None = None) -> NeighbourTable:
    """Each agent's K obstacles of smallest clearance (:func:`obstacle_search`'s table)."""
    return obstacle_search(positions, radii, mask, obstacles, obstacle_radii, obstacle_mask,
                           sigma, k, backend, cell_capacity, arena, cell_size)[0]


def obstacle_search(positions, radii, mask, obstacles, obstacle_radii, obstacle_mask, sigma,
                    k: int, backend: str = "dense", cell_capacity: int | None = None,
                    arena=None, cell_size: float | None = None
                    ) -> tuple[NeighbourTable, Candidates]:
    """Each agent's K obstacles of smallest clearance, and every candidate looked at.

    positions [N, 2], radii [N], mask [N] (the agents); obstacles [M, 2] (m),
    obstacle_radii [M] (m), obstacle_mask [M] bool; sigma [] (m). Static arguments as in
    :func:`agent_table`, except that cell_size defaults to sigma + the largest real
    obstacle radius (both must then be concrete) and cell_capacity counts obstacles per
    cell (default max(8, 2 k)). Unused slots: idx 0, valid False, clearance +inf.
    """
    k = _check_k(k)
    backend = _check_backend(backend)
    positions = jnp.asarray(positions)
    radii = jnp.asarray(radii, positions.dtype)
    mask = jnp.asarray(mask, bool)
    obstacles = jnp.asarray(obstacles, positions.dtype).reshape(-1, 2)
    obstacle_radii = jnp.asarray(obstacle_radii, positions.dtype)
    obstacle_mask = jnp.asarray(obstacle_mask, bool)
    n = positions.shape[0]
    fill = jnp.zeros(n, jnp.int32)
    if backend == "dense":
        surface = (safe_norm(pairwise_offsets(positions, obstacles))
                   - obstacle_radii[None, :])
        clearance = surface - radii[:, None]
        neighbour = (surface <= sigma) & mask[:, None] & obstacle_mask[None, :]
        return _dense(neighbour, clearance, k, fill), _all_candidates(neighbour)

    capacity = _capacity(cell_capacity, k)
    host_radii, host_mask = _host_array(obstacle_radii), _host_array(obstacle_mask)
    sigma_f = _static_float(sigma)
    default = None
    if sigma_f is not None and host_radii is not None and host_mask is not None:
        real = host_radii[host_mask.astype(bool)]
        default = sigma_f + (float(real.max()) if real.size else 0.0)
    size = _cell_size(cell_size, default, "sigma + max obstacle radius")
    grid = _grid(arena, size, positions, mask)
    largest = jnp.max(jnp.where(obstacle_mask, obstacle_radii, 0.0), initial=0.0)
    width = jnp.maximum(sigma + largest, size) * (1.0 + _CELL_MARGIN)
    cand, overflow = _cell_candidates(positions, mask, obstacles, obstacle_mask, width, grid,
                                      capacity)
    safe = jnp.maximum(cand, 0)
    if obstacles.shape[0] == 0:
        surface = jnp.full(cand.shape, jnp.inf, positions.dtype)
    else:
        surface = (safe_norm(positions[:, None, :] - obstacles[safe]) - obstacle_radii[safe])
    clearance = surface - radii[:, None]
    ok = (cand >= 0) & (surface <= sigma)
    return _ranked(cand, ok, clearance, k, fill, overflow), Candidates(idx=safe, within=ok)
