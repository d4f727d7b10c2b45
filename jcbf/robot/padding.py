"""An Observation's variable counts padded to fixed capacities, in numpy on the host.

The jitted command (:mod:`jcbf.robot.core`) has static shapes: C neighbour slots and Co
obstacle slots, so it compiles once per (C, Co). :func:`pad_observation` fills them:

* neighbours (obstacles) more than :data:`RANGE_SLACK` beyond sigma are dropped here: the
  environment never senses them, so they neither take a slot nor count towards the
  capacity. The exact sigma rule (``||p_i - p_j|| <= sigma``; for obstacles the surface
  distance ``||p_i - o_l|| - R_l <= sigma``) is applied again in float32 inside the
  jitted function, as the environment applies it, so the slack only keeps boundary cases
  for that decision;
* when more remain than slots, the nearest are kept (centre distance for neighbours,
  surface distance for obstacles, the rankings of :mod:`jcbf.model.graph`) and the
  padding reports ``truncated``: the command then ignores the farthest ones, an
  approximation the caller is told about, not an error;
* kept items stay in the order they were given (so a batched environment's agent order
  is preserved), empty slots are masked and placed 1 km away.
"""

from __future__ import annotations

import dataclasses
import functools

import numpy as np

from jcbf.robot.core import PaddedObservation, input_layout, input_size, unpack_observation
from jcbf.robot.observation import Observation

# Items this far (m) beyond sigma are dropped on the host; nearer ones go to the jitted
# function, whose float32 sigma test decides (float32 rounding of a few metres is ~1e-6 m).
RANGE_SLACK = 1e-3
# Empty slots sit this far (m) from the robot, spaced apart, as the env's padding does.
EMPTY_SLOT_DISTANCE = 1e3


@dataclasses.dataclass(frozen=True, eq=False)
class Padding:
    """A padded observation and what the padding did.

    flat: the packed float32 input of :func:`jcbf.robot.core.input_layout` (what the
    jitted command reads); view: the same as a :class:`PaddedObservation` (numpy
    float32 / bool arrays); kept_neighbours, kept_obstacles: indices (into
    ``observation.neighbours`` / ``.obstacles``) of the items in the slots, in slot
    order; dropped_neighbours, dropped_obstacles: how many items within sensing range
    found no slot.
    """

    flat: np.ndarray
    kept_neighbours: np.ndarray
    kept_obstacles: np.ndarray
    dropped_neighbours: int
    dropped_obstacles: int
    max_neighbours: int
    max_obstacles: int

    @property
    def view(self) -> PaddedObservation:
        return unpack_observation(self.flat, self.max_neighbours, self.max_obstacles, np)

    @property
    def truncated(self) -> bool:
        """More neighbours or obstacles within sensing range than slots."""
        return self.dropped_neighbours > 0 or self.dropped_obstacles > 0


def _keep(distance: np.ndarray, sigma: float, capacity: int) -> tuple[np.ndarray, int]:
    """Indices of the (at most `capacity`) nearest items within sigma + RANGE_SLACK, in
    their original order, and how many in range were left out."""
    in_range = np.flatnonzero(distance <= sigma + RANGE_SLACK)
    if in_range.size <= capacity:
        return in_range, 0
    nearest = in_range[np.argsort(distance[in_range], kind="stable")[:capacity]]
    return np.sort(nearest), int(in_range.size - capacity)


@functools.lru_cache(maxsize=64)
def _empty_offsets(count: int, along_y: float = 0.0) -> np.ndarray:
    """[count, 2] offsets 1 km, 2 km, ... along x (plus `along_y` m along y), read-only."""
    offsets = np.zeros((count, 2))
    offsets[:, 0] = EMPTY_SLOT_DISTANCE * (1.0 + np.arange(count))
    offsets[:, 1] = along_y
    offsets.flags.writeable = False
    return offsets


@functools.lru_cache(maxsize=64)
def _slices(max_neighbours: int, max_obstacles: int) -> dict[str, tuple[slice, tuple]]:
    """name -> (slice of the packed input, shape), of :func:`input_layout`."""
    return {name: (slice(offset, offset + int(np.prod(shape, dtype=int))), shape)
            for name, offset, shape in input_layout(max_neighbours, max_obstacles)}


