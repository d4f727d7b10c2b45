"""The paper's named scenarios (DESIGN 3): deterministic base layouts plus the sizes of
their seeded perturbation."""

from __future__ import annotations

import os
import re
from collections.abc import Callable

import numpy as np

from jcbf.scenarios.circle import NAME_FORM as CIRCLE_NAME_FORM
from jcbf.scenarios.circle import circle_from_name
from jcbf.scenarios.files import load_scenario_file
from jcbf.scenarios.random_layout import NAME_FORM, random_from_name
from jcbf.scenarios.types import (
    AGENT_RADIUS,
    MAX_STEPS,
    OBSTACLE_RADIUS,
    Scenario,
    ScenarioError,
    check_scenario,
)


def _named(
    name: str,
    starts: list[list[float]],
    goals: list[list[float]],
    obstacles: list[list[float]],
    description: str,
    *,
    max_steps: int = MAX_STEPS,
    perturb: float = 0.0,
    obstacle_perturb: float = 0.0,
    shift: float = 0.0,
    obstacle_radius: float = OBSTACLE_RADIUS,
) -> Scenario:
    starts_arr = np.array(starts, dtype=float)
    obstacles_arr = np.array(obstacles, dtype=float).reshape(-1, 2)
    scenario = Scenario(
        name=name,
        starts=starts_arr,
        goals=np.array(goals, dtype=float),
        obstacles=obstacles_arr,
        agent_radii=np.full(len(starts_arr), AGENT_RADIUS),
        obstacle_radii=np.full(len(obstacles_arr), obstacle_radius),
        max_steps=max_steps,
        perturb=perturb,
        obstacle_perturb=obstacle_perturb,
        shift=shift,
        description=" ".join(description.split()),
    )
    return check_scenario(scenario, f"named scenario {name!r}")


def poc() -> Scenario:
    """Paper's proof of concept: 4 agents top -> bottom through 4 obstacles at y = 0."""
    return _named(
        "poc",
        starts=[[-1.5, 2.5], [-0.5, 2.5], [0.5, 2.5], [1.5, 2.5]],
        goals=[[0.5, -2.5], [-1.5, -2.5], [-0.5, -2.5], [2.1, -2.5]],
        # Surface gaps 0.8, 0.8 and 0.4 m: only the last one (obstacles 2, 3) is one-agent.
        obstacles=[[-2.5, 0.0], [-0.7, 0.0], [1.1, 0.0], [2.5, 0.0]],
        perturb=0.2,
        description="""
            Proof of concept (paper): 4 agents start on y = 2.5 and go to y = -2.5 in a
            shuffled order, so agents 0, 1 and 2 cross paths while passing a row of 4
            obstacles at y = 0. Gaps between obstacle surfaces are 0.8, 0.8 and 0.4 m; the
            last (obstacles 2 and 3, x = 1.6..2.0) fits one agent (0.3 m wide) and lies on
            agent 3's straight line. Starts and goals jitter by up to 0.2 m per axis.
        """,
    )


# narrow_passage wall: centres 0.9 m apart (disks overlap by 0.1 m, so nothing leaks between
# them) except the pair at x = +-0.7, whose surfaces are 1.4 - 2 * 0.5 = 0.4 m apart.
_WALL_X = (-3.4, -2.5, -1.6, -0.7, 0.7, 1.6, 2.5, 3.4)


def narrow_passage() -> Scenario:
    """Two pairs swap sides of a wall through its single one-agent gap."""
    return _named(
        "narrow_passage",
        starts=[[-1.0, 2.0], [1.0, 2.0], [-1.0, -2.0], [1.0, -2.0]],
        goals=[[1.0, -2.0], [-1.0, -2.0], [1.0, 2.0], [-1.0, 2.0]],
        obstacles=[[x, 0.0] for x in _WALL_X],
        perturb=0.1,
        description="""
            Narrow passage: a wall of 8 overlapping obstacle disks along y = 0 spanning
            x = -3.9..3.9 has a single 0.4 m gap at x = 0, wider than one agent (0.3 m) and
            narrower than two side by side. Two agents above and two below swap sides
            diagonally; all four straight lines cross at the gap, and agents 0/3 and 1/2
            travel the same line head-on, so they must take turns (yield) to get through.
            Starts and goals jitter by up to 0.1 m per axis.
        """,
    )


# The ordering passage: two large disks whose inflated surfaces leave a one-agent gap.
_ORDERING_RADIUS = 2.0  # m
_ORDERING_GAP = 0.4  # m between the disks' surfaces, as narrow_passage's


