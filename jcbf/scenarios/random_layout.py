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

With ``goal_distance = L`` each agent's goal is drawn instead uniform in the disc of
radius L around its own start (intersected with the arena, same gap rules), so trips have
the same length distribution at every team size.

The layout is a function of ``(num_agents, num_obstacles, seed)`` and the keyword sizes:
one :class:`numpy.random.Generator` seeded with ``seed`` draws everything. Starts and goals
are the scenario's base layout; ``perturb`` (default 0) is its per-axis start/goal jitter,
which :func:`jcbf.model.env.reset` re-draws every episode (obstacles stay put). The
scenario-file schema has no seed key; the written file records the explicit positions,
and ``description`` the seed and sizes that redraw them.

Every tool stores a scenario as a name (``TrainConfig.scenario``, ``--scenario``), so a
random layout has one too: :func:`random_scenario_name` gives the canonical
``random(agents=N,obstacles=M,seed=S[,goal_distance=L][,perturb=P])``,
:func:`parse_random_name` reads it back, and :func:`jcbf.scenarios.get_scenario` builds
it.
"""

from __future__ import annotations

import math
import re
from typing import Any

import numpy as np

from jcbf.common.errors import InputError
from jcbf.common.validate import check_int, check_number, check_seed
from jcbf.scenarios.types import (
    AGENT_RADIUS,
    MAX_STEPS,
    OBSTACLE_RADIUS,
    Scenario,
    ScenarioError,
)

# Agents per m^2: 8 agents in a 4 m x 4 m arena, GCBF+'s training size (their teams of
# 512 agents in 32 m x 32 m keep it); 1,024 agents get a 45.3 m arena, 4,096 a 90.5 m one.
DENSITY = 0.5

# Episode length: MAX_STEPS (500) for the 4 m arena of 8 agents, in proportion to the
# side beyond it (trips grow with the side).
STEPS_PER_METRE = MAX_STEPS / 4.0

# Candidate blocks: at most this many per draw, and at most this many draws per set.
MAX_BLOCK = 2048
MAX_ROUNDS = 200
# Goals within goal_distance: one candidate per unplaced agent per round (the first
# MAX_BLOCK of them), so an agent whose disc is mostly blocked needs many rounds (a round
# with few agents left is cheap).
MAX_GOAL_ROUNDS = 2000

# The keys of a random layout's name -> random_scenario's arguments, in the canonical order.
NAME_KEYS = {"agents": "num_agents", "obstacles": "num_obstacles", "seed": "seed",
             "goal_distance": "goal_distance", "perturb": "perturb"}
NAME_FORM = "random(agents=N,obstacles=M,seed=S[,goal_distance=L][,perturb=P])"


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


def _draw_near(rng: np.random.Generator, starts: np.ndarray, reach: float, radius: float,
               half: float, gap: float, fixed: list[tuple[np.ndarray, np.ndarray, float]]
               ) -> np.ndarray:
    """[N, 2] goal centres of `radius`: goal i uniform in the disc of radius `reach`
    around starts[i] [N, 2], intersected with [-half + radius, half - radius]^2, at least
    `gap` apart from each other and from the `fixed` (points, radii, gap) disks."""
    n = starts.shape[0]
    lo, hi = -half + radius, half - radius
    # Each agent samples the box of its disc clipped to the arena and rejects points
    # outside the disc: uniform in disc & arena, and since the start lies in the arena,
    # at least pi/4 of the box is accepted (sampling the whole disc would accept only
    # about side^2 / (pi reach^2) of the draws when reach >> side).
    box_lo = np.maximum(starts - reach, lo)
    box_hi = np.minimum(starts + reach, hi)
    goals = np.zeros((n, 2))
    placed = np.zeros(n, bool)
    for _ in range(MAX_GOAL_ROUNDS):
        # At most MAX_BLOCK agents a round bounds the [B, N] distance temporaries.
        todo = np.flatnonzero(~placed)[:MAX_BLOCK]
        if todo.size == 0:
            return goals
        cand = box_lo[todo] + rng.uniform(size=(todo.size, 2)) * (box_hi[todo] - box_lo[todo])
        off = cand - starts[todo]
        ok = np.einsum("ij,ij->i", off, off) <= reach * reach
        for points, radii, fixed_gap in fixed:
            ok &= _far_from(cand, radius, points, radii, fixed_gap)
        ok &= _far_from(cand, radius, goals[placed], np.full(int(placed.sum()), radius), gap)
        # Against the earlier accepted candidates of this round (conservative, as in
        # _draw_set: a candidate that later loses still vetoes the ones after it).
        keep = np.flatnonzero(ok)
        if keep.size > 1:
            pts = cand[keep]
            clash = np.tril(_dist2(pts, pts) < (2.0 * radius + gap) ** 2, k=-1)
            keep = keep[~np.any(clash, axis=1)]
        goals[todo[keep]] = cand[keep]
        placed[todo[keep]] = True
    if placed.all():
        return goals
    raise InputError.for_field(
        "goal_distance", f"= {reach:g}: could place only {int(placed.sum())} of {n} goals "
        f"within {reach:g} m of their starts after {MAX_GOAL_ROUNDS} draws; raise "
        "goal_distance or lower the density, the number of obstacles or the clearance")


def _short(x: float) -> str:
    """`x` as typed (4, 0.5, 1e-05): ``:g``, or the exact repr where :g would round."""
    text = f"{x:g}"
    return text if float(text) == x else repr(x)


def _check_name_args(num_agents: Any, num_obstacles: Any, seed: Any, goal_distance: Any,
                     perturb: Any) -> tuple[int, int, int, float | None, float]:
    """The arguments a random layout's name records, checked (InputError names the field)."""
    n = check_int("num_agents", num_agents, 1)
    m = check_int("num_obstacles", num_obstacles, 0)
    seed = check_seed("seed", seed)
    if goal_distance is not None:
        goal_distance = check_number("goal_distance", goal_distance, 0.0, inclusive=False)
    perturb = check_number("perturb", perturb, 0.0)
    return n, m, seed, goal_distance, perturb


