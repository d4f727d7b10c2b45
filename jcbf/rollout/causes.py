"""Why each agent ended its episode where it did: one failure cause per agent, from the
trajectory alone (positions, feasibility, reaching), so any rollout file can be scored.

The causes (:data:`CAUSES`), checked in this order, the first that holds:

* ``collided``: the agent overlapped another agent or an obstacle by more than
  :data:`~jcbf.rollout.metrics.DEEP_COLLISION_DEPTH` at some time of the episode (whether
  or not it reached later);
* ``reached``: at its goal at the end;
* ``infeasible_stall``: its QP was not solved on at least one of the last
  :data:`WINDOW` steps;
* ``moving_at_cap``: it moved at least :data:`STILL_DISTANCE` (net) over the last
  :data:`WINDOW` steps (the time cap cut it while it was still making progress);
* ``blocked``: still (moved less than :data:`STILL_DISTANCE`, net, over the window), with
  a *moving* agent within the sensing radius sigma at the end;
* ``deadlocked``: still, no moving agent within sigma, and a still agent within sigma
  that is not home: a mutual static equilibrium;
* ``trapped``: still, with nothing within sigma but obstacles and agents at home: a
  static equilibrium that no CBF parameter can undo (README, "Failure causes": with only
  static rows active, the QP's control never increases the distance to the goal).

"Still" and "moving" are judged over the same window by net displacement, so that a
control that oscillates in place (a limit cycle of the discrete controller: two agents
wedged side by side in a gap swing back and forth at full speed) counts as still. An
episode shorter than the window is judged over all its steps. Padding agents get -1.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from jcbf.common.arrays import safe_norm
from jcbf.rollout.metrics import DEEP_COLLISION_DEPTH

CAUSES = ("reached", "collided", "infeasible_stall", "moving_at_cap", "blocked",
          "deadlocked", "trapped")
CAUSE_INDEX = {name: k for k, name in enumerate(CAUSES)}
# The judging window: 40 steps = 2 s at the paper's dt of 0.05 s.
WINDOW = 40
# Less than this path length (m) over the window is "still" (1 cm in 2 s: 5 mm/s).
STILL_DISTANCE = 0.01


def deep_overlaps(positions, obstacles, agent_radii, obstacle_radii, agent_mask,
                  obstacle_mask, num_steps) -> jax.Array:
    """[N] bool: agent i overlapped an agent or an obstacle by more than
    DEEP_COLLISION_DEPTH at some time t <= num_steps. One time step at a time (O(N^2 + N
    M) memory). positions [T+1, N, 2]; obstacles [M, 2]; radii [N], [M]; masks [N], [M]."""
    n = positions.shape[1]
    pair = agent_mask[:, None] & agent_mask[None, :] & ~jnp.eye(n, dtype=bool)
    real_o = agent_mask[:, None] & obstacle_mask[None, :]

    def at(hit, args):
        p, t = args
        d_aa = safe_norm(p[:, None, :] - p[None, :, :])
        d_ao = safe_norm(p[:, None, :] - obstacles[None, :, :])
        deep = (jnp.any(pair & (d_aa < agent_radii[:, None] + agent_radii[None, :]
                                - DEEP_COLLISION_DEPTH), axis=1)
                | jnp.any(real_o & (d_ao < agent_radii[:, None] + obstacle_radii[None, :]
                                    - DEEP_COLLISION_DEPTH), axis=1))
        return hit | (deep & (t <= num_steps)), None

    hit, _ = jax.lax.scan(at, jnp.zeros(n, bool),
                          (positions, jnp.arange(positions.shape[0])))
    return hit


def failure_causes(positions, feasible, reached, obstacles, agent_radii, obstacle_radii,
                   sigma, agent_mask, obstacle_mask, num_steps,
                   window: int = WINDOW, still_distance: float = STILL_DISTANCE
                   ) -> jax.Array:
    """Each agent's cause (index into :data:`CAUSES`; -1 for padding) [N] int32, of one
    untrimmed episode: positions [T+1, N, 2], feasible [T, N], reached [T+1, N], the real
    length num_steps (traced is fine); sigma (m) the sensing radius."""
    t_max = positions.shape[0] - 1
    num_steps = jnp.clip(jnp.asarray(num_steps, jnp.int32), 0, t_max)
    start = jnp.maximum(num_steps - window, 0)
    steps = jnp.arange(t_max)
    in_window = (steps >= start) & (steps < num_steps)  # [T]
    # Net displacement over the window: an agent that oscillates in place (a limit cycle
    # of the discrete QP controller, e.g. two agents wedged in a gap) makes no progress.
    travelled = safe_norm(positions[num_steps] - positions[start])  # [N]
    still = travelled < still_distance
    infeasible = jnp.any(in_window[:, None] & ~feasible, axis=0)
    end = positions[num_steps]  # [N, 2]
    home = reached[num_steps]
    n = positions.shape[1]
    near = (safe_norm(end[:, None, :] - end[None, :, :]) <= sigma) \
        & agent_mask[None, :] & ~jnp.eye(n, dtype=bool)
    moving_near = jnp.any(near & ~still[None, :], axis=1)
    waiting_near = jnp.any(near & still[None, :] & ~home[None, :], axis=1)
    collided = deep_overlaps(positions, obstacles, agent_radii, obstacle_radii, agent_mask,
                             obstacle_mask, num_steps)
    c = CAUSE_INDEX
    cause = jnp.select(
        [collided, home, infeasible, ~still, moving_near, waiting_near],
        [c["collided"], c["reached"], c["infeasible_stall"], c["moving_at_cap"],
         c["blocked"], c["deadlocked"]], c["trapped"])
    return jnp.where(agent_mask, cause, -1).astype(jnp.int32)


def cause_counts(causes: jax.Array) -> dict[str, jax.Array]:
    """``cause_<name>`` -> number of agents with that cause (float32, as every metric)."""
    return {f"cause_{name}": jnp.sum(causes == k).astype(jnp.float32)
            for k, name in enumerate(CAUSES)}
