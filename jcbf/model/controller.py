"""The only place that composes sensing, CBF rows and the QP into controls.

``state -> neighbourhoods (graph) -> per-agent QPs (cbf) -> batched solve (qp) -> u``.
Agents that reached their goal, and padding agents, apply u = 0; so does an agent whose
QP is not solved (infeasible, or an unconverged iterative solve), as in the paper.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from jcbf.model import graph, qp
from jcbf.model.cbf import agent_qp


@struct.dataclass
class Controls:
    """Controls for all agents: u [N, 2] (m/s), status [N] int32 (jcbf.model.qp codes),
    delta [N] (CLF slack). ``status`` is SOLVED for reached and padding agents."""

    u: jax.Array
    status: jax.Array
    delta: jax.Array

    @property
    def feasible(self) -> jax.Array:
        return self.status == qp.SOLVED


def agent_problems(state, cbf_params: jax.Array, params) -> qp.CLFCBFQP:
    """The N agents' QPs (a batched CLFCBFQP with leading axis N) at `state`.

    cbf_params: [N, 4] (zeta_a, zeta_o, eta_a, eta_o) per agent.
    """
    p = state.positions
    agent_nbr = graph.agent_neighbours(p, params.agent_mask, params.sigma)
    obstacle_nbr = graph.obstacle_neighbours(
        p, params.agent_mask, state.obstacles, params.obstacle_radii, params.obstacle_mask,
        params.sigma,
    )
    build = lambda p_i, d_i, r_i, nbr_a, nbr_o, theta: agent_qp(
        p_i, d_i, r_i, p, state.velocities, params.agent_radii, nbr_a, state.obstacles,
        params.obstacle_radii, nbr_o, theta, eps=params.eps, u_max=params.u_max, xi=params.xi,
        velocity_weight=params.neighbour_velocity_weight,
        barrier_share=params.agent_barrier_share,
    )
    return jax.vmap(build)(p, state.goals, params.agent_radii, agent_nbr, obstacle_nbr,
                           cbf_params)


def clf_cbf_controls(state, cbf_params: jax.Array, params) -> Controls:
    """Solve every agent's CLF-CBF QP and return the controls to apply.

    state: jcbf.model.env.EnvState; cbf_params: [N, 4]; params: jcbf.model.env.EnvParams.
    """
    problems = agent_problems(state, cbf_params, params)
    sol = jax.vmap(lambda prob: qp.solve(prob, params.solver))(problems)
    idle = state.reached | ~params.agent_mask
    status = jnp.where(idle, qp.SOLVED, sol.status).astype(jnp.int32)
    moving = ~idle & (sol.status == qp.SOLVED)
    u = jnp.where(moving[:, None], sol.u, 0.0)
    delta = jnp.where(moving, sol.delta, 0.0)
    return Controls(u=u, status=status, delta=delta)
