"""ORCA on jcbf's layouts: the classic reciprocal collision-avoidance baseline (van den
Berg, Guy, Lin and Manocha, "Reciprocal n-body collision avoidance", ISRR 2009), through
RVO2's Python bindings ``pyrvo`` (optional: ``pip install -e '.[baselines]'``).

An episode of seed s starts from the layout jcbf's own episode of seed s starts from
(:func:`jcbf.model.env.reset` on the same reset key as :func:`jcbf.rollout.scan.rollout`)
and is scored by jcbf's metrics and failure causes against the *true* disks:

* each obstacle disk is an RVO2 polygon circumscribed about it (``polygon_sides``
  sides), so ORCA avoids a superset of every disk;
* agents have their true radii and a maximum speed of u_max (the disk inscribed in jcbf's
  per-axis box, so every ORCA velocity is a velocity jcbf's agents could apply);
* the preferred velocity points at the goal at u_max (slowing to land on it), plus a
  uniformly random perturbation of up to ``noise`` m/s, as RVO2's own examples add
  against symmetric deadlock;
* an agent within goal_tol of its goal has reached it and stands still from then on (max
  speed 0), as jcbf's agents do (DESIGN 1).

Trajectories are :class:`jcbf.rollout.scan.Trajectory` objects (CBF parameters NaN) and
their records carry ``controller = "orca"`` (DESIGN 4), so metrics, failure causes, plots
and the HTML viewer apply unchanged.
"""

from __future__ import annotations

import dataclasses
import importlib
import math
from collections.abc import Mapping, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from jcbf.common.errors import InputError
from jcbf.common.validate import check_int, check_number
from jcbf.config import PerceptionConfig
from jcbf.model import env, qp
from jcbf.rollout.scan import Trajectory, trajectory_metrics

CONTROLLER = "orca"
INSTALL_HINT = "ORCA needs the optional extra pyrvo: pip install -e '.[baselines]'"


@dataclasses.dataclass(frozen=True)
class ORCAConfig:
    """ORCA's own parameters (RVO2's names in parentheses).

    time_horizon (timeHorizon), obstacle_time_horizon (timeHorizonObst): s over which
    velocities are guaranteed collision-free against agents and obstacles;
    neighbour_dist (neighborDist, m) and max_neighbours (maxNeighbors): who is
    considered; noise: m/s of random perturbation of the preferred velocity;
    polygon_sides: sides of each obstacle's circumscribed polygon.
    """

    time_horizon: float = 0.5
    obstacle_time_horizon: float = 0.5
    neighbour_dist: float = 2.0
    max_neighbours: int = 10
    noise: float = 1e-2
    polygon_sides: int = 16

    def __post_init__(self):
        for name in ("time_horizon", "obstacle_time_horizon", "neighbour_dist"):
            check_number(name, getattr(self, name), 0.0, inclusive=False)
        check_number("noise", self.noise, 0.0)
        check_int("max_neighbours", self.max_neighbours, 1)
        check_int("polygon_sides", self.polygon_sides, 3)


def available() -> bool:
    """Whether pyrvo is installed."""
    return importlib.util.find_spec("pyrvo") is not None


def _pyrvo():
    try:
        return importlib.import_module("pyrvo")
    except ImportError:
        raise InputError(INSTALL_HINT) from None


def circumscribed_polygon(centre, radius: float, sides: int) -> list[tuple[float, float]]:
    """Vertices, counterclockwise (RVO2's convention for an obstacle), of the regular
    polygon whose inscribed circle is the disk (centre, radius)."""
    outer = radius / math.cos(math.pi / sides)
    return [(float(centre[0] + outer * math.cos(2 * math.pi * (k + 0.5) / sides)),
             float(centre[1] + outer * math.sin(2 * math.pi * (k + 0.5) / sides)))
            for k in range(sides)]


def initial_state(params: env.EnvParams, seed: int) -> env.EnvState:
    """The layout of jcbf's episode `seed` (rollout's reset key, split from PRNGKey(seed))."""
    key_reset, _ = jax.random.split(jax.random.PRNGKey(int(seed)))
    return jax.device_get(env.reset(key_reset, params))