def pad_arrays(position: np.ndarray, velocity: np.ndarray, goal: np.ndarray,
               radius: float, neighbour_positions: np.ndarray,
               neighbour_velocities: np.ndarray, neighbour_radii: np.ndarray,
               obstacle_centres: np.ndarray, obstacle_radii: np.ndarray,
               max_neighbours: int, max_obstacles: int, sigma: float,
               out: np.ndarray | None = None) -> Padding:
    """Checked observation arrays (position, velocity, goal [2]; neighbour_* [n, 2] /
    [n]; obstacle_* [m, 2] / [m], float64) in the slots (module docstring), written into
    `out` (a float32 buffer of :func:`jcbf.robot.core.input_size`, reused call after
    call) or a new one. Vectorised: no Python loop over items."""
    k_slots, m_slots = max_neighbours, max_obstacles
    flat = np.empty(input_size(k_slots, m_slots), np.float32) if out is None else out
    view = {name: flat[where].reshape(shape)
            for name, (where, shape) in _slices(k_slots, m_slots).items()}
    p = position
    view["position"][:] = p
    view["velocity"][:] = velocity
    view["goal"][:] = goal
    view["radius"][...] = radius

    kept_n, dropped_n = _keep(np.linalg.norm(neighbour_positions - p, axis=1), sigma,
                              k_slots)
    k = kept_n.size
    # Computed in float64, rounded once to float32 on assignment.
    positions = p + _empty_offsets(k_slots)
    positions[:k] = neighbour_positions[kept_n]
    view["neighbour_positions"][:] = positions
    view["neighbour_velocities"][:] = 0.0
    view["neighbour_velocities"][:k] = neighbour_velocities[kept_n]
    view["neighbour_radii"][:] = 0.0
    view["neighbour_radii"][:k] = neighbour_radii[kept_n]
    view["neighbour_mask"][:] = 0.0
    view["neighbour_mask"][:k] = 1.0

    surface = np.linalg.norm(obstacle_centres - p, axis=1) - obstacle_radii
    kept_o, dropped_o = _keep(surface, sigma, m_slots)
    ko = kept_o.size
    centres = p + _empty_offsets(m_slots, EMPTY_SLOT_DISTANCE)
    centres[:ko] = obstacle_centres[kept_o]
    view["obstacle_centres"][:] = centres
    view["obstacle_radii"][:] = 0.0
    view["obstacle_radii"][:ko] = obstacle_radii[kept_o]
    view["obstacle_mask"][:] = 0.0
    view["obstacle_mask"][:ko] = 1.0
    return Padding(flat=flat, kept_neighbours=kept_n, kept_obstacles=kept_o,
                   dropped_neighbours=dropped_n, dropped_obstacles=dropped_o,
                   max_neighbours=k_slots, max_obstacles=m_slots)


def observation_arrays(obs: Observation) -> tuple:
    """The arrays of :func:`pad_arrays` (before the slot sizes) of a checked Observation."""
    if obs.neighbours:
        n_pos = np.stack([n.position for n in obs.neighbours])
        n_vel = np.stack([n.velocity for n in obs.neighbours])
        n_rad = np.array([n.radius for n in obs.neighbours])
    else:
        n_pos, n_vel, n_rad = np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0)
    if obs.obstacles:
        o_pos = np.stack([o.centre for o in obs.obstacles])
        o_rad = np.array([o.radius for o in obs.obstacles])
    else:
        o_pos, o_rad = np.zeros((0, 2)), np.zeros(0)
    return (obs.position, obs.velocity, obs.goal, obs.radius, n_pos, n_vel, n_rad,
            o_pos, o_rad)


def pad_observation(obs: Observation, max_neighbours: int, max_obstacles: int,
                    sigma: float, out: np.ndarray | None = None) -> Padding:
    """`obs` in max_neighbours and max_obstacles slots (see the module docstring)."""
    return pad_arrays(*observation_arrays(obs), max_neighbours, max_obstacles, sigma, out)
