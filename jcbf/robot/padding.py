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

import numpy as np

from jcbf.robot.core import PaddedObservation
from jcbf.robot.observation import Observation

# Items this far (m) beyond sigma are dropped on the host; nearer ones go to the jitted
# function, whose float32 sigma test decides (float32 rounding of a few metres is ~1e-6 m).
RANGE_SLACK = 1e-3
# Empty slots sit this far (m) from the robot, spaced apart, as the env's padding does.
EMPTY_SLOT_DISTANCE = 1e3


@dataclasses.dataclass(frozen=True, eq=False)
class Padding:
    """A padded observation and what the padding did.

    view: the :class:`PaddedObservation` (numpy float32 / bool arrays); kept_neighbours,
    kept_obstacles: indices (into ``observation.neighbours`` / ``.obstacles``) of the
    items in the slots, in slot order; dropped_neighbours, dropped_obstacles: how many
    items within sensing range found no slot.
    """

    view: PaddedObservation
    kept_neighbours: np.ndarray
    kept_obstacles: np.ndarray
    dropped_neighbours: int
    dropped_obstacles: int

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


def _empty_slots(position: np.ndarray, count: int) -> np.ndarray:
    """[count, 2] positions 1 km, 2 km, ... from the robot along x."""
    offsets = EMPTY_SLOT_DISTANCE * (1.0 + np.arange(count))
    return position[None, :] + offsets[:, None] * np.array([1.0, 0.0])


def pad_observation(obs: Observation, max_neighbours: int, max_obstacles: int,
                    sigma: float) -> Padding:
    """`obs` in max_neighbours and max_obstacles slots (see the module docstring)."""
    p = obs.position
    f32 = lambda x: np.asarray(x, np.float32)

    if obs.neighbours:
        n_pos = np.stack([n.position for n in obs.neighbours])
        n_vel = np.stack([n.velocity for n in obs.neighbours])
        n_rad = np.array([n.radius for n in obs.neighbours])
    else:
        n_pos, n_vel, n_rad = np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0)
    kept_n, dropped_n = _keep(np.linalg.norm(n_pos - p, axis=1), sigma, max_neighbours)
    k = kept_n.size
    positions = _empty_slots(p, max_neighbours)
    positions[:k] = n_pos[kept_n]
    velocities = np.zeros((max_neighbours, 2))
    velocities[:k] = n_vel[kept_n]
    radii = np.zeros(max_neighbours)
    radii[:k] = n_rad[kept_n]

    if obs.obstacles:
        o_pos = np.stack([o.centre for o in obs.obstacles])
        o_rad = np.array([o.radius for o in obs.obstacles])
    else:
        o_pos, o_rad = np.zeros((0, 2)), np.zeros(0)
    surface = np.linalg.norm(o_pos - p, axis=1) - o_rad
    kept_o, dropped_o = _keep(surface, sigma, max_obstacles)
    ko = kept_o.size
    centres = _empty_slots(p, max_obstacles) + np.array([0.0, EMPTY_SLOT_DISTANCE])
    centres[:ko] = o_pos[kept_o]
    o_radii = np.zeros(max_obstacles)
    o_radii[:ko] = o_rad[kept_o]

    view = PaddedObservation(
        position=f32(p), velocity=f32(obs.velocity), goal=f32(obs.goal),
        radius=f32(obs.radius), neighbour_positions=f32(positions),
        neighbour_velocities=f32(velocities), neighbour_radii=f32(radii),
        neighbour_mask=np.arange(max_neighbours) < k, obstacle_centres=f32(centres),
        obstacle_radii=f32(o_radii), obstacle_mask=np.arange(max_obstacles) < ko)
    return Padding(view=view, kept_neighbours=kept_n, kept_obstacles=kept_o,
                   dropped_neighbours=dropped_n, dropped_obstacles=dropped_o)
