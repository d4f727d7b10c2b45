"""Named scenario layouts, scenario files and their validation (DESIGN section 3).

A :class:`Scenario` is plain NumPy (host) data: the deterministic base layout plus the
sizes of its seeded random perturbation. :func:`jcbf.model.env.make_env_params` turns it into
arrays for the jitted environment; :func:`jcbf.model.env.reset` applies the perturbation.

Entry points: :data:`NAMED_SCENARIOS` (the built-in layouts), :func:`load_scenario_file`
(the JSON schema of DESIGN 3), :func:`validate_scenario`, :func:`get_scenario`,
:func:`add_scenario_arguments` / :func:`scenario_from_args` for CLIs, and
:func:`scenario_to_json` / :func:`write_scenario_file` for export.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from jcbf.common.errors import InputError


class ScenarioError(InputError):
    """A scenario name or file that cannot be used; the message names field and index."""


@dataclasses.dataclass(frozen=True, eq=False)
class Scenario:
    """One navigation layout. Units are metres.

    Attributes:
      name: identifier.
      starts: [N, 2] initial agent positions.
      goals: [N, 2] agent goals.
      obstacles: [M, 2] obstacle centres (M may be 0).
      agent_radii: [N] agent radii (> 0).
      obstacle_radii: [M] obstacle radii (> 0).
      max_steps: episode length cap.
      perturb: half-width of the uniform per-axis jitter added to each start and goal.
      obstacle_perturb: half-width of the uniform per-axis jitter of each obstacle centre.
      shift: half-width of one uniform translation applied to the whole layout.
      description: one paragraph on what the layout tests.
    """

    name: str
    starts: np.ndarray
    goals: np.ndarray
    obstacles: np.ndarray
    agent_radii: np.ndarray
    obstacle_radii: np.ndarray
    max_steps: int = 500
    perturb: float = 0.0
    obstacle_perturb: float = 0.0
    shift: float = 0.0
    description: str = ""

    @property
    def num_agents(self) -> int:
        return int(self.starts.shape[0])

    @property
    def num_obstacles(self) -> int:
        return int(self.obstacles.shape[0])


# Defaults of the file schema (DESIGN 1 and 3).
AGENT_RADIUS = 0.15  # m
OBSTACLE_RADIUS = 0.5  # m
MAX_STEPS = 500

REQUIRED_KEYS = ("name", "starts", "goals", "obstacles")
OPTIONAL_KEYS = (
    "agent_radius",
    "obstacle_radius",
    "agent_radii",
    "obstacle_radii",
    "max_steps",
    "perturb",
    "obstacle_perturb",
    "shift",
    "description",
)
_PERTURBATION_FIELDS = ("perturb", "obstacle_perturb", "shift")


# ---------------------------------------------------------------------------------------
# Validation of a Scenario (arrays already built)
# ---------------------------------------------------------------------------------------


def _is_real(value: Any) -> bool:
    # bool is an int subclass; a stray `true` for a coordinate is a typo, not 1.0.
    return isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(
        value, (bool, np.bool_)
    )


def _float_array(where: str, field: str, value: Any, shape: tuple[int | None, ...]) -> np.ndarray:
    """`value` as a read-only float64 array of `shape` (None: any size), or ScenarioError."""
    raw = np.asarray(value)
    if raw.dtype == np.bool_:
        raise ScenarioError(f"{where}: {field} must hold numbers, got booleans")
    if raw.dtype.kind not in "iuf":
        raise ScenarioError(f"{where}: {field} must hold real numbers, got dtype {raw.dtype}")
    if raw.ndim != len(shape) or any(
        want is not None and got != want for got, want in zip(raw.shape, shape, strict=True)
    ):
        want_txt = "[" + ", ".join("n" if w is None else str(w) for w in shape) + "]"
        raise ScenarioError(f"{where}: {field} must have shape {want_txt}, got {list(raw.shape)}")
    arr = np.array(raw, dtype=np.float64)
    bad = np.argwhere(~np.isfinite(arr))
    if bad.size:
        index = "".join(f"[{int(k)}]" for k in bad[0])
        raise ScenarioError(f"{where}: {field}{index} is not finite")
    arr.setflags(write=False)
    return arr


def _check_radii(where: str, field: str, radii: np.ndarray) -> None:
    bad = np.flatnonzero(radii <= 0)
    if bad.size:
        i = int(bad[0])
        raise ScenarioError(f"{where}: {field}[{i}] must be > 0, got {radii[i]:g}")


def _first_overlap_within(points: np.ndarray, radii: np.ndarray) -> tuple[int, int, float] | None:
    """First pair (i, j), j < i, with distance < r_i + r_j, in row-major order."""
    if points.shape[0] < 2:
        return None
    dist = np.linalg.norm(points[:, None, :] - points[None, :, :], axis=-1)
    bad = np.tril(dist < radii[:, None] + radii[None, :], k=-1)
    hits = np.argwhere(bad)
    if not hits.size:
        return None
    i, j = (int(k) for k in hits[0])
    return i, j, float(dist[i, j])


def _first_overlap_between(
    points: np.ndarray, radii: np.ndarray, others: np.ndarray, other_radii: np.ndarray
) -> tuple[int, int, float] | None:
    if points.shape[0] == 0 or others.shape[0] == 0:
        return None
    dist = np.linalg.norm(points[:, None, :] - others[None, :, :], axis=-1)
    hits = np.argwhere(dist < radii[:, None] + other_radii[None, :])
    if not hits.size:
        return None
    i, j = (int(k) for k in hits[0])
    return i, j, float(dist[i, j])


def _overlap_message(where: str, a: str, i: int, b: str, j: int, d: float, need: float) -> str:
    return f"{where}: {a}[{i}] overlaps {b}[{j}] (distance {d:.3f} m < {need:.3f} m)"


def _validate(s: Scenario, where: str) -> Scenario:
    if not isinstance(s.name, str) or not s.name.strip():
        raise ScenarioError(f"{where}: name must be a non-empty string, got {s.name!r}")
    if not isinstance(s.description, str):
        raise ScenarioError(f"{where}: description must be a string")

    starts = _float_array(where, "starts", s.starts, (None, 2))
    n = starts.shape[0]
    if n == 0:
        raise ScenarioError(f"{where}: starts is empty; a scenario needs at least one agent")
    goals = _float_array(where, "goals", s.goals, (None, 2))
    if goals.shape[0] != n:
        raise ScenarioError(f"{where}: goals has {goals.shape[0]} entries but starts has {n}")
    obstacles = _float_array(where, "obstacles", s.obstacles, (None, 2))
    m = obstacles.shape[0]
    agent_radii = _float_array(where, "agent_radii", s.agent_radii, (None,))
    if agent_radii.shape[0] != n:
        raise ScenarioError(
            f"{where}: agent_radii has {agent_radii.shape[0]} entries but starts has {n}"
        )
    obstacle_radii = _float_array(where, "obstacle_radii", s.obstacle_radii, (None,))
    if obstacle_radii.shape[0] != m:
        raise ScenarioError(
            f"{where}: obstacle_radii has {obstacle_radii.shape[0]} entries but obstacles has {m}"
        )
    _check_radii(where, "agent_radii", agent_radii)
    _check_radii(where, "obstacle_radii", obstacle_radii)

    max_steps = s.max_steps
    if not (isinstance(max_steps, (int, np.integer)) and not isinstance(max_steps, bool)):
        raise ScenarioError(f"{where}: max_steps must be an integer, got {max_steps!r}")
    if max_steps < 1:
        raise ScenarioError(f"{where}: max_steps must be >= 1, got {int(max_steps)}")
    sizes = {}
    for field in _PERTURBATION_FIELDS:
        value = getattr(s, field)
        if not _is_real(value):
            raise ScenarioError(f"{where}: {field} must be a number, got {value!r}")
        if not math.isfinite(value):
            raise ScenarioError(f"{where}: {field} is not finite")
        if value < 0:
            raise ScenarioError(f"{where}: {field} must be >= 0, got {float(value):g}")
        sizes[field] = float(value)

    # Obstacle-obstacle overlap is deliberately allowed: walls are chains of disks.
    for field, points in (("starts", starts), ("goals", goals)):
        hit = _first_overlap_within(points, agent_radii)
        if hit is not None:
            i, j, d = hit
            need = agent_radii[i] + agent_radii[j]
            raise ScenarioError(_overlap_message(where, field, i, field, j, d, need))
        hit = _first_overlap_between(points, agent_radii, obstacles, obstacle_radii)
        if hit is not None:
            i, j, d = hit
            need = agent_radii[i] + obstacle_radii[j]
            raise ScenarioError(_overlap_message(where, field, i, "obstacles", j, d, need))

    return dataclasses.replace(
        s,
        starts=starts,
        goals=goals,
        obstacles=obstacles,
        agent_radii=agent_radii,
        obstacle_radii=obstacle_radii,
        max_steps=int(max_steps),
        **sizes,
    )


def validate_scenario(s: Scenario) -> Scenario:
    """Check `s` and return it with read-only float64 arrays.

    Refuses (ScenarioError, one line naming field and index) wrong shapes, non-finite
    values, count mismatches, zero agents, radii <= 0, negative perturbation sizes, a
    non-positive or non-integer max_steps, and starts or goals that overlap each other or an
    obstacle (distance < sum of radii). Obstacles may overlap each other.
    """
    return _validate(s, f"scenario {s.name!r}")


# ---------------------------------------------------------------------------------------
# Scenario files (JSON, DESIGN 3)
# ---------------------------------------------------------------------------------------


def _json_type(value: Any) -> str:
    if isinstance(value, bool):
        return "a boolean"
    if value is None:
        return "null"
    if isinstance(value, (int, float)):
        return "a number"
    if isinstance(value, str):
        return "a string"
    if isinstance(value, list):
        return "an array"
    if isinstance(value, dict):
        return "an object"
    return type(value).__name__


def _number(where: str, field: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ScenarioError(f"{where}: {field} must be a number, got {_json_type(value)}")
    try:
        out = float(value)
    except OverflowError:  # an integer literal too large for a float
        out = math.inf
    if not math.isfinite(out):
        raise ScenarioError(f"{where}: {field} is not finite")
    return out


def _points(where: str, field: str, value: Any) -> np.ndarray:
    """A JSON list of [x, y] pairs as a [n, 2] float64 array."""
    if not isinstance(value, list):
        raise ScenarioError(
            f"{where}: {field} must be an array of [x, y] points, got {_json_type(value)}"
        )
    out = np.zeros((len(value), 2))
    for i, point in enumerate(value):
        if not isinstance(point, list) or len(point) != 2:
            got = f"{len(point)} entries" if isinstance(point, list) else _json_type(point)
            raise ScenarioError(f"{where}: {field}[{i}] must be [x, y] (2 numbers), got {got}")
        for k, coord in enumerate(point):
            out[i, k] = _number(where, f"{field}[{i}][{k}]", coord)
    return out


def _numbers(where: str, field: str, value: Any) -> np.ndarray:
    if not isinstance(value, list):
        raise ScenarioError(
            f"{where}: {field} must be an array of numbers, got {_json_type(value)}"
        )
    return np.array([_number(where, f"{field}[{i}]", v) for i, v in enumerate(value)], dtype=float)


def _radii(
    where: str, data: dict, scalar_key: str, list_key: str, count: int, default: float
) -> np.ndarray:
    if list_key in data:
        return _numbers(where, list_key, data[list_key])
    radius = _number(where, scalar_key, data.get(scalar_key, default))
    if radius <= 0:
        raise ScenarioError(f"{where}: {scalar_key} must be > 0, got {radius:g}")
    return np.full(count, radius)


def scenario_from_json(data: Any, where: str = "scenario") -> Scenario:
    """Build and validate a Scenario from parsed JSON `data` (the DESIGN 3 schema).

    `where` prefixes every error message (e.g. ``scenario file path.json``).
    """
    if not isinstance(data, dict):
        raise ScenarioError(f"{where}: top level must be a JSON object, got {_json_type(data)}")
    unknown = sorted(set(data) - set(REQUIRED_KEYS) - set(OPTIONAL_KEYS))
    if unknown:
        raise ScenarioError(
            f"{where}: unknown keys {', '.join(map(repr, unknown))} "
            f"(allowed: {', '.join(REQUIRED_KEYS + OPTIONAL_KEYS)})"
        )
    missing = [k for k in REQUIRED_KEYS if k not in data]
    if missing:
        raise ScenarioError(f"{where}: missing required keys {', '.join(map(repr, missing))}")

    name = data["name"]
    if not isinstance(name, str) or not name.strip():
        raise ScenarioError(f"{where}: name must be a non-empty string, got {_json_type(name)}")
    description = data.get("description", "")
    if not isinstance(description, str):
        raise ScenarioError(f"{where}: description must be a string, got {_json_type(description)}")
    starts = _points(where, "starts", data["starts"])
    goals = _points(where, "goals", data["goals"])
    obstacles = _points(where, "obstacles", data["obstacles"])
    agent_radii = _radii(where, data, "agent_radius", "agent_radii", len(starts), AGENT_RADIUS)
    obstacle_radii = _radii(
        where, data, "obstacle_radius", "obstacle_radii", len(obstacles), OBSTACLE_RADIUS
    )
    max_steps = data.get("max_steps", MAX_STEPS)
    if isinstance(max_steps, bool) or not isinstance(max_steps, int):
        raise ScenarioError(
            f"{where}: max_steps must be an integer >= 1, got {_json_type(max_steps)}"
            + (f" {max_steps!r}" if isinstance(max_steps, float) else "")
        )
    sizes = {k: _number(where, k, data.get(k, 0.0)) for k in _PERTURBATION_FIELDS}

    scenario = Scenario(
        name=name,
        starts=starts,
        goals=goals,
        obstacles=obstacles,
        agent_radii=agent_radii,
        obstacle_radii=obstacle_radii,
        max_steps=max_steps,
        description=description,
        **sizes,
    )
    return _validate(scenario, where)


def load_scenario_file(path: str | os.PathLike) -> Scenario:
    """Read and validate a scenario JSON file (DESIGN 3 schema); arrays are float64.

    Every problem (unreadable file, malformed JSON with its line and column, schema or
    geometry errors) is a one-line ScenarioError that starts with the path.
    """
    where = f"scenario file {os.fspath(path)}"
    try:
        text = Path(path).read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ScenarioError(f"{where}: no such file") from None
    except IsADirectoryError:
        raise ScenarioError(f"{where}: is a directory, not a file") from None
    except UnicodeDecodeError as err:
        raise ScenarioError(f"{where}: not UTF-8 text (byte {err.start})") from None
    except OSError as err:
        raise ScenarioError(f"{where}: cannot read ({err.strerror or err})") from None
    try:
        data = json.loads(text)
    except json.JSONDecodeError as err:
        raise ScenarioError(
            f"{where}: malformed JSON at line {err.lineno}, column {err.colno}: {err.msg}"
        ) from None
    except RecursionError:
        raise ScenarioError(f"{where}: malformed JSON (nested too deeply)") from None
    return scenario_from_json(data, where)


def scenario_to_json(s: Scenario) -> dict[str, Any]:
    """`s` as plain JSON data in the file schema, with per-item radii."""
    return {
        "name": s.name,
        "description": s.description,
        "starts": np.asarray(s.starts, dtype=float).tolist(),
        "goals": np.asarray(s.goals, dtype=float).tolist(),
        "obstacles": np.asarray(s.obstacles, dtype=float).reshape(-1, 2).tolist(),
        "agent_radii": np.asarray(s.agent_radii, dtype=float).tolist(),
        "obstacle_radii": np.asarray(s.obstacle_radii, dtype=float).tolist(),
        "max_steps": int(s.max_steps),
        "perturb": float(s.perturb),
        "obstacle_perturb": float(s.obstacle_perturb),
        "shift": float(s.shift),
    }


def write_scenario_file(s: Scenario, path: str | os.PathLike) -> None:
    """Write `s` as a scenario file that :func:`load_scenario_file` reads back."""
    Path(path).write_text(json.dumps(scenario_to_json(s), indent=2) + "\n", encoding="utf-8")


# ---------------------------------------------------------------------------------------
# Named scenarios
# ---------------------------------------------------------------------------------------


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
) -> Scenario:
    starts_arr = np.array(starts, dtype=float)
    obstacles_arr = np.array(obstacles, dtype=float).reshape(-1, 2)
    scenario = Scenario(
        name=name,
        starts=starts_arr,
        goals=np.array(goals, dtype=float),
        obstacles=obstacles_arr,
        agent_radii=np.full(len(starts_arr), AGENT_RADIUS),
        obstacle_radii=np.full(len(obstacles_arr), OBSTACLE_RADIUS),
        max_steps=max_steps,
        perturb=perturb,
        obstacle_perturb=obstacle_perturb,
        shift=shift,
        description=" ".join(description.split()),
    )
    return _validate(scenario, f"named scenario {name!r}")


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


def singularity() -> Scenario:
    """Start, obstacle centre and goal exactly collinear for each agent."""
    return _named(
        "singularity",
        starts=[[-1.2, 2.2], [1.2, -2.2]],
        goals=[[-1.2, -2.2], [1.2, 2.2]],
        obstacles=[[-1.2, 0.0], [1.2, 0.0]],
        shift=0.5,
        description="""
            Singularity: each of 2 agents has an obstacle centred exactly on the straight
            line from its start to its goal, the local minimum where a fixed CBF brakes the
            agent head-on with no sideways component and it stalls in front of the obstacle.
            Independent jitter would break the collinearity, so the seeded perturbation is
            only a common shift of the whole layout (up to 0.5 m per axis); perturb and
            obstacle_perturb are 0.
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
    "cross": cross,
    "singularity": singularity,
    "generalization": generalization,
}


