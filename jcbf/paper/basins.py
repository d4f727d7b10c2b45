"""Basin maps: from which start points does a *lone* agent reach its goal?

For agent k of a scenario, the others are removed and the agent starts, in turn, from
every point of a square grid over its approach region (its start +- ``half_width`` m on
each axis, leaving out points that overlap an obstacle or sit at the goal). Each start is
an episode of the scenario's length under a fixed CBF (:data:`BASIN_CBFS`: (1, 1) and the
corners of the fixed-CBF grid), with no perturbation, and ends with a failure cause
(:mod:`jcbf.rollout.causes`). A start that ends ``trapped`` is in a static trap: with
only obstacle rows active no CBF parameter moves the agent uphill (README, "Failure
causes"), so the share of the approach region that traps is a property of the layout,
not of the parameters. All episodes of one scenario run in one compiled call.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping

import jax
import jax.numpy as jnp
import numpy as np

from jcbf.config import ControllerConfig
from jcbf.model import env
from jcbf.policies import FixedCBF
from jcbf.rollout.causes import CAUSES
from jcbf.rollout.scan import rollout, trajectory_metrics
from jcbf.scenarios import Scenario

# The fixed CBFs of a basin map: (1, 1) and the corners of the (zeta, eta) grid.
BASIN_CBFS: dict[str, tuple[float, float, float, float]] = {
    "(1, 1)": (1.0, 1.0, 1.0, 1.0),
    "(0.1, 1)": (0.1, 0.1, 1.0, 1.0),
    "(0.1, 2)": (0.1, 0.1, 2.0, 2.0),
    "(10, 1)": (10.0, 10.0, 1.0, 1.0),
    "(10, 2)": (10.0, 10.0, 2.0, 2.0),
}
GRID_POINTS = 21
HALF_WIDTH = 1.0  # m


@dataclasses.dataclass(frozen=True)
class BasinMap:
    """A scenario's basin map: per agent k, starts [S_k, 2] and, per fixed CBF, each
    start's failure cause (index into CAUSES) [S_k]."""

    scenario: str
    cbfs: tuple[str, ...]
    starts: tuple[np.ndarray, ...]
    causes: tuple[np.ndarray, ...]  # per agent [C, S_k]
    goals: np.ndarray
    obstacles: np.ndarray
    obstacle_radii: np.ndarray

    def shares(self) -> dict[str, dict[str, float]]:
        """Per fixed CBF: the share of all approach start points that end reached,
        trapped, or in any other cause."""
        out = {}
        for c, name in enumerate(self.cbfs):
            causes = np.concatenate([k[c] for k in self.causes])
            out[name] = {cause: float(np.mean(causes == i)) for i, cause in enumerate(CAUSES)
                         if np.any(causes == i)}
            out[name]["points"] = int(causes.size)
        return out

    def trap_share(self, cbf: str = "(1, 1)") -> float:
        return self.shares()[cbf].get("trapped", 0.0)


def approach_starts(scenario: Scenario, agent: int, points: int = GRID_POINTS,
                    half_width: float = HALF_WIDTH) -> np.ndarray:
    """The grid over agent `agent`'s approach region, without points that overlap an
    obstacle or lie within 2 goal tolerances of its goal: [S, 2]."""
    axis = np.linspace(-half_width, half_width, points)
    grid = scenario.starts[agent] + np.stack(np.meshgrid(axis, axis), -1).reshape(-1, 2)
    radius = scenario.agent_radii[agent]
    if scenario.num_obstacles:
        gap = (np.linalg.norm(grid[:, None] - scenario.obstacles[None], axis=-1)
               - radius - scenario.obstacle_radii[None])
        grid = grid[np.all(gap > 0.0, axis=1)]
    far = np.linalg.norm(grid - scenario.goals[agent], axis=-1) > 0.2
    return grid[far]


def lone_scenario(scenario: Scenario, agent: int) -> Scenario:
    """`scenario` with agent `agent` only and no perturbation."""
    keep = slice(agent, agent + 1)
    return dataclasses.replace(scenario, name=f"{scenario.name}_agent{agent}",
                               starts=scenario.starts[keep], goals=scenario.goals[keep],
                               agent_radii=scenario.agent_radii[keep], perturb=0.0,
                               obstacle_perturb=0.0, shift=0.0)


def _causes(params: env.EnvParams, starts: jax.Array, thetas: jax.Array, num_steps: int
            ) -> jax.Array:
    """[C, S] cause of the lone agent from each start under each fixed CBF."""
    def one(start, theta):
        p = params.replace(starts=start[None])
        traj = rollout(jax.random.PRNGKey(0), p, FixedCBF(theta), num_steps)
        counts = trajectory_metrics(traj, p)
        return jnp.argmax(jnp.stack([counts[f"cause_{c}"] for c in CAUSES]))

    return jax.vmap(lambda theta: jax.vmap(lambda s: one(s, theta))(starts))(thetas)


_compiled_causes = jax.jit(_causes, static_argnames="num_steps")


def basin_map(scenario: Scenario, controller: ControllerConfig = ControllerConfig(),
              cbfs: Mapping[str, tuple[float, ...]] = BASIN_CBFS, points: int = GRID_POINTS,
              half_width: float = HALF_WIDTH) -> BasinMap:
    """The basin map of every agent of `scenario` (see the module docstring)."""
    thetas = jnp.asarray(np.array(list(cbfs.values()), np.float32))
    starts, causes = [], []
    for agent in range(scenario.num_agents):
        grid = approach_starts(scenario, agent, points, half_width)
        params = env.make_env_params(lone_scenario(scenario, agent), controller)
        # Padded to the full grid (repeating the first point), so that every agent of
        # the scenario shares one compiled program.
        padded = np.concatenate([grid, np.repeat(grid[:1], points * points - len(grid), 0)])
        out = _compiled_causes(params, jnp.asarray(padded, jnp.float32), thetas,
                               num_steps=int(scenario.max_steps))
        causes.append(np.asarray(out)[:, : len(grid)])
        starts.append(grid)
    return BasinMap(scenario=scenario.name, cbfs=tuple(cbfs), starts=tuple(starts),
                    causes=tuple(causes), goals=np.asarray(scenario.goals),
                    obstacles=np.asarray(scenario.obstacles),
                    obstacle_radii=np.asarray(scenario.obstacle_radii))