def random_scenario_name(num_agents: Any, num_obstacles: Any, seed: Any,
                         goal_distance: Any = None, perturb: Any = 0.0) -> str:
    """The canonical name of ``random_scenario(num_agents, num_obstacles, seed,
    goal_distance=goal_distance, perturb=perturb)`` (other sizes at their defaults), e.g.
    ``random(agents=8,obstacles=1,seed=0)`` or
    ``random(agents=1024,obstacles=128,seed=3,goal_distance=4,perturb=0.5)``: options at
    their defaults are left out, numbers written as typed (and read back exactly by
    :func:`parse_random_name`). Raises InputError naming random_scenario's field."""
    n, m, seed, goal_distance, perturb = _check_name_args(
        num_agents, num_obstacles, seed, goal_distance, perturb)
    parts = [f"agents={n}", f"obstacles={m}", f"seed={seed}"]
    if goal_distance is not None:
        parts.append(f"goal_distance={_short(goal_distance)}")
    if perturb != 0.0:
        parts.append(f"perturb={_short(perturb)}")
    return f"random({','.join(parts)})"


def _name_error(name: str, detail: str) -> ScenarioError:
    return ScenarioError(f"scenario {name!r}: {detail}")


def parse_random_name(name: str) -> dict[str, Any]:
    """The random_scenario arguments of a name ``random(agents=N,obstacles=M,seed=S
    [,goal_distance=L][,perturb=P])`` (keys in any order, spaces allowed), as a dict with
    keys num_agents, num_obstacles, seed, goal_distance (None if absent), perturb (0.0 if
    absent). A malformed name, an unknown, repeated or missing key or a bad value is a
    one-line ScenarioError that names the key (in the name's own words: agents, not
    num_agents)."""
    if not isinstance(name, str):
        raise ScenarioError(f"scenario name must be a string, got {name!r}")
    if name.strip() == "random":
        # The CLIs turn their --scenario random and its size flags into a full name.
        raise _name_error(name, f"a random layout needs its size; the form is {NAME_FORM}")
    match = re.fullmatch(r"\s*random\s*\((.*)\)\s*", name)
    if match is None:
        raise _name_error(name, f"not a random layout name; the form is {NAME_FORM}")
    raw: dict[str, str] = {}
    for item in match.group(1).split(","):
        key, eq, value = (part.strip() for part in item.partition("="))
        if not eq or not key or not value:
            raise _name_error(name, f"{item.strip()!r} is not key=value; the form is "
                              f"{NAME_FORM}")
        if key not in NAME_KEYS:
            raise _name_error(name, f"unknown key {key!r}; the keys are "
                              f"{', '.join(NAME_KEYS)}")
        if key in raw:
            raise _name_error(name, f"key {key!r} given twice")
        raw[key] = value
    missing = [key for key in ("agents", "obstacles", "seed") if key not in raw]
    if missing:
        raise _name_error(name, f"missing key {missing[0]!r}; the form is {NAME_FORM}")
    values: dict[str, Any] = {"goal_distance": None, "perturb": 0.0}
    for key, text in raw.items():
        if key in ("agents", "obstacles", "seed"):
            # Digits only: int() would also take "1_000" and " 8"; anything else is kept
            # as text so that the check below reports it as typed.
            values[NAME_KEYS[key]] = int(text) if re.fullmatch(r"[+-]?\d+", text) else text
        else:
            try:
                values[NAME_KEYS[key]] = float(text)
            except ValueError:
                values[NAME_KEYS[key]] = text
    fields = {field: key for key, field in NAME_KEYS.items()}
    try:
        checked = _check_name_args(values["num_agents"], values["num_obstacles"],
                                   values["seed"], values["goal_distance"], values["perturb"])
    except InputError as err:
        key = fields.get(err.field, err.field)
        raise _name_error(name, f"{key}{err.sep}{err.detail}") from None
    return dict(zip(("num_agents", "num_obstacles", "seed", "goal_distance", "perturb"),
                    checked, strict=True))