# ---------------------------------------------------------------------------------------
# Lookup and CLI
# ---------------------------------------------------------------------------------------


def get_scenario(name: str | None = None, path: str | os.PathLike | None = None) -> Scenario:
    """The named scenario `name`, or the scenario file at `path` (exactly one of them)."""
    if (name is None) == (path is None):
        raise ScenarioError("give exactly one of a scenario name or a scenario file")
    if path is not None:
        return load_scenario_file(path)
    if name not in NAMED_SCENARIOS:
        raise ScenarioError(
            f"unknown scenario {name!r}; choose one of: {', '.join(NAMED_SCENARIOS)}"
        )
    return NAMED_SCENARIOS[name]()


def add_scenario_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the required, mutually exclusive ``--scenario NAME`` / ``--scenario-file PATH``."""
    group = parser.add_mutually_exclusive_group(required=True)
    # No argparse `choices`: get_scenario reports unknown names as a one-line input error.
    group.add_argument(
        "--scenario",
        metavar="NAME",
        help=f"named scenario: {', '.join(NAMED_SCENARIOS)}",
    )
    group.add_argument(
        "--scenario-file",
        metavar="PATH",
        help="scenario JSON file (schema in DESIGN.md section 3)",
    )


def scenario_from_args(args: argparse.Namespace) -> Scenario:
    """The scenario selected by the arguments of :func:`add_scenario_arguments`."""
    return get_scenario(name=args.scenario, path=args.scenario_file)
