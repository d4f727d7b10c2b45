"""Large random layouts at constant density (issue 14): N agents, M obstacles, one seed.

:func:`random_scenario` draws, in a square arena centred on the origin whose side grows
as ``sqrt(N / density)`` (so the number of agents per m^2 stays the same at every team
size, as in GCBF+), first the obstacles, then the starts, then the goals. Each set is
drawn sequentially in blocks of candidates, uniform in the arena (every disk lies wholly
inside it); a block is checked at once (NumPy) against everything already placed, and
against the earlier candidates of its own block that survived that check, so every
accepted disk respects the minimum gaps:

* obstacles do not overlap each other (they may touch);
* start disks are at least ``clearance`` apart (surface to surface), and as far from
  every obstacle surface; likewise goal disks. A start and a goal may overlap: they are
  never occupied at once by two agents at t = 0.

The layout is a function of ``(num_agents, num_obstacles, seed)`` and the keyword sizes:
one :class:`numpy.random.Generator` seeded with ``seed`` draws everything. Starts and goals
are the scenario's base layout with no perturbation (``perturb = 0``): another seed is
another layout. The scenario-file schema has no seed key; the written file records the
explicit positions, and ``description`` the seed and sizes that redraw them.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from jcbf.common.errors import InputError
from jcbf.common.validate import check_int, check_number, check_seed
from jcbf.scenarios.types import AGENT_RADIUS, MAX_STEPS, OBSTACLE_RADIUS, Scenario

# Agents per m^2: 8 agents in a 4 m x 4 m arena, GCBF+'s training size (their teams of
# 512 agents in 32 m x 32 m keep it); 1,024 agents get a 45.3 m arena, 4,096 a 90.5 m one.
DENSITY = 0.5

# Episode length: MAX_STEPS (500) for the 4 m arena of 8 agents, in proportion to the
# side beyond it (trips grow with the side).
STEPS_PER_METRE = MAX_STEPS / 4.0

# Candidate blocks: at most this many per draw, and at most this many draws per set.
MAX_BLOCK = 2048
MAX_ROUNDS = 200


def arena_side(num_agents: int, density: float = DENSITY) -> float:
    """Side (m) of the square arena of `num_agents` agents at `density` agents per m^2."""
    return math.sqrt(num_agents / density)


def _frozen(array: np.ndarray) -> np.ndarray:
    """A read-only float64 copy, as validate_scenario returns its arrays."""
    out = np.array(array, dtype=np.float64)
    out.setflags(write=False)
    return out


def _far_from(cand: np.ndarray, radius: float, points: np.ndarray, radii: np.ndarray,
              gap: float) -> np.ndarray:
    """[B] bool: candidate disks (radius) at least `gap` from every disk (points, radii)."""
    if points.shape[0] == 0:
        return np.ones(cand.shape[0], bool)
    need = radius + radii[None, :] + gap
    return ~np.any(_dist2(cand, points) < need * need, axis=1)


def _dist2(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """[P, Q] squared distances between a [P, 2] and b [Q, 2] (no [P, Q, 2] temporary)."""
    dx = np.subtract.outer(a[:, 0], b[:, 0])
    dy = np.subtract.outer(a[:, 1], b[:, 1])
    dx *= dx
    dy *= dy
    dx += dy
    return dx


def _draw_set(rng: np.random.Generator, count: int, radius: float, half: float, gap: float,
              fixed: list[tuple[np.ndarray, np.ndarray, float]], field: str,
              what: str) -> np.ndarray:
    """`count` disk centres of `radius` in the square [-half + radius, half - radius]^2,
    at least `gap` apart from each other and `fixed` (points, radii, gap) disks."""
    lo, hi = -half + radius, half - radius
    placed = np.zeros((0, 2))
    for _ in range(MAX_ROUNDS):
        need = count - placed.shape[0]
        if need == 0:
            return placed
        block = min(MAX_BLOCK, max(64, 2 * need))
        cand = rng.uniform(lo, hi, size=(block, 2))
        ok = np.ones(block, bool)
        for points, radii, fixed_gap in fixed:
            ok &= _far_from(cand, radius, points, radii, fixed_gap)
        ok &= _far_from(cand, radius, placed, np.full(placed.shape[0], radius), gap)
        # Against the earlier candidates of this block that passed so far (a conservative
        # sequential rule: a candidate that later loses still vetoes the ones after it).
        cand_ok = cand[ok]
        if cand_ok.shape[0] > 1:
            clash = np.tril(_dist2(cand_ok, cand_ok) < (2.0 * radius + gap) ** 2, k=-1)
            cand_ok = cand_ok[~np.any(clash, axis=1)]
        placed = np.concatenate([placed, cand_ok[:need]])
    if placed.shape[0] == count:
        return placed
    raise InputError.for_field(
        field, f"= {count}: could place only {placed.shape[0]} {what} in the "
        f"{2 * half:.3g} m arena after {MAX_ROUNDS} draws; lower the density, the number "
        "of obstacles or the clearance")


def random_scenario(num_agents: Any, num_obstacles: Any, seed: Any, *,
                    density: Any = DENSITY, agent_radius: Any = AGENT_RADIUS,
                    obstacle_radius: Any = OBSTACLE_RADIUS, clearance: Any = None,
                    max_steps: Any = None, name: str = "random") -> Scenario:
    """A random layout of `num_agents` agents and `num_obstacles` obstacles.

    num_agents >= 1, num_obstacles >= 0, seed in [0, 2**32). density: agents per m^2
    (default 0.5: the 4 m x 4 m arena of 8 agents); the arena is the square of side
    ``sqrt(num_agents / density)`` m centred on the origin. agent_radius, obstacle_radius
    (m, > 0). clearance: the least surface gap (m) between two starts, two goals, or a
    start or goal and an obstacle (default 2 * agent_radius). max_steps: default
    ``max(500, ceil(125 * side))``. Deterministic in all of these. Raises InputError
    naming the field when an argument is bad or the disks do not fit (after a bounded
    number of draws). The result is valid by construction (read-only float64 arrays, as
    :func:`~jcbf.scenarios.validate_scenario` returns them, which accepts it); it is not
    passed through that check here, whose overlap tests are O(N^2) (about 6 s at 4,096
    agents on a 2-core CPU).
    """
    if not isinstance(name, str) or not name.strip():
        raise InputError.for_field("name", f"must be a non-empty string, got {name!r}")
    n = check_int("num_agents", num_agents, 1)
    m = check_int("num_obstacles", num_obstacles, 0)
    seed = check_seed("seed", seed)
    density = check_number("density", density, 0.0, inclusive=False)
    r = check_number("agent_radius", agent_radius, 0.0, inclusive=False)
    big_r = check_number("obstacle_radius", obstacle_radius, 0.0, inclusive=False)
    gap = 2.0 * r if clearance is None else check_number("clearance", clearance, 0.0)
    side = arena_side(n, density)
    half = side / 2.0
    if max_steps is None:
        max_steps = max(MAX_STEPS, math.ceil(STEPS_PER_METRE * side))
    max_steps = check_int("max_steps", max_steps, 1)
    if r >= half:
        raise InputError.for_field(
            "agent_radius", f"must be < half the arena side ({half:.3g} m), got {r:g}")
    if m and big_r >= half:
        raise InputError.for_field(
            "obstacle_radius", f"must be < half the arena side ({half:.3g} m), got {big_r:g}")

    rng = np.random.default_rng(seed)
    obstacles = _draw_set(rng, m, big_r, half, 0.0, [], "num_obstacles", "obstacles")
    obstacle_radii = np.full(m, big_r)
    around = [(obstacles, obstacle_radii, gap)]
    starts = _draw_set(rng, n, r, half, gap, around, "num_agents", "starts")
    goals = _draw_set(rng, n, r, half, gap, around, "num_agents", "goals")
    scenario = Scenario(
        name=name,
        starts=_frozen(starts),
        goals=_frozen(goals),
        obstacles=_frozen(obstacles.reshape(-1, 2)),
        agent_radii=_frozen(np.full(n, r)),
        obstacle_radii=_frozen(obstacle_radii),
        max_steps=max_steps,
        description=(
            f"Random layout, seed {seed}: {n} agents (radius {r:g} m) and {m} obstacles "
            f"(radius {big_r:g} m) in a {side:.4g} m square arena centred on the origin "
            f"({density:g} agents/m^2); starts, goals and obstacles at least {gap:g} m "
            f"apart. Redraw: jcbf.scenarios.random_scenario({n}, {m}, {seed}, "
            f"density={density!r}, agent_radius={r!r}, obstacle_radius={big_r!r}, "
            f"clearance={gap!r}, max_steps={max_steps})."
        ),
    )
    # Valid by construction (tests/test_random_layout.py checks it with validate_scenario),
    # so the O(N^2) overlap checks of check_scenario (seconds at 4,096 agents) are skipped.
    return scenario
