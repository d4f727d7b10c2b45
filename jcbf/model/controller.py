"""The only place that composes sensing, CBF rows and the QP into controls.

``state -> neighbourhoods (graph) -> per-agent QPs (cbf) -> batched solve (qp) -> u``.
Agents that reached their goal, and padding agents, apply u = 0; so does an agent whose
QP is not solved (infeasible, or an unconverged iterative solve), as in the paper.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from jcbf.common.arrays import safe_norm
from jcbf.common.errors import InputError
from jcbf.model import graph, perception, qp
from jcbf.model.cbf import agent_qp
from jcbf.model.cbf_params import CBFParams, as_cbf_params
from jcbf.model.neighbours import dropped
from jcbf.model.tables import StepTables, gatherable_obstacles, index_order

# A dropped row counts as violated at u* when it is off by more than this fraction of
# u_max * sqrt(2) after normalising its normal (the exact solver's own feasibility
# tolerance is ~1e-6 of it in float32, so a flagged row is a real violation).
CERTIFICATE_TOLERANCE = 1e-5


@struct.dataclass
class Controls:
    """Controls for all agents: u [N, 2] (m/s), status [N] int32 (jcbf.model.qp codes),
    delta [N] (CLF slack). ``status`` is SOLVED for reached and padding agents.
    With capped QPs (:mod:`jcbf.model.tables`): truncated [N] bool, the agent had more
    neighbours than rows; uncertified [N] bool, a row the cap dropped is violated at the
    agent's u* (its control is still applied: the flag is a report). Both are False
    without a cap."""

    u: jax.Array
    status: jax.Array
    delta: jax.Array
    truncated: jax.Array
    uncertified: jax.Array

    @property
    def feasible(self) -> jax.Array:
        return self.status == qp.SOLVED


# The outputs beyond the gains that the QP rows read (jcbf.model.cbf_params); a policy
# that declares another one is refused rather than silently ignored.
READ_OUTPUTS = ("radius_margins", "clf_offsets", "pair_shares")


def own_radii(params, cbf_params: CBFParams) -> jax.Array:
    """[N] m: each agent's radius in its own rows: R_i, plus the radius margin its
    policy output (``extras["radius_margins"]`` [N], DESIGN 4) if any. Metrics and
    collisions keep the true radii."""
    unread = sorted(set(cbf_params.extras) - set(READ_OUTPUTS))
    if unread:
        raise InputError.for_field(
            "cbf_params", f"outputs {unread} are not read by the QP rows yet (read: "
            f"{READ_OUTPUTS})")
    margin = cbf_params.extras.get("radius_margins")
    return params.agent_radii if margin is None else params.agent_radii + margin


def own_targets(state, cbf_params: CBFParams, params) -> jax.Array:
    """[N, 2] m: the point each agent's CLF row steers to: its goal d_i, plus the offset
    w_i its policy output (``extras["clf_offsets"]`` [N, 2], issue 26) if any, faded out
    near the goal (:func:`faded_offsets`, ControllerConfig.target_fade). The CBF rows,
    reaching, rewards and metrics keep the true goal."""
    offsets = cbf_params.extras.get("clf_offsets")
    if offsets is None:
        return state.goals
    return state.goals + faded_offsets(offsets, state.positions - state.goals,
                                       params.target_fade)


def faded_offsets(offsets: jax.Array, from_goal: jax.Array, fade: jax.Array) -> jax.Array:
    """The CLF-target offsets [..., 2] m the controller applies: ``f w`` with
    ``f = clip(|p - d| / r - 1, 0, 1)``, r = `fade` m (scalar), from_goal = p - d [..., 2] m.

    Within r of its goal an agent's target is its goal exactly (f = 0), so its CLF row is
    the paper's whatever the network outputs; the offset ramps in linearly to f = 1 at
    2 r (continuous, Lipschitz 1 / r in the distance). fade = 0: f = 1, the offsets as
    given, bit for bit.

    Why not a fade that keeps the goal the target's only fixed point everywhere, such as
    f = min(1, |p - d| / r) with r > w_max: that puts every target strictly closer to the
    goal than the agent, so the nominal control never increases the distance to the
    goal and the static-trap theorem (docs/failures) holds again: such a head could not
    free a trapped agent. Freeing one needs targets farther from the goal than the agent,
    i.e. the network must be allowed a fixed point away from the goal there."""
    distance = safe_norm(from_goal)[..., None]  # a finite gradient at the goal itself
    ramp = jnp.clip(distance / jnp.where(fade > 0, fade, 1.0) - 1.0, 0.0, 1.0)
    return offsets * jnp.where(fade > 0, ramp, 1.0)


def own_shares(cbf_params: CBFParams) -> jax.Array | None:
    """[N, N] learned shares s_ij of agent i's row for agent j (``extras["pair_shares"]``,
    issue 26; :mod:`jcbf.policies.shares`), in place of the neighbour model's share, or
    None without them."""
    return cbf_params.extras.get("pair_shares")


def agent_problems(state, cbf_params: CBFParams | jax.Array, params,
                   sensed: perception.Sensed | None = None,
                   tables: StepTables | None = None) -> qp.CLFCBFQP:
    """The N agents' QPs (a batched CLFCBFQP with leading axis N) at `state`.

    cbf_params: :class:`~jcbf.model.cbf_params.CBFParams` ([N] fields), or gains [N, 4]
    (zeta_a, zeta_o, eta_a, eta_o). sensed: what each agent
    senses (:mod:`jcbf.model.perception`); None reads the true state. With capped
    params (``params.tables``), the rows come from `tables` (required there).
    """
    cbf_params = as_cbf_params(cbf_params)
    if params.tables is not None:
        if sensed is not None:
            raise InputError("capped QP rows (ControllerConfig.qp_agent_rows) read the true "
                             "state; a perception model is not supported with them")
        if tables is None:
            raise InputError("capped QP rows (ControllerConfig.qp_agent_rows) need this "
                             "step's tables (jcbf.model.tables.step_tables)")
        return _capped_problems(state, cbf_params, params, tables)
    if sensed is not None:
        return _sensed_problems(state, cbf_params, params, sensed)
    p = state.positions
    agent_nbr = graph.agent_neighbours(p, params.agent_mask, params.sigma)
    obstacle_nbr = graph.obstacle_neighbours(
        p, params.agent_mask, state.obstacles, params.obstacle_radii, params.obstacle_mask,
        params.sigma,
    )
    build = lambda p_i, d_i, r_i, nbr_a, nbr_o, theta, share: agent_qp(
        p_i, d_i, r_i, p, state.velocities, params.agent_radii, nbr_a, state.obstacles,
        params.obstacle_radii, nbr_o, theta, eps=params.eps, u_max=params.u_max, xi=params.xi,
        velocity_weight=params.neighbour_velocity_weight, barrier_share=share,
    )
    shares = own_shares(cbf_params)
    return jax.vmap(build, in_axes=(0, 0, 0, 0, 0, 0, None if shares is None else 0))(
        p, own_targets(state, cbf_params, params), own_radii(params, cbf_params), agent_nbr,
        obstacle_nbr, cbf_params,
        params.agent_barrier_share if shares is None else shares)


def _capped_problems(state, cbf_params, params, tables: StepTables) -> qp.CLFCBFQP:
    """agent_problems from the tables: K_a agent rows then K_o obstacle rows per agent,
    the real ones in increasing index order (so with K_a >= N - 1 and K_o >= M the QP has
    the all-rows QP's real rows in the same order, and only fewer masked ones)."""
    if own_shares(cbf_params) is not None:
        raise InputError("learned pair shares need every agent row (an uncapped QP): a "
                         "cap may keep j in i's rows and drop i from j's")
    p, v = state.positions, state.velocities
    obstacles, obstacle_radii = gatherable_obstacles(state.obstacles, params.obstacle_radii)
    agent_idx, agent_ok = index_order(tables.agents)
    obstacle_idx, obstacle_ok = index_order(tables.obstacles)
    build = lambda p_i, d_i, r_i, ia, oka, io, oko, theta: agent_qp(
        p_i, d_i, r_i, p[ia], v[ia], params.agent_radii[ia], oka, obstacles[io],
        obstacle_radii[io], oko, theta, eps=params.eps, u_max=params.u_max,
        xi=params.xi, velocity_weight=params.neighbour_velocity_weight,
        barrier_share=params.agent_barrier_share,
    )
    return jax.vmap(build)(p, own_targets(state, cbf_params, params), own_radii(params, cbf_params),
                           agent_idx, agent_ok, obstacle_idx, obstacle_ok, cbf_params)


def dropped_row_violations(state, cbf_params: CBFParams | jax.Array, params, tables: StepTables,
                           u: jax.Array) -> jax.Array:
    """[N] bool: agent i's control u_i [2] violates a CBF row of a neighbour within sigma
    that its capped table dropped. The rows are :func:`jcbf.model.cbf.agent_qp`'s, built
    for every candidate the search saw (O(N C)); u [N, 2] (m/s)."""
    cbf_params = as_cbf_params(cbf_params)
    p, v = state.positions, state.velocities
    obstacles, obstacle_radii = gatherable_obstacles(state.obstacles, params.obstacle_radii)
    ca, co = tables.agent_candidates, tables.obstacle_candidates
    drop_a = dropped(tables.agents, ca)
    drop_o = dropped(tables.obstacles, co)
    rho = params.u_max * jnp.sqrt(2.0)

    def violated(p_i, d_i, r_i, ia, da, io, do, theta, u_i):
        rows = agent_qp(p_i, d_i, r_i, p[ia], v[ia], params.agent_radii[ia], da,
                        obstacles[io], obstacle_radii[io], do, theta,
                        eps=params.eps, u_max=params.u_max, xi=params.xi,
                        velocity_weight=params.neighbour_velocity_weight,
                        barrier_share=params.agent_barrier_share)
        excess = (rows.cbf_g @ u_i - rows.cbf_h) / jnp.maximum(safe_norm(rows.cbf_g), 1e-12)
        return jnp.any(rows.cbf_mask & (excess > CERTIFICATE_TOLERANCE * rho))

    return jax.vmap(violated)(p, own_targets(state, cbf_params, params),
                              own_radii(params, cbf_params), ca.idx, drop_a, co.idx, drop_o,
                              cbf_params, u)


def _sensed_problems(state, cbf_params, params, sensed: perception.Sensed) -> qp.CLFCBFQP:
    """agent_problems from each agent's own view: its neighbourhoods, rows and neighbour
    model from ``sensed.*[i]``, its own radius inflated by ``sensed.margin``."""
    n = state.positions.shape[0]
    own = jnp.arange(n)
    # A dropped row: v_j = 0 (its velocity is zeroed in the view), or the reciprocal model.
    fallback_w = jnp.where(sensed.reciprocal_fallback, 0.0, params.neighbour_velocity_weight)
    fallback_s = jnp.where(sensed.reciprocal_fallback, 0.5, params.agent_barrier_share)

    shares = own_shares(cbf_params)

    def build(i, p_i, d_i, r_i, seen_p, seen_v, seen_o, known, theta, learned):
        dist = safe_norm(p_i[None] - seen_p)
        nbr_a = ((dist <= params.sigma) & params.agent_mask & params.agent_mask[i]
                 & (own != i))
        surface = safe_norm(p_i[None] - seen_o) - params.obstacle_radii
        nbr_o = (surface <= params.sigma) & params.agent_mask[i] & params.obstacle_mask
        weight = jnp.where(known, params.neighbour_velocity_weight, fallback_w)
        # Learned shares (reciprocal rows, w = 0) hold for known and dropped rows alike.
        share = (jnp.where(known, params.agent_barrier_share, fallback_s)
                 if learned is None else learned)
        return agent_qp(
            p_i, d_i, r_i + sensed.margin, seen_p, seen_v, params.agent_radii, nbr_a, seen_o,
            params.obstacle_radii, nbr_o, theta, eps=params.eps, u_max=params.u_max,
            xi=params.xi, velocity_weight=weight, barrier_share=share,
        )

    return jax.vmap(build)(own, state.positions, own_targets(state, cbf_params, params),
                           own_radii(params, cbf_params),
                           sensed.positions, sensed.velocities, sensed.obstacles,
                           sensed.velocity_known, cbf_params, shares)


def clf_cbf_controls(state, cbf_params: CBFParams | jax.Array, params,
                     sensed: perception.Sensed | None = None,
                     tables: StepTables | None = None) -> Controls:
    """Solve every agent's CLF-CBF QP and return the controls to apply.

    state: jcbf.model.env.EnvState; cbf_params: CBFParams or gains [N, 4]; params:
    jcbf.model.env.EnvParams; sensed: each agent's view (None: the true state); tables: this step's
    :class:`~jcbf.model.tables.StepTables`, required for capped params.
    With a cap, every moving agent's u* is certified against the rows it dropped.
    """
    cbf_params = as_cbf_params(cbf_params)
    problems = agent_problems(state, cbf_params, params, sensed, tables)
    sol = jax.vmap(lambda prob: qp.solve(prob, params.solver))(problems)
    idle = state.reached | ~params.agent_mask
    controls = _applied(sol, idle)
    if tables is None:
        return controls
    moving = ~idle & (sol.status == qp.SOLVED)
    uncertified = moving & dropped_row_violations(state, cbf_params, params, tables,
                                                  controls.u)
    return controls.replace(truncated=tables.truncated & params.agent_mask,
                            uncertified=uncertified)


def first_agent_controls(state, cbf_params: CBFParams | jax.Array, params) -> Controls:
    """:func:`clf_cbf_controls` of agent 0 alone (u [1, 2], status [1], delta [1]): the
    same rows, solver and u = 0 rules, but only agent 0's QP is solved (the rows are
    built for every agent and sliced; XLA drops the unused ones), so that one robot's
    controller (jcbf.robot, agent 0 of its local environment) does not solve its
    neighbours' QPs too."""
    problems = agent_problems(state, cbf_params, params)
    own = jax.tree.map(lambda x: x[:1], problems)
    sol = jax.vmap(lambda prob: qp.solve(prob, params.solver))(own)
    return _applied(sol, state.reached[:1] | ~params.agent_mask[:1])


def _applied(sol, idle: jax.Array) -> Controls:
    """The controls to apply from solutions [A]: u = 0 (and status SOLVED) for idle agents
    (reached, padding), u = 0 for an unsolved QP."""
    status = jnp.where(idle, qp.SOLVED, sol.status).astype(jnp.int32)
    moving = ~idle & (sol.status == qp.SOLVED)
    u = jnp.where(moving[:, None], sol.u, 0.0)
    delta = jnp.where(moving, sol.delta, 0.0)
    no = jnp.zeros(idle.shape, bool)
    return Controls(u=u, status=status, delta=delta, truncated=no, uncertified=no)
