"""What one robot senses, as plain data, checked on arrival.

An :class:`Observation` is the robot's own state (position, velocity, goal, radius) and
whatever it senses within sigma: any number of neighbouring robots (position, velocity,
radius) and of obstacles (centre, radius). Units are the project's: metres and m/s.

It is built either directly or from a dict as parsed from JSON
(:meth:`Observation.from_dict`, :meth:`Observation.from_json`; :meth:`Observation.to_dict`
is the inverse)::

    {"position": [x, y], "velocity": [vx, vy], "goal": [gx, gy], "radius": 0.15,
     "neighbours": [{"position": [x, y], "velocity": [vx, vy], "radius": 0.15}, ...],
     "obstacles": [{"centre": [x, y], "radius": 0.5}, ...]}

``neighbours`` and ``obstacles`` may be omitted (nothing sensed). Construction refuses a
bad observation with :class:`~jcbf.common.errors.InputError` naming the field
(``neighbours[2].position``): a missing or unknown key, a vector that is not 2 finite
numbers, a radius that is not finite or is negative (or zero, for the robot's own), a
neighbour reported at the robot's own position (closer than :data:`SAME_POSITION` m),
or a value that does not fit in float32 (the controller computes in float32).
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from jcbf.common.errors import InputError

# A neighbour closer than this to the robot's own position is refused (m): it is the
# robot itself, or a sensing error; its CBF row would have a zero normal.
SAME_POSITION = 1e-9

_FLOAT32_MAX = float(np.finfo(np.float32).max)


def _vector(field: str, value: Any) -> np.ndarray:
    """[2] float64, finite and within float32's range."""
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError.for_field(field, f"must be 2 finite numbers, got {value!r}") from None
    if arr.shape != (2,) or isinstance(value, str | bytes):
        raise InputError.for_field(field, f"must be 2 finite numbers [x, y], got {value!r}")
    if not np.all(np.isfinite(arr)) or np.any(np.abs(arr) > _FLOAT32_MAX):
        raise InputError.for_field(field, f"must be 2 finite numbers, got {arr.tolist()}")
    return arr


def _radius(field: str, value: Any, *, positive: bool) -> float:
    """A finite radius >= 0 (> 0 when `positive`), within float32's range."""
    bound = "> 0" if positive else ">= 0"
    if isinstance(value, bool) or not isinstance(value, int | float | np.integer | np.floating):
        raise InputError.for_field(field, f"must be a finite number {bound}, got {value!r}")
    number = float(value)
    ok = math.isfinite(number) and number <= _FLOAT32_MAX and (
        number > 0 if positive else number >= 0)
    if not ok:
        raise InputError.for_field(field, f"must be a finite number {bound}, got {value!r}")
    return number


@dataclasses.dataclass(frozen=True, eq=False)
class Neighbour:
    """A sensed robot: position [2] (m), velocity [2] (m/s, its last applied control,
    as the env's neighbour model assumes), radius (m, >= 0)."""

    position: Any
    velocity: Any
    radius: float

    def to_dict(self) -> dict[str, Any]:
        return {"position": np.asarray(self.position, float).tolist(),
                "velocity": np.asarray(self.velocity, float).tolist(),
                "radius": float(self.radius)}


@dataclasses.dataclass(frozen=True, eq=False)
class Obstacle:
    """A sensed static disk: centre [2] (m), radius (m, >= 0)."""

    centre: Any
    radius: float

    def to_dict(self) -> dict[str, Any]:
        return {"centre": np.asarray(self.centre, float).tolist(), "radius": float(self.radius)}


_TOP_KEYS = ("position", "velocity", "goal", "radius", "neighbours", "obstacles")
_REQUIRED_TOP = ("position", "velocity", "goal", "radius")
_NEIGHBOUR_KEYS = ("position", "velocity", "radius")
_OBSTACLE_KEYS = ("centre", "radius")


def _check_keys(field: str, what: str, data: Any, keys: Sequence[str],
                required: Sequence[str]) -> None:
    """`data` is a mapping with only `keys` and every key of `required`."""
    if not isinstance(data, Mapping):
        raise InputError.for_field(field or "observation",
                                   f"must be an object with keys {list(keys)}, got "
                                   f"{type(data).__name__}")
    for key in data:
        if key not in keys:
            name = f"{field}.{key}" if field else str(key)
            raise InputError.for_field(name, f"is not a key of {what} (expected one of "
                                       f"{list(keys)})")
    for key in required:
        if key not in data:
            name = f"{field}.{key}" if field else key
            raise InputError.for_field(name, "is missing")


def _items(field: str, value: Any) -> list:
    if isinstance(value, str | bytes | Mapping) or not isinstance(value, Sequence):
        raise InputError.for_field(field, f"must be a list, got {type(value).__name__}")
    return list(value)


def _as_item(field: str, what: str, item: Any, cls: type, keys) -> Any:
    """`item` as a `cls` (a neighbour or obstacle): itself, or built from a mapping with
    exactly `keys`; InputError naming `field` otherwise."""
    if isinstance(item, Mapping):
        _check_keys(field, what, item, keys, keys)
        return cls(**item)
    if not isinstance(item, cls):
        article = "an" if cls.__name__[0] in "AEIOU" else "a"
        raise InputError.for_field(field, f"must be {article} {cls.__name__} or an object "
                                   f"with keys {list(keys)}, got {type(item).__name__}")
    return item


