"""The antipodal circle swap (issue 26): N agents evenly on a circle, each bound for the
point opposite its start, so that every path crosses the centre at once.

``circle(agents=N,radius=R,seed=S)`` names it like ``random(...)``
(:func:`jcbf.scenarios.get_scenario`). The seed turns the whole circle by an angle drawn
uniform in [0, 2 pi / N) and jitters each agent's angle by up to
:data:`ANGLE_JITTER` of the spacing, so that no two seeds give the same, perfectly
symmetric layout (a symmetric layout is a tie that nothing in a relative, permutation-
equivariant policy can break). There are no obstacles. Each episode jitters starts and
goals by up to :data:`PERTURB` m per axis (:func:`jcbf.model.env.reset`).
"""

from __future__ import annotations

import math
import re

import numpy as np

from jcbf.common.validate import check_int, check_number, check_seed
from jcbf.scenarios.types import AGENT_RADIUS, Scenario, ScenarioError, validate_scenario

NAME_FORM = "circle(agents=N,radius=R,seed=S)"
NAME_KEYS = ("agents", "radius", "seed")
ANGLE_JITTER = 0.1  # of the angular spacing 2 pi / N
PERTURB = 0.02  # m, per axis, per episode
# Free room between neighbouring starts (surface to surface), beyond the jitters.
MIN_GAP = 0.05  # m
# The cap: the diameter at a quarter of the box's diagonal speed, twice over, + 5 s.
DT, U_MAX = 0.05, 0.5


def circle_scenario(num_agents: int, radius: float, seed: int,
                    agent_radius: float = AGENT_RADIUS) -> Scenario:
    """The antipodal swap of `num_agents` agents on a circle of `radius` m (module
    docstring). Raises ScenarioError naming the field when the agents do not fit."""
    n = check_int("agents", num_agents, 2)
    r = check_number("radius", radius, 0.0, inclusive=False)
    seed = check_seed("seed", seed)
    spacing = 2.0 * math.pi / n
    # The closest two starts can be: neighbours jittered towards each other, plus the
    # per-episode jitter of both.
    chord = 2.0 * r * math.sin(spacing * (1.0 - 2.0 * ANGLE_JITTER) / 2.0)
    need = 2.0 * agent_radius + MIN_GAP + 2.0 * math.sqrt(2.0) * PERTURB
    if chord < need:
        smallest = need / (2.0 * math.sin(spacing * (1.0 - 2.0 * ANGLE_JITTER) / 2.0))
        raise ScenarioError(f"scenario circle: radius {r:g} m is too small for {n} agents "
                            f"(at least {smallest:.3f} m)")
    rng = np.random.default_rng(seed)
    angles = (rng.uniform(0.0, spacing) + spacing * np.arange(n)
              + ANGLE_JITTER * spacing * rng.uniform(-1.0, 1.0, n))
    unit = np.stack([np.cos(angles), np.sin(angles)], axis=1)
    max_steps = int(math.ceil(2.0 * (2.0 * r) / (U_MAX * DT))) + 100
    return validate_scenario(Scenario(
        name=circle_name(n, r, seed), starts=r * unit, goals=-r * unit,
        obstacles=np.zeros((0, 2)), agent_radii=np.full(n, agent_radius),
        obstacle_radii=np.zeros(0), max_steps=max_steps, perturb=PERTURB,
        description=f"antipodal circle swap: {n} agents on a {r:g} m circle, seed {seed}"))


def circle_name(num_agents: int, radius: float, seed: int) -> str:
    """The canonical name, ``circle(agents=8,radius=3,seed=0)``."""
    short = f"{float(radius):.6g}"
    return f"circle(agents={int(num_agents)},radius={short},seed={int(seed)})"


def circle_from_name(name: str) -> Scenario:
    """The circle layout named `name`; a malformed name or a bad value is one
    ScenarioError naming the key."""
    match = re.fullmatch(r"\s*circle\s*\((.*)\)\s*", name)
    if match is None:
        raise ScenarioError(f"scenario {name!r}: not a circle layout name; the form is "
                            f"{NAME_FORM}")
    raw: dict[str, str] = {}
    for item in match.group(1).split(","):
        key, eq, value = (part.strip() for part in item.partition("="))
        if not eq or key not in NAME_KEYS or key in raw or not value:
            raise ScenarioError(f"scenario {name!r}: {item.strip()!r} is not one of "
                                f"agents=, radius=, seed= (each once); the form is "
                                f"{NAME_FORM}")
        raw[key] = value
    missing = [key for key in NAME_KEYS if key not in raw]
    if missing:
        raise ScenarioError(f"scenario {name!r}: missing key {missing[0]!r}; the form is "
                            f"{NAME_FORM}")
    as_int = lambda text: int(text) if re.fullmatch(r"[+-]?\d+", text) else text
    try:
        radius = float(raw["radius"])
    except ValueError:
        radius = raw["radius"]
    try:
        return circle_scenario(as_int(raw["agents"]), radius, as_int(raw["seed"]))
    except ScenarioError:
        raise
    except Exception as err:  # InputError from the checks, naming the key
        raise ScenarioError(f"scenario {name!r}: {err}") from None