def _is_perfect(perception: PerceptionConfig | None) -> bool:
    return perception is None or perception == PerceptionConfig()


class _SensedORCA:
    """Each agent's ORCA velocity from its own sensed view (:func:`orca_episode` under a
    perception level): for agent i a private RVO2 simulator holds every other agent where
    i senses it (delayed, noisy, its velocity 0 when the message dropped), i itself at
    its true state with its radius grown by the level's margin, and the obstacle disks
    where i senses them (each centre with its own noise); one ORCA step of that simulator
    gives i's velocity. The draws follow :func:`jcbf.model.perception.perceive`'s model
    (Gaussian noise per observer, neighbour or obstacle, and step; own state exact), from
    a numpy generator of the seed's own."""

    def __init__(self, pyrvo, config: ORCAConfig, perception: PerceptionConfig, seed: int,
                 real, radii, obstacles, obstacle_radii, u_max: float, dt: float):
        self.pyrvo, self.config, self.level = pyrvo, config, perception
        self.rng = np.random.default_rng([int(seed), 0x5e75])
        self.real, self.radii, self.u_max, self.dt = real, radii, u_max, dt
        self.obstacles, self.obstacle_radii = obstacles, obstacle_radii

    def velocity(self, i: int, pos_now, vel_now, pos_old, vel_old, pref) -> np.ndarray:
        """Agent i's ORCA velocity [2] (m/s) from its view: true own state pos_now[i],
        vel_now[i]; every other agent at its delayed state pos_old, vel_old [N, 2]."""
        c, level, rng = self.config, self.level, self.rng
        sim = self.pyrvo.RVOSimulator(self.dt, c.neighbour_dist, c.max_neighbours,
                                      c.time_horizon, c.obstacle_time_horizon, 0.15,
                                      self.u_max)
        me = None
        for j in self.real:
            if j == i:
                p, v, r = pos_now[i], vel_now[i], self.radii[i] + level.margin
            else:
                p = pos_old[j] + level.position_noise * rng.standard_normal(2)
                v = vel_old[j] + level.velocity_noise * rng.standard_normal(2)
                if rng.random() < level.drop:
                    v = np.zeros(2)
                r = self.radii[j]
            k = sim.add_agent((float(p[0]), float(p[1])), c.neighbour_dist, c.max_neighbours,
                              c.time_horizon, c.obstacle_time_horizon, float(r), self.u_max)
            sim.set_agent_velocity(k, (float(v[0]), float(v[1])))
            # Only i's own preference enters i's velocity; the others keep theirs.
            sim.set_agent_pref_velocity(k, tuple(map(float, pref if j == i else v)))
            if j == i:
                me = k
        for centre, radius in zip(self.obstacles, self.obstacle_radii, strict=True):
            seen = centre + level.position_noise * rng.standard_normal(2)
            sim.add_obstacle(circumscribed_polygon(seen, float(radius), c.polygon_sides))
        sim.process_obstacles()
        sim.do_step()
        return np.asarray(sim.get_agent_velocity(me).to_tuple())