def ordering_passage() -> Scenario:
    """narrow_passage's swap through a gap between two large disks: only ordering is
    hard."""
    centre = _ORDERING_RADIUS + _ORDERING_GAP / 2
    return _named(
        "ordering_passage",
        starts=[[-1.0, 3.0], [1.0, 3.0], [-1.0, -3.0], [1.0, -3.0]],
        goals=[[1.0, -3.0], [-1.0, -3.0], [1.0, 3.0], [-1.0, 3.0]],
        obstacles=[[-centre, 0.0], [centre, 0.0]],
        obstacle_radius=_ORDERING_RADIUS,
        perturb=0.1,
        description="""
            Ordering passage: narrow_passage's two pairs swap sides diagonally through the
            same 0.4 m gap at the origin, but the gap is between two disks of radius 2 m
            instead of a wall of overlapping 0.5 m disks. Convex walls have no notch where
            two inflated disks meet, so a lone agent slides along them to the gap from every
            start of its approach (the basin map, docs/failures) and the only difficulty
            left is who goes first. Starts and goals jitter by up to 0.1 m per axis.
        """,
    )


def cross() -> Scenario:
    """4 agents from N, E, S, W to the opposite side; all paths meet at the origin."""
    return _named(
        "cross",
        starts=[[0.0, 2.2], [2.2, 0.0], [0.0, -2.2], [-2.2, 0.0]],
        goals=[[0.0, -2.2], [-2.2, 0.0], [0.0, 2.2], [2.2, 0.0]],
        obstacles=[[1.5, 1.5], [-1.5, 1.5], [-1.5, -1.5], [1.5, -1.5]],
        perturb=0.1,
        description="""
            Crossroads: 4 agents start at N, E, S and W, 2.2 m from the origin, and go to the
            opposite side, so all four straight paths meet at the origin at the same time.
            Obstacles at (+-1.5, +-1.5) make 2 m wide roads. Tests symmetric multi-agent
            conflict resolution without deadlock. Starts and goals jitter by up to 0.1 m.
        """,
    )


def cross_dense() -> Scenario:
    """8 agents, two per road, cross at a crossroads of 0.8 m wide roads."""
    lanes = (0.35, -0.35)
    north = [[x, 2.2] for x in lanes]
    east = [[2.2, y] for y in lanes]
    south = [[x, -2.2] for x in lanes]
    west = [[-2.2, y] for y in lanes]
    return _named(
        "cross_dense",
        starts=north + east + south + west,
        goals=south + west + north + east,
        obstacles=[[0.9, 0.9], [-0.9, 0.9], [-0.9, -0.9], [0.9, -0.9]],
        perturb=0.05,
        description="""
            Dense crossroads (a harder Cross): 8 agents, two side by side (0.7 m apart) on
            each of the N, E, S and W roads, go straight to the opposite side. Obstacles at
            (+-0.9, +-0.9) leave roads 0.8 m wide, room for two agents abreast, so the four
            streams must interleave in the 0.8 x 0.8 m centre. In our layout the best
            collision-free fixed CBF solves `cross` in every episode; this variant is the
            one where it does not. Starts and goals jitter by up to 0.05 m per axis.
        """,
    )


# singularity: two lanes 1.2 m apart; each lane's obstacle (radius 0.5) is centred on it,
# so the two obstacles' surfaces are 0.2 m apart, closed to an agent (0.3 m wide).
_LANE_X = 0.6


def singularity() -> Scenario:
    """Two head-on pairs, each pair's straight line through an obstacle centre."""
    a = _LANE_X
    return _named(
        "singularity",
        starts=[[-a, 2.2], [a, -2.2], [a, 2.2], [-a, -2.2]],
        goals=[[-a, -2.2], [a, 2.2], [a, -2.2], [-a, 2.2]],
        obstacles=[[-a, 0.0], [a, 0.0]],
        perturb=0.03,
        description="""
            Singularity (interacting): two lanes at x = -0.6 and x = 0.6, each with an
            obstacle centred on it, so that every agent's straight line to its goal passes
            through an obstacle centre (to within the jitter). On each lane two agents
            travel head-on (0 down and 3 up on the left, 2 down and 1 up on the right), and
            the agents on the same side start 1.2 m apart, within sensing range. The two
            obstacles' surfaces are 0.2 m apart, too close for an agent to pass between
            them, so each agent must leave its lane outwards while its neighbours' rows
            push it back. Starts and goals jitter independently by up to 0.03 m per axis,
            which breaks the mirror symmetry of `singularity_collinear`, but only a little.
        """,
    )