def random_from_name(name: str) -> Scenario:
    """The random layout named `name` (:func:`parse_random_name`), called by its canonical
    name. A layout that cannot be drawn is a ScenarioError naming the key at fault."""
    args = parse_random_name(name)
    canonical = random_scenario_name(**args)
    try:
        return random_scenario(**args, name=canonical)
    except InputError as err:
        fields = {field: key for key, field in NAME_KEYS.items()}
        if err.field is None:
            raise _name_error(canonical, str(err)) from None
        key = fields.get(err.field, err.field)
        raise _name_error(canonical, f"{key}{err.sep}{err.detail}") from None


def random_scenario(num_agents: Any, num_obstacles: Any, seed: Any, *,
                    density: Any = DENSITY, agent_radius: Any = AGENT_RADIUS,
                    obstacle_radius: Any = OBSTACLE_RADIUS, clearance: Any = None,
                    max_steps: Any = None, goal_distance: Any = None,
                    perturb: Any = 0.0, name: str = "random") -> Scenario:
    """A random layout of `num_agents` agents and `num_obstacles` obstacles.

    num_agents >= 1, num_obstacles >= 0, seed in [0, 2**32). density: agents per m^2
    (default 0.5: the 4 m x 4 m arena of 8 agents); the arena is the square of side
    ``sqrt(num_agents / density)`` m centred on the origin. agent_radius, obstacle_radius
    (m, > 0). clearance: the least surface gap (m) between two starts, two goals, or a
    start or goal and an obstacle (default 2 * agent_radius). goal_distance (m, > 0, or
    None): draw each goal uniform within this distance of its own start (and inside the
    arena) instead of anywhere in the arena. perturb (m, >= 0): the scenario's per-axis
    start/goal jitter half-width, re-drawn each episode by the environment; obstacles
    are not perturbed. max_steps: default ``max(500, ceil(125 * side))``, or
    ``max(500, ceil(125 * goal_distance))`` with goal_distance (trips no longer grow with
    the side). Deterministic in all of these. Raises InputError naming the field when an
    argument is bad or the disks do not fit (after a bounded number of draws). The
    result is valid by construction (read-only float64 arrays, as
    :func:`~jcbf.scenarios.validate_scenario` returns them, which accepts it); it is not
    passed through that check here, whose overlap tests are O(N^2) (about 6 s at 4,096
    agents on a 2-core CPU).
    """
    if not isinstance(name, str) or not name.strip():
        raise InputError.for_field("name", f"must be a non-empty string, got {name!r}")
    n, m, seed, reach, jitter = _check_name_args(num_agents, num_obstacles, seed,
                                                 goal_distance, perturb)
    density = check_number("density", density, 0.0, inclusive=False)
    r = check_number("agent_radius", agent_radius, 0.0, inclusive=False)
    big_r = check_number("obstacle_radius", obstacle_radius, 0.0, inclusive=False)
    gap = 2.0 * r if clearance is None else check_number("clearance", clearance, 0.0)
    side = arena_side(n, density)
    half = side / 2.0
    if max_steps is None:
        trip = side if reach is None else reach  # the longest straight trip, roughly
        max_steps = max(MAX_STEPS, math.ceil(STEPS_PER_METRE * trip))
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
    if reach is None:
        goals = _draw_set(rng, n, r, half, gap, around, "num_agents", "goals")
    else:
        goals = _draw_near(rng, starts, reach, r, half, gap, around)
    scenario = Scenario(
        name=name,
        starts=_frozen(starts),
        goals=_frozen(goals),
        obstacles=_frozen(obstacles.reshape(-1, 2)),
        agent_radii=_frozen(np.full(n, r)),
        obstacle_radii=_frozen(obstacle_radii),
        max_steps=max_steps,
        perturb=jitter,
        description=(
            f"Random layout, seed {seed}: {n} agents (radius {r:g} m) and {m} obstacles "
            f"(radius {big_r:g} m) in a {side:.4g} m square arena centred on the origin "
            f"({density:g} agents/m^2); starts, goals and obstacles at least {gap:g} m "
            f"apart"
            + ("" if reach is None else f"; each goal within {reach:g} m of its start")
            + ("" if jitter == 0.0 else
               f"; starts and goals jitter by up to {jitter:g} m per axis")
            + f". Redraw: jcbf.scenarios.random_scenario({n}, {m}, {seed}, "
            f"density={density!r}, agent_radius={r!r}, obstacle_radius={big_r!r}, "
            f"clearance={gap!r}, max_steps={max_steps}, goal_distance={reach!r}, "
            f"perturb={jitter!r})."
        ),
    )
    # Valid by construction (tests/test_random_layout.py checks it with validate_scenario),
    # so the O(N^2) overlap checks of check_scenario (seconds at 4,096 agents) are skipped.
    return scenario