def orca_episode(params: env.EnvParams, seed: int, config: ORCAConfig = ORCAConfig(),
                 num_steps: int | None = None,
                 perception: PerceptionConfig | None = None) -> Trajectory:
    """One ORCA episode of `seed`, untrimmed (frozen after the end) like jcbf's
    rollouts: a Trajectory of numpy arrays with leading time axes of num_steps (default
    the episode cap) steps.

    `perception` (default perfect): every agent's velocity comes from what it senses at
    that level (noise, delay, dropped velocities, a margin on its own radius), as the CBF
    methods' QPs do under :mod:`jcbf.model.perception`; the motion, metrics and causes
    use the true state. Perfect sensing runs the one shared simulator, unchanged."""
    pyrvo = _pyrvo()
    state = initial_state(params, seed)
    num_steps = int(params.max_steps) if num_steps is None else int(num_steps)
    mask = np.asarray(params.agent_mask)
    real = np.flatnonzero(mask)
    dt, u_max, goal_tol = float(params.dt), float(params.u_max), float(params.goal_tol)
    positions = np.asarray(state.positions, np.float64)
    goals = np.asarray(state.goals, np.float64)
    radii = np.asarray(params.agent_radii, np.float64)
    sim = pyrvo.RVOSimulator(dt, config.neighbour_dist, config.max_neighbours,
                             config.time_horizon, config.obstacle_time_horizon, 0.15, u_max)
    ids = [sim.add_agent(tuple(positions[i]), config.neighbour_dist, config.max_neighbours,
                         config.time_horizon, config.obstacle_time_horizon,
                         float(radii[i]), u_max) for i in real]
    obstacle_mask = np.asarray(params.obstacle_mask)
    for centre, radius in zip(np.asarray(state.obstacles)[obstacle_mask],
                              np.asarray(params.obstacle_radii)[obstacle_mask], strict=True):
        sim.add_obstacle(circumscribed_polygon(centre, float(radius), config.polygon_sides))
    sim.process_obstacles()
    rng = np.random.default_rng([int(seed), 0x0bca])
    sensed = None
    if not _is_perfect(perception):
        sensed = _SensedORCA(pyrvo, config, perception, seed, real, radii,
                             np.asarray(state.obstacles, np.float64)[obstacle_mask],
                             np.asarray(params.obstacle_radii, np.float64)[obstacle_mask],
                             u_max, dt)

    n = positions.shape[0]
    pos = np.repeat(positions[None], num_steps + 1, axis=0)
    controls = np.zeros((num_steps, n, 2))
    reached = np.zeros((num_steps + 1, n), bool)
    reached[0] = np.asarray(state.reached)
    rewards = np.zeros((num_steps, n))
    frozen = np.zeros(n, bool)
    # True velocities [T + 1, N] (the controls applied), for the delayed views.
    vel = np.zeros((num_steps + 1, n, 2))
    vel[0] = np.asarray(state.velocities, np.float64)
    delay = 0 if sensed is None else int(perception.delay)
    length = num_steps
    for t in range(num_steps):
        now = pos[t]
        prefs = {}
        for k, i in zip(ids, real, strict=True):
            if reached[t, i]:
                if not frozen[i]:
                    sim.set_agent_max_speed(k, 0.0)
                    sim.set_agent_velocity(k, (0.0, 0.0))
                    frozen[i] = True
                sim.set_agent_pref_velocity(k, (0.0, 0.0))
                continue
            to_goal = goals[i] - now[i]
            dist = float(np.linalg.norm(to_goal))
            speed = min(u_max, dist / dt)
            angle, size = rng.uniform(0.0, 2 * math.pi), rng.uniform(0.0, config.noise)
            pref = to_goal / max(dist, 1e-9) * speed + size * np.array([math.cos(angle),
                                                                        math.sin(angle)])
            prefs[i] = pref
            sim.set_agent_pref_velocity(k, (float(pref[0]), float(pref[1])))
        nxt = now.copy()
        if sensed is None:
            sim.do_step()
            for k, i in zip(ids, real, strict=True):
                nxt[i] = sim.get_agent_position(k).to_tuple()
        else:
            old = max(t - delay, 0)
            for i, pref in prefs.items():
                nxt[i] = now[i] + dt * sensed.velocity(i, now, vel[t], pos[old], vel[old],
                                                       pref)
        u = (nxt - now) / dt
        u[reached[t]] = 0.0
        nxt[reached[t]] = now[reached[t]]
        controls[t] = u
        vel[t + 1] = u
        # jcbf's navigation reward (DESIGN 1), without infeasibility: no QP is solved.
        to_goal = goals - now
        direction = to_goal / np.maximum(np.linalg.norm(to_goal, axis=-1), 1e-9)[:, None]
        rewards[t] = np.where(reached[t] | ~mask, 0.0, np.sum(direction * u, axis=-1))
        pos[t + 1] = nxt
        reached[t + 1] = reached[t] | (np.linalg.norm(nxt - goals, axis=-1) <= goal_tol) \
            | ~mask
        if np.all(reached[t + 1]):
            length = t + 1
            break
    pos[length + 1:] = pos[length]  # frozen after the end, as jcbf's rollouts
    reached[length + 1:] = reached[length]
    return Trajectory(
        positions=pos.astype(np.float32), controls=controls.astype(np.float32),
        cbf_params=np.full((num_steps, n, 4), np.nan, np.float32),
        status=np.full((num_steps, n), qp.SOLVED, np.int32), reached=reached,
        rewards=rewards.astype(np.float32), goals=goals.astype(np.float32),
        starts=np.asarray(state.starts, np.float32),
        obstacles=np.asarray(state.obstacles, np.float32),
        length=np.asarray(length, np.int32), outputs={},
        truncated=np.zeros((num_steps, n), bool), uncertified=np.zeros((num_steps, n), bool))


