"""The neighbour tables of one step, shared by the capped QP, the policy and the metrics.

With ``ControllerConfig(qp_agent_rows=K_a, qp_obstacle_rows=K_o)`` every agent keeps its
K_a agent and K_o obstacle neighbours of smallest clearance (:mod:`jcbf.model.neighbours`):
its QP has R = 1 + K_a + K_o + 4 rows instead of 1 + N + M + 4, the GNN's edges are the
same tables, and the collision check reads them, so a step costs O(N K) instead of
O(N^2). :func:`step_tables` computes them once per step; the rollout passes them to the
policy and to :func:`jcbf.model.env.step`.

The cap is an approximation of DESIGN 1 (a row for *every* neighbour within sigma), so
nothing it drops goes unreported: ``truncated`` marks the agents with more than K
neighbours, the controller certifies each solve against the dropped rows
(:func:`jcbf.model.controller.clf_cbf_controls`), and the cell list's overflow is counted.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from jcbf.common.arrays import safe_norm
from jcbf.common.errors import InputError
from jcbf.model import neighbours
from jcbf.model.neighbours import Candidates, NeighbourTable

# The cell grid's arena is the layout's bounding box grown by this (m) plus the
# perturbation: agents that leave it are clamped into its border cells, which keeps the
# tables exact but crowds those cells (reported as overflow).
ARENA_MARGIN = 2.0
ARENA_GRAIN = 8.0  # m


@dataclasses.dataclass(frozen=True)
class TableSpec:
    """Static description of the capped tables (a field of EnvParams, never traced).

    agent_rows, obstacle_rows: K_a, K_o; backend: "dense" or "cells"; cell_capacity: items
    per cell (None: max(8, 2 K)); arena (x_min, y_min, x_max, y_max) m and the two cell
    sizes (m): sigma for agents, sigma + the largest obstacle radius for obstacles.
    """

    agent_rows: int
    obstacle_rows: int
    backend: str = "dense"
    cell_capacity: int | None = None
    arena: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    agent_cell: float = 2.0
    obstacle_cell: float = 2.5


@struct.dataclass
class StepTables:
    """One step's tables: agents / obstacles [N, K_a] / [N, K_o] (NeighbourTable), and the
    candidates each search looked at (for the dropped-row certificate)."""

    agents: NeighbourTable
    obstacles: NeighbourTable
    agent_candidates: Candidates
    obstacle_candidates: Candidates

    @property
    def truncated(self) -> jax.Array:
        """[N] bool: the agent had more neighbours (agents or obstacles) than its table."""
        return self.agents.truncated | self.obstacles.truncated

    @property
    def cell_overflow(self) -> jax.Array:
        """[] int32: items that did not fit a cell this step (0 for the dense backend)."""
        return self.agents.cell_overflow + self.obstacles.cell_overflow


def table_spec(config, starts: np.ndarray, goals: np.ndarray, obstacles: np.ndarray,
               obstacle_radii: np.ndarray, reach: float, num_agents: int,
               num_obstacles: int) -> TableSpec | None:
    """The TableSpec of a ControllerConfig for a layout (None when it keeps all rows).

    starts, goals [N, 2], obstacles [M, 2], obstacle_radii [M] (m, the real ones);
    reach (m): how far the perturbation may move a point; num_agents, num_obstacles: the
    padded sizes. A cap that covers every possible neighbour (K_a >= N - 1 and K_o >= M)
    drops nothing, so it is no cap: None, and the results are today's all-rows ones bit
    for bit. (The capped path builds the same rows, bitwise, but XLA fuses the two
    programs differently, so over an episode their float rounding would drift apart.)
    """
    if config.qp_agent_rows is None:
        return None
    if config.qp_agent_rows >= num_agents - 1 and config.qp_obstacle_rows >= num_obstacles:
        return None
    points = np.concatenate([np.reshape(starts, (-1, 2)), np.reshape(goals, (-1, 2)),
                             np.reshape(obstacles, (-1, 2))])
    grow = ARENA_MARGIN + reach
    # Rounded outward to ARENA_GRAIN, so that layouts of one size (the random layouts of
    # one N, whatever their seed) share one static grid, hence one compiled program.
    lo = np.floor((points.min(axis=0) - grow) / ARENA_GRAIN) * ARENA_GRAIN
    hi = np.ceil((points.max(axis=0) + grow) / ARENA_GRAIN) * ARENA_GRAIN
    largest = float(np.max(obstacle_radii)) if np.size(obstacle_radii) else 0.0
    return TableSpec(
        agent_rows=config.qp_agent_rows, obstacle_rows=config.qp_obstacle_rows,
        backend=config.neighbour_backend, cell_capacity=config.cell_capacity,
        arena=tuple(float(v) for v in (lo[0], lo[1], hi[0], hi[1])),
        agent_cell=float(config.sigma), obstacle_cell=float(config.sigma) + largest)


# Teams of more agents than this get a cap by default on the command line
# (jcbf.cli.common.default_cap; --qp-rows all keeps every row), which keeps this many
# times the most neighbours any agent has at its start or goal.
LARGE_TEAM = 256
DENSITY_HEADROOM = 2


def packing_bound(scenario, sigma: float) -> int:
    """The most other agents within sigma of an agent while no two overlap: their disks
    lie, disjoint, in the disk of radius sigma + r around it (r the smallest agent
    radius), with the agent's own, so at most ``floor(((sigma + r) / r)^2) - 1`` of them
    (204 at sigma = 2 m, r = 0.15 m)."""
    r = float(np.min(scenario.agent_radii))
    return int(math.floor(((sigma + r) / r) ** 2)) - 1


def _most_within(points: np.ndarray, others: np.ndarray, reach: float,
                 exclude_self: bool) -> int:
    """The most of `others` [M, 2] within `reach` of one of `points` [P, 2] (blocks of
    1,024 points, so memory stays O(1,024 M))."""
    most = 0
    for start in range(0, len(points), 1024):
        block = points[start:start + 1024]
        near = np.linalg.norm(block[:, None, :] - others[None, :, :], axis=-1) <= reach
        most = max(most, int(near.sum(axis=1).max()) - (1 if exclude_self else 0))
    return most


def covering_rows(scenario, sigma: float) -> tuple[int, int]:
    """(K_a, K_o): the default table sizes of a large team (``jcbf.cli``'s covering cap).

    * Agents: DENSITY_HEADROOM times the most agents any agent has within sigma at the
      layout's starts or goals (its density; the perturbation moves them by a few cm),
      at most the :func:`packing_bound` and N - 1. An agent may still meet more
      neighbours on its way: its table is then ``truncated`` and its solve certified
      against the rows it dropped (:func:`jcbf.model.controller.clf_cbf_controls`),
      both counted.
    * Obstacles: every obstacle one neighbourhood can hold, exactly: two obstacles in
      the same neighbourhood have centres within 2 (sigma + R_max) (+ twice the largest
      move of the obstacle perturbation) of each other, so no neighbourhood holds more
      than the most obstacles any obstacle has within that distance (itself included),
      at most M.
    """
    n, m = scenario.num_agents, scenario.num_obstacles
    starts = np.asarray(scenario.starts, float)
    goals = np.asarray(scenario.goals, float)
    seen = max(_most_within(starts, starts, sigma, True),
               _most_within(goals, goals, sigma, True), 1)
    agents = max(min(n - 1, packing_bound(scenario, sigma), DENSITY_HEADROOM * seen), 1)
    if m == 0:
        return agents, 1
    reach = (2.0 * (sigma + float(np.max(scenario.obstacle_radii)))
             + 2.0 * math.sqrt(2.0) * float(np.max(scenario.obstacle_perturb)))
    centres = np.asarray(scenario.obstacles, float)
    return agents, max(min(m, _most_within(centres, centres, reach, False)), 1)


def covering_cell_capacity(scenario, sigma: float, obstacle_rows: int) -> int:
    """Items per cell of the cell list that no cell exceeds while no two agents overlap:
    agents with centres in a sigma x sigma cell lie, disjoint, in a (sigma + 2 r) square,
    at most ``(sigma + 2 r)^2 / (pi r^2)`` of them; an obstacle cell holds at most the
    obstacles of one neighbourhood (`obstacle_rows`, :func:`covering_rows`)."""
    r = float(np.min(scenario.agent_radii))
    agents = int(math.floor((sigma + 2.0 * r) ** 2 / (math.pi * r * r)))
    return max(agents, obstacle_rows, 1)


def step_tables(state, params) -> StepTables:
    """The tables of `state` (jcbf.model.env.EnvState) under ``params.tables``
    (jcbf.model.env.EnvParams, which must be capped). O(N K) with the cell list."""
    spec: TableSpec = params.tables
    if spec is None:
        raise InputError("step_tables needs capped EnvParams (ControllerConfig."
                         "qp_agent_rows / qp_obstacle_rows set)")
    cells = spec.backend == "cells"
    agents, agent_cand = neighbours.agent_search(
        state.positions, params.agent_radii, params.agent_mask, params.sigma,
        spec.agent_rows, spec.backend, spec.cell_capacity,
        spec.arena if cells else None, spec.agent_cell if cells else None)
    obstacles, obstacle_cand = neighbours.obstacle_search(
        state.positions, params.agent_radii, params.agent_mask, state.obstacles,
        params.obstacle_radii, params.obstacle_mask, params.sigma, spec.obstacle_rows,
        spec.backend, spec.cell_capacity, spec.arena if cells else None,
        spec.obstacle_cell if cells else None)
    return StepTables(agents=agents, obstacles=obstacles, agent_candidates=agent_cand,
                      obstacle_candidates=obstacle_cand)


def index_order(table: NeighbourTable) -> tuple[jax.Array, jax.Array]:
    """(idx, valid) [N, K] with the valid entries in increasing index order (then the
    unused slots), so that the capped QP lists its rows in the all-rows QP's order."""
    big = jnp.iinfo(jnp.int32).max
    order = jnp.argsort(jnp.where(table.valid, table.idx, big), axis=1, stable=True)
    return (jnp.take_along_axis(table.idx, order, axis=1),
            jnp.take_along_axis(table.valid, order, axis=1))


def gatherable_obstacles(obstacles: jax.Array, obstacle_radii: jax.Array
                         ) -> tuple[jax.Array, jax.Array]:
    """obstacles [M, 2] and radii [M] that a table's idx can gather from: with M = 0 one
    far dummy (every slot of such a table is unused, so it never counts)."""
    if obstacles.shape[0] > 0:
        return obstacles, obstacle_radii
    return (jnp.full((1, 2), 1e6, obstacles.dtype), jnp.ones((1,), obstacle_radii.dtype))


def max_step_travel(params) -> jax.Array:
    """[] m: how far one agent moves in one step at most, dt * u_max * sqrt(2)."""
    return params.dt * params.u_max * math.sqrt(2.0)


def pair_clearances(positions, obstacles, params, tables: StepTables
                    ) -> tuple[jax.Array, jax.Array]:
    """Clearances (m) of every table entry at `positions` [N, 2] (e.g. after the step):
    agents [N, K_a] and obstacles [N, K_o], +inf in unused slots. A pair that overlaps
    after a step had a clearance below 2 max_step_travel before it, so it is in the table
    unless the table was full of closer ones (:func:`collision_check_complete`)."""
    ta, to = tables.agents, tables.obstacles
    r = params.agent_radii
    d_a = safe_norm(positions[:, None, :] - positions[ta.idx])
    c_a = jnp.where(ta.valid, d_a - r[:, None] - r[ta.idx], jnp.inf)
    obstacles, obstacle_radii = gatherable_obstacles(obstacles, params.obstacle_radii)
    d_o = safe_norm(positions[:, None, :] - obstacles[to.idx])
    c_o = jnp.where(to.valid, d_o - r[:, None] - obstacle_radii[to.idx], jnp.inf)
    return c_a, c_o


def collision_check_complete(params, tables: StepTables) -> jax.Array:
    """[N] bool: every pair that can overlap after this step is in agent i's tables. False
    only when a table is full and its last (largest) clearance is below 2 max_step_travel
    (a closer neighbour could have been left out)."""
    reach = 2.0 * max_step_travel(params)
    full = lambda t: t.truncated & (t.clearance[:, -1] < reach)
    return ~(full(tables.agents) | full(tables.obstacles))
