"""The Scenario type: a navigation layout as plain NumPy (host) data, and its checks.

A :class:`Scenario` is the deterministic base layout plus the sizes of its seeded random
perturbation. :func:`jcbf.model.env.make_env_params` turns it into arrays for the jitted
environment; :func:`jcbf.model.env.reset` applies the perturbation. :func:`validate_scenario`
refuses non-finite or mis-shaped arrays, non-positive radii and overlapping starts, with
a message that names the field and the offending index.
"""

from __future__ import annotations

import dataclasses
import math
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
PERTURBATION_FIELDS = ("perturb", "obstacle_perturb", "shift")


def is_real(value: Any) -> bool:
    # bool is an int subclass; a stray `true` for a coordinate is a typo, not 1.0.
    return isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(
        value, (bool, np.bool_)
    )


def float_array(where: str, field: str, value: Any, shape: tuple[int | None, ...]) -> np.ndarray:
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


def check_scenario(s: Scenario, where: str) -> Scenario:
    if not isinstance(s.name, str) or not s.name.strip():
        raise ScenarioError(f"{where}: name must be a non-empty string, got {s.name!r}")
    if not isinstance(s.description, str):
        raise ScenarioError(f"{where}: description must be a string")

    starts = float_array(where, "starts", s.starts, (None, 2))
    n = starts.shape[0]
    if n == 0:
        raise ScenarioError(f"{where}: starts is empty; a scenario needs at least one agent")
    goals = float_array(where, "goals", s.goals, (None, 2))
    if goals.shape[0] != n:
        raise ScenarioError(f"{where}: goals has {goals.shape[0]} entries but starts has {n}")
    obstacles = float_array(where, "obstacles", s.obstacles, (None, 2))
    m = obstacles.shape[0]
    agent_radii = float_array(where, "agent_radii", s.agent_radii, (None,))
    if agent_radii.shape[0] != n:
        raise ScenarioError(
            f"{where}: agent_radii has {agent_radii.shape[0]} entries but starts has {n}"
        )
    obstacle_radii = float_array(where, "obstacle_radii", s.obstacle_radii, (None,))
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
    for field in PERTURBATION_FIELDS:
        value = getattr(s, field)
        if not is_real(value):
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
    return check_scenario(s, f"scenario {s.name!r}")