def singularity_collinear() -> Scenario:
    """Start, obstacle centre and goal exactly collinear for each agent (non-interacting)."""
    return _named(
        "singularity_collinear",
        starts=[[-1.2, 2.2], [1.2, -2.2]],
        goals=[[-1.2, -2.2], [1.2, 2.2]],
        obstacles=[[-1.2, 0.0], [1.2, 0.0]],
        shift=0.5,
        description="""
            Collinear singularity: each of 2 agents has an obstacle centred exactly on the
            straight line from its start to its goal, the local minimum where a fixed CBF
            brakes the agent head-on with no sideways component and it stalls in front of
            the obstacle. The agents stay more than sigma apart, so they never sense each
            other, and the seeded perturbation is only a common shift of the whole layout
            (up to 0.5 m per axis; perturb and obstacle_perturb are 0). Each agent's QP is
            then mirror-symmetric about its line and strictly convex, so its solution has
            no sideways component for *any* CBF parameters, fixed or online: no schedule
            can leave the line, and this layout cannot separate the two. Kept as the
            symmetric limit of `singularity`.
        """,
    )


def generalization() -> Scenario:
    """Paper Fig. 5: 8 obstacles in two staggered rows, randomly shifted, 750 steps."""
    # Rows are mirror images through the origin, staggered by half the 1.6 m spacing.
    row_top = [[x, 1.1] for x in (-2.8, -1.2, 0.4, 2.0)]
    row_bottom = [[-x, -y] for x, y in reversed(row_top)]
    return _named(
        "generalization",
        starts=[[-2.25, 3.5], [-0.75, 3.5], [0.75, 3.5], [2.25, 3.5]],
        goals=[[-0.75, -3.5], [-2.25, -3.5], [2.25, -3.5], [0.75, -3.5]],
        obstacles=row_top + row_bottom,
        max_steps=750,
        perturb=0.3,
        obstacle_perturb=0.3,
        description="""
            Generalisation (paper Fig. 5): 4 agents go from y = 3.5 to y = -3.5 (neighbouring
            pairs swap columns) through 8 obstacles in two staggered rows at y = +-1.1, in a
            larger area with 750 steps. Starts, goals (up to 0.3 m per axis) and obstacles
            (up to 0.3 m) are randomly shifted, so a policy sees layouts it was not tuned on.
        """,
    )


NAMED_SCENARIOS: dict[str, Callable[[], Scenario]] = {
    "poc": poc,
    "narrow_passage": narrow_passage,
    "ordering_passage": ordering_passage,
    "cross": cross,
    "singularity": singularity,
    "generalization": generalization,
    "cross_dense": cross_dense,
    "singularity_collinear": singularity_collinear,
}


# What a name may be, for error messages and --scenario's help.
SCENARIO_NAMES_HELP = (f"{', '.join(NAMED_SCENARIOS)}, {NAME_FORM}, or "
                       f"{CIRCLE_NAME_FORM}")


def scenario_list(text: str) -> list[str]:
    """The names of a comma-separated list (``--scenarios``), commas inside a layout's
    parentheses kept: ``"poc, random(agents=8,obstacles=1,seed=0)"`` is two names."""
    return [part.strip() for part in re.split(r",(?![^()]*\))", text) if part.strip()]


def get_scenario(name: str | None = None, path: str | os.PathLike | None = None) -> Scenario:
    """The named scenario `name`, or the scenario file at `path` (exactly one of them).

    A name is one of :data:`NAMED_SCENARIOS` or a random layout's
    ``random(agents=N,obstacles=M,seed=S[,goal_distance=L][,perturb=P])``
    (:func:`~jcbf.scenarios.random_layout.random_scenario_name`), which builds
    :func:`~jcbf.scenarios.random_scenario` under its canonical name, or an antipodal
    circle swap's ``circle(agents=N,radius=R,seed=S)`` (:mod:`jcbf.scenarios.circle`).
    """
    if (name is None) == (path is None):
        raise ScenarioError("give exactly one of a scenario name or a scenario file")
    if path is not None:
        return load_scenario_file(path)
    if name in NAMED_SCENARIOS:
        return NAMED_SCENARIOS[name]()
    if isinstance(name, str) and name.strip().startswith("random"):
        return random_from_name(name)
    if isinstance(name, str) and name.strip().startswith("circle"):
        return circle_from_name(name)
    raise ScenarioError(f"unknown scenario {name!r}; choose one of: {SCENARIO_NAMES_HELP}")