# One episode at a time (lax.map): memory of one episode's metrics, at any team size.
_batch_metrics = jax.jit(lambda trajs, params: jax.lax.map(
    lambda traj: trajectory_metrics(traj, params), trajs))


def orca_episodes(params: env.EnvParams, seeds: Sequence[int],
                  config: ORCAConfig = ORCAConfig(), num_steps: int | None = None,
                  perception: PerceptionConfig | None = None):
    """ORCA on every seed -> (Trajectory [S] of numpy arrays, metrics dict of [S]): the
    same metrics and failure causes as every jcbf method; `perception` as
    :func:`orca_episode`'s."""
    trajs = [orca_episode(params, s, config, num_steps, perception) for s in seeds]
    stacked = jax.tree.map(lambda *x: np.stack(x), *trajs)
    metrics = jax.device_get(_batch_metrics(jax.tree.map(jnp.asarray, stacked), params))
    return stacked, {k: np.asarray(v) for k, v in metrics.items()}


# ORCA's search grid (the fixed CBF's grid search, for ORCA's own parameters): the time
# horizon over agents (= over obstacles) and the perturbation; the neighbour distance is
# the CBF's sensing radius, so both methods see the same neighbours.
SEARCH_TIME_HORIZONS = (0.25, 0.5, 1.0, 2.0)
SEARCH_NOISES = (1e-4, 1e-2)
# A combination is collision-free when no search episode overlaps deeper than this (m),
# jcbf.sweep's collision-free ranking.
COLLISION_TOLERANCE = 1e-3


def search_grid(sigma: float = 2.0) -> list[ORCAConfig]:
    return [ORCAConfig(time_horizon=h, obstacle_time_horizon=h, neighbour_dist=sigma,
                       noise=e) for h in SEARCH_TIME_HORIZONS for e in SEARCH_NOISES]


def rank(results: Sequence[Mapping[str, np.ndarray]]) -> int:
    """The best of a search (per combination, metric -> [S] over the search seeds), as
    jcbf.sweep ranks the fixed CBFs: collision-free combinations first (no episode
    deeper than COLLISION_TOLERANCE), then the highest mean episode success, then SPL,
    then the earlier combination."""
    keys = [(bool(np.min(m["min_clearance"]) >= -COLLISION_TOLERANCE),
             float(np.mean(m["episode_success"])), float(np.mean(m["spl"])), -k)
            for k, m in enumerate(results)]
    return max(range(len(keys)), key=lambda k: keys[k])


def search(params: env.EnvParams, seeds: Sequence[int],
           grid: Sequence[ORCAConfig] | None = None):
    """Every combination of `grid` (default :func:`search_grid`) on the search `seeds`:
    (the best config by :func:`rank`, per-combination metrics [S])."""
    grid = list(search_grid(float(params.sigma)) if grid is None else grid)
    results = [orca_episodes(params, seeds, config)[1] for config in grid]
    return grid[rank(results)], results
