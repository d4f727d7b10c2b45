"""Barrier functions and the constraint rows of one agent's CLF-CBF QP (DESIGN section 1).

For agent i with position p_i, goal d_i, radius R_i, and CBF parameters
(zeta_a, zeta_o, eta_a, eta_o):

* CLF ``V_i = ||p_i - d_i||^2``; row ``2 (p_i - d_i)^T u - delta <= -eps V_i``;
* agent barrier ``h_ij = ||p_i - p_j||^2 - (R_i + R_j)^2``; row
  ``2 (p_i - p_j)^T u >= w 2 (p_i - p_j)^T v_j - s zeta_a max(h_ij, 0)^eta_a`` with
  (w, s) = (1, 1) for DESIGN's neighbour-velocity model and (0, 1/2) for the reciprocal
  (half-responsibility) model;
* obstacle barrier ``h_il = ||p_i - o_l||^2 - (R_i + R_l)^2``; row
  ``2 (p_i - o_l)^T u >= - zeta_o max(h_il, 0)^eta_o``.

CBF rows are returned in the solver's ``g . u <= h`` form (both sides negated), agents
first (N rows, the agent's own row masked), then obstacles (M rows). Rows of
non-neighbours are kept and masked, so shapes stay static.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from jcbf.model.cbf_params import as_cbf_params
from jcbf.model.qp import CLFCBFQP


def barrier(p_i: jax.Array, p_j: jax.Array, r_i, r_j) -> jax.Array:
    """h = ||p_i - p_j||^2 - (r_i + r_j)^2 (m^2); broadcasts over leading axes of p_j."""
    diff = p_i - p_j
    return jnp.sum(diff * diff, axis=-1) - (r_i + r_j) ** 2


def class_k(h: jax.Array, zeta, eta) -> jax.Array:
    """alpha(h) = zeta * max(h, 0)^eta, with finite gradients at h <= 0."""
    positive = h > 0
    h_safe = jnp.where(positive, h, 1.0)  # keeps d/d(eta) of 0**eta finite
    return jnp.where(positive, zeta * h_safe**eta, 0.0)


def agent_qp(p_i, goal_i, r_i, positions, velocities, agent_radii, agent_nbr,
             obstacles, obstacle_radii, obstacle_nbr, cbf_params, *, eps, u_max, xi,
             velocity_weight=1.0, barrier_share=1.0) -> CLFCBFQP:
    """Agent i's QP from what it senses.

    Shapes: p_i, goal_i [2]; r_i []; positions, velocities [N, 2]; agent_radii [N];
    agent_nbr [N] bool (False for i itself); obstacles [M, 2]; obstacle_radii [M];
    obstacle_nbr [M] bool; cbf_params: this agent's :class:`~jcbf.model.cbf_params.CBFParams`
    (scalar fields), or its gains [4] = (zeta_a, zeta_o, eta_a, eta_o).
    velocity_weight, barrier_share: the neighbour model (w, s) of the agent rows.
    """
    gains = as_cbf_params(cbf_params)
    zeta_a, zeta_o, eta_a, eta_o = gains.zeta_a, gains.zeta_o, gains.eta_a, gains.eta_o
    to_goal = p_i - goal_i
    clf_a = 2.0 * to_goal
    clf_b = -eps * jnp.sum(to_goal * to_goal)

    # Non-neighbour rows are computed and then masked: their values never reach the
    # solver (inequality_form zeroes them), which keeps decentralisation exact.
    off_a = p_i - positions
    h_a = barrier(p_i, positions, r_i, agent_radii)
    g_a = -2.0 * off_a
    rhs_a = (-2.0 * velocity_weight * jnp.sum(off_a * velocities, axis=-1)
             + barrier_share * class_k(h_a, zeta_a, eta_a))

    off_o = p_i - obstacles
    h_o = barrier(p_i, obstacles, r_i, obstacle_radii)
    g_o = -2.0 * off_o
    rhs_o = class_k(h_o, zeta_o, eta_o)

    mask = jnp.concatenate([agent_nbr, obstacle_nbr])
    g = jnp.where(mask[:, None], jnp.concatenate([g_a, g_o]), 0.0)
    h = jnp.where(mask, jnp.concatenate([rhs_a, rhs_o]), 0.0)
    dtype = g.dtype
    return CLFCBFQP(
        clf_a=clf_a, clf_b=clf_b, cbf_g=g, cbf_h=h, cbf_mask=mask,
        u_max=jnp.asarray(u_max, dtype), xi=jnp.asarray(xi, dtype),
    )