@dataclasses.dataclass(frozen=True, eq=False)
class Observation:
    """One robot's observation; checked and canonicalised on construction.

    position, velocity, goal: [2] (become float64 arrays); radius: > 0 (m); neighbours:
    :class:`Neighbour` (or dicts with their keys); obstacles: :class:`Obstacle` (or
    dicts). Raises InputError naming the field at fault (see the module docstring).
    """

    position: Any
    velocity: Any
    goal: Any
    radius: float
    neighbours: Sequence[Neighbour] = ()
    obstacles: Sequence[Obstacle] = ()

    def __post_init__(self):
        put = lambda name, value: object.__setattr__(self, name, value)
        position = _vector("position", self.position)
        put("position", position)
        put("velocity", _vector("velocity", self.velocity))
        put("goal", _vector("goal", self.goal))
        put("radius", _radius("radius", self.radius, positive=True))

        neighbours = []
        for k, item in enumerate(_items("neighbours", self.neighbours)):
            field = f"neighbours[{k}]"
            item = _as_item(field, "a neighbour", item, Neighbour, _NEIGHBOUR_KEYS)
            p = _vector(f"{field}.position", item.position)
            if float(np.hypot(*(p - position))) < SAME_POSITION:
                raise InputError.for_field(f"{field}.position",
                                           f"{p.tolist()} is the robot's own position")
            neighbours.append(Neighbour(
                position=p, velocity=_vector(f"{field}.velocity", item.velocity),
                radius=_radius(f"{field}.radius", item.radius, positive=False)))
        put("neighbours", tuple(neighbours))

        obstacles = []
        for k, item in enumerate(_items("obstacles", self.obstacles)):
            field = f"obstacles[{k}]"
            item = _as_item(field, "an obstacle", item, Obstacle, _OBSTACLE_KEYS)
            obstacles.append(Obstacle(
                centre=_vector(f"{field}.centre", item.centre),
                radius=_radius(f"{field}.radius", item.radius, positive=False)))
        put("obstacles", tuple(obstacles))

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> Observation:
        """From plain data (the schema of the module docstring), e.g. parsed JSON."""
        _check_keys("", "an observation", data, _TOP_KEYS, _REQUIRED_TOP)
        return cls(**data)

    @classmethod
    def from_json(cls, text: str | bytes) -> Observation:
        """From a JSON document in the schema of the module docstring."""
        try:
            data = json.loads(text)
        except (ValueError, TypeError) as err:
            raise InputError.for_field("observation", f"is not valid JSON ({err})") from None
        return cls.from_dict(data)

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-ready data, the inverse of :meth:`from_dict`."""
        return {"position": self.position.tolist(), "velocity": self.velocity.tolist(),
                "goal": self.goal.tolist(), "radius": self.radius,
                "neighbours": [n.to_dict() for n in self.neighbours],
                "obstacles": [o.to_dict() for o in self.obstacles]}


_NUMBER_TYPES = (int, float)
_ITEM_KEYS = {"neighbours": frozenset(_NEIGHBOUR_KEYS), "obstacles": frozenset(_OBSTACLE_KEYS)}


def _finite_float32(values: np.ndarray) -> bool:
    return bool(np.isfinite(values).all() and (np.abs(values) <= _FLOAT32_MAX).all())


def fast_arrays(data: Any) -> tuple | None:
    """The arrays of a plain observation dict (as parsed from JSON), checked with a few
    vectorised tests instead of per-field Python: (position, velocity, goal [2],
    radius, neighbour positions, velocities [n, 2], radii [n], obstacle centres [m, 2],
    radii [m]), float64.

    None when the dict is not plainly valid; the caller then builds an
    :class:`Observation`, whose per-field checks raise the error naming the field (or
    accept an unusual but valid form, e.g. numpy arrays or tuples). So this accepts only
    what Observation accepts, with the same values; ``tests/test_robot.py`` checks both
    directions on random and broken observations.
    """
    if type(data) is not dict or not data.keys() <= set(_TOP_KEYS) \
            or not all(key in data for key in _REQUIRED_TOP):
        return None
    radius = data["radius"]
    if type(radius) not in _NUMBER_TYPES:
        return None
    items = {}
    for kind in ("neighbours", "obstacles"):
        listed = data.get(kind, [])
        if type(listed) is not list:
            return None
        keys = _ITEM_KEYS[kind]
        if not all(type(item) is dict and item.keys() == keys for item in listed):
            return None
        items[kind] = listed
    neighbours, obstacles = items["neighbours"], items["obstacles"]
    n_rad = [item["radius"] for item in neighbours]
    o_rad = [item["radius"] for item in obstacles]
    if not all(type(r) in _NUMBER_TYPES for r in n_rad) \
            or not all(type(r) in _NUMBER_TYPES for r in o_rad):
        return None
    try:
        own = np.array([data["position"], data["velocity"], data["goal"]], np.float64)
        n_vec = np.array([[item["position"], item["velocity"]] for item in neighbours],
                         np.float64).reshape(len(neighbours), 2, 2)
        o_pos = np.array([item["centre"] for item in obstacles],
                         np.float64).reshape(len(obstacles), 2)
    except (TypeError, ValueError):
        return None
    if own.shape != (3, 2):
        return None
    radii = np.array([radius, *n_rad, *o_rad], np.float64)
    if not (_finite_float32(own) and _finite_float32(n_vec) and _finite_float32(o_pos)
            and _finite_float32(radii) and radii[0] > 0 and (radii[1:] >= 0).all()):
        return None
    n_pos = n_vec[:, 0]
    if len(neighbours) and np.hypot(*(n_pos - own[0]).T).min() < SAME_POSITION:
        return None
    return (own[0], own[1], own[2], float(radius), n_pos, n_vec[:, 1],
            radii[1:1 + len(neighbours)], o_pos, radii[1 + len(neighbours):])
