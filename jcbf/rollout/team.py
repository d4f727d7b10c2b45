"""Large-team episodes: per-agent safety and reach accumulated inside the loop, O(N K).

:func:`jcbf.rollout.scan.rollout` stores the whole trajectory ([T+1, N, 2] positions and
more), and its metrics gather all N (N - 1) / 2 pairs at every step; at 1,024 agents and
thousands of steps that is gigabytes. :func:`team_rollout` keeps only per-agent counters
in its carry, updated every step from the step's neighbour tables
(:mod:`jcbf.model.tables`; all pairs when the environment is not capped), and stops when
the episode is done (a ``lax.while_loop``; under ``vmap`` it runs until every episode is).

The summary follows GCBF+'s large-team tables: the *reach rate* (agents within goal_tol
of their goal at the end), the *safety rate* (agents that never overlap another agent or
an obstacle by more than ``DEEP_OVERLAP``), plus everything the cap approximates:
truncated tables, uncertified solves, cell overflow, and steps where the table-based
collision check could have missed a pair.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from jcbf.common.arrays import safe_norm
from jcbf.model import env, qp
from jcbf.model.graph import pairwise_offsets
from jcbf.model.tables import collision_check_complete, pair_clearances
from jcbf.rollout.step import env_tables, policy_step

# An overlap deeper than this (m) is a collision of the safety rate (GCBF+ counts any
# overlap; 1 mm leaves out the float32 grazing contacts of a CBF at its boundary).
DEEP_OVERLAP = 1e-3


@struct.dataclass
class TeamSummary:
    """One episode, per agent [N] unless noted (padding agents: zeros / True).

    reached bool (at the end); safe bool (never overlapped by more than DEEP_OVERLAP);
    deep_steps int32 (steps that ended in such an overlap); min_clearance (m, the least
    surface gap to any agent or obstacle over the episode, negative = overlap);
    unsolved_steps, truncated_steps, uncertified_steps, unchecked_steps int32 (steps whose
    QP was not solved, whose table was full, whose u* violated a dropped row, whose
    collision check could have missed a pair); overflow_steps [] int32 (steps with cell
    overflow); length [] int32 (steps taken); agent_mask bool.
    """

    reached: jax.Array
    safe: jax.Array
    deep_steps: jax.Array
    min_clearance: jax.Array
    unsolved_steps: jax.Array
    truncated_steps: jax.Array
    uncertified_steps: jax.Array
    unchecked_steps: jax.Array
    overflow_steps: jax.Array
    length: jax.Array
    agent_mask: jax.Array


def _least_clearance(positions, obstacles, params, tables) -> jax.Array:
    """[N] m: each agent's least surface gap at `positions` (+inf with no neighbour)."""
    if tables is not None:
        c_a, c_o = pair_clearances(positions, obstacles, params, tables)
        return jnp.minimum(jnp.min(c_a, axis=1, initial=jnp.inf),
                           jnp.min(c_o, axis=1, initial=jnp.inf))
    n = positions.shape[0]
    r, ro = params.agent_radii, params.obstacle_radii
    am, om = params.agent_mask, params.obstacle_mask
    c_a = safe_norm(pairwise_offsets(positions, positions)) - r[:, None] - r[None, :]
    c_a = jnp.where(am[:, None] & am[None, :] & ~jnp.eye(n, dtype=bool), c_a, jnp.inf)
    c_o = safe_norm(pairwise_offsets(positions, obstacles)) - r[:, None] - ro[None, :]
    c_o = jnp.where(am[:, None] & om[None, :], c_o, jnp.inf)
    return jnp.minimum(jnp.min(c_a, axis=1, initial=jnp.inf),
                       jnp.min(c_o, axis=1, initial=jnp.inf))


def team_rollout(key: jax.Array, params: env.EnvParams, policy, num_steps: int | None = None
                 ) -> TeamSummary:
    """Reset with `key`, then run `policy` (a policy of :func:`jcbf.rollout.step.policy_step`) until
    the episode is done or `num_steps` (default params.max_steps) steps; return the
    :class:`TeamSummary`. The per-step policy keys are ``fold_in(split(key)[1], t)``."""
    key_reset, key_policy = jax.random.split(key)
    state0 = env.reset(key_reset, params)
    n = params.num_agents
    real = params.agent_mask
    limit = params.max_steps if num_steps is None else jnp.minimum(params.max_steps, num_steps)
    zeros = jnp.zeros(n, jnp.int32)
    summary0 = TeamSummary(
        reached=state0.reached, safe=jnp.ones(n, bool), deep_steps=zeros,
        min_clearance=jnp.where(real, _least_clearance(
            state0.positions, state0.obstacles, params,
            env_tables(state0, params)), jnp.inf),
        unsolved_steps=zeros, truncated_steps=zeros, uncertified_steps=zeros,
        unchecked_steps=zeros, overflow_steps=jnp.zeros((), jnp.int32),
        length=jnp.zeros((), jnp.int32), agent_mask=real)

    def running(carry):
        state, _ = carry
        return ~state.done & (state.t < limit)

    def body(carry):
        state, s = carry
        result = policy_step(jax.random.fold_in(key_policy, state.t), state, params, policy)
        next_state, info, tables = result.state, result.info, result.tables
        gap = jnp.where(real, _least_clearance(next_state.positions, state.obstacles, params,
                                               tables), jnp.inf)
        deep = gap < -DEEP_OVERLAP
        active = ~state.reached & real
        count = lambda x: x.astype(jnp.int32)
        unchecked = (jnp.zeros(n, bool) if tables is None
                     else ~collision_check_complete(params, tables) & real)
        s = s.replace(
            reached=next_state.reached, safe=s.safe & ~deep,
            deep_steps=s.deep_steps + count(deep),
            min_clearance=jnp.minimum(s.min_clearance, gap),
            unsolved_steps=s.unsolved_steps + count(active & (info["status"] != qp.SOLVED)),
            truncated_steps=s.truncated_steps + count(info["truncated"]),
            uncertified_steps=s.uncertified_steps + count(info["uncertified"]),
            unchecked_steps=s.unchecked_steps + count(unchecked),
            overflow_steps=s.overflow_steps + (0 if tables is None
                                               else count(tables.cell_overflow > 0)),
            length=s.length + 1)
        return next_state, s

    _, summary = jax.lax.while_loop(running, body, (state0, summary0))
    return summary


def team_metrics(summary: TeamSummary) -> dict[str, jax.Array]:
    """Rates of one episode's summary, over its real agents (and agent-steps)."""
    real = summary.agent_mask
    agents = jnp.maximum(jnp.sum(real), 1)
    agent_steps = jnp.maximum(agents * summary.length, 1)
    total = lambda x: jnp.sum(jnp.where(real, x, 0))
    return {
        "reach_rate": total(summary.reached) / agents,
        "safety_rate": total(summary.safe) / agents,
        "deep_collision_steps": total(summary.deep_steps),
        "min_clearance": jnp.min(jnp.where(real, summary.min_clearance, jnp.inf)),
        "unsolved_rate": total(summary.unsolved_steps) / agent_steps,
        "truncated_rate": total(summary.truncated_steps) / agent_steps,
        "uncertified_rate": total(summary.uncertified_steps) / agent_steps,
        "unchecked_rate": total(summary.unchecked_steps) / agent_steps,
        "overflow_steps": summary.overflow_steps,
        "length": summary.length,
    }


compiled_team_rollout = jax.jit(team_rollout, static_argnames="num_steps")
