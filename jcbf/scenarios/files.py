"""Scenario files: the JSON schema of DESIGN 3, read strictly and written back."""

from __future__ import annotations

import json
import math
import os
from pathlib import Path
from typing import Any

import numpy as np

from jcbf.common.files import write_json
from jcbf.scenarios.types import (
    AGENT_RADIUS,
    MAX_STEPS,
    OBSTACLE_RADIUS,
    OPTIONAL_KEYS,
    PERTURBATION_FIELDS,
    REQUIRED_KEYS,
    Scenario,
    ScenarioError,
    check_scenario,
)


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
    sizes = {k: _number(where, k, data.get(k, 0.0)) for k in PERTURBATION_FIELDS}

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
    return check_scenario(scenario, where)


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
    """Write `s` as a scenario file that :func:`load_scenario_file` reads back (atomically;
    keys in the schema's order)."""
    write_json(path, scenario_to_json(s), "scenario file", sort_keys=False)
