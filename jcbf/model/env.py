"""The pure-JAX multi-agent environment (DESIGN section 1).

``reset(key, params) -> EnvState`` and ``step(state, cbf_params, params) -> (state,
reward, done, info)`` are written for one environment; vmap them over environments.
Sizes (N agents, M obstacles) are static Python ints on :class:`EnvParams`; scenarios
with fewer agents or obstacles are padded and masked, so they batch together.

Per-agent reward at step t (DESIGN 1, with the paper's sign slip fixed):
``r_i = (d_i - p_i(t)) / ||d_i - p_i(t)|| . u_i(t) + beta * r_infs``, ``r_infs = -1`` when
agent i's QP was not solved at t, and 0 for agents that had already reached their goal.
u_i(t) is the control applied at t, i.e. the velocity v_i(t+1) it produces. The optional
shaping term ``- collision_penalty * c_i(t+1)`` (``c_i`` = agent i overlaps another agent
or an obstacle) is off by default (``ControllerConfig.collision_penalty = 0``), as are
the team-completion terms of :func:`completion_shaping` (a bonus when the last agent
reaches, a cost per step away from the goal).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from jcbf.common.arrays import safe_norm
from jcbf.common.errors import InputError
from jcbf.config import ControllerConfig, SolverConfig
from jcbf.model.controller import clf_cbf_controls
from jcbf.model.graph import pairwise_offsets
from jcbf.model.tables import StepTables, TableSpec, pair_clearances, table_spec
from jcbf.scenarios import Scenario

# Perturbed layouts are drawn this many times at once; the first draw without overlaps
# is used, and the unperturbed (validated) base layout if none is.
NUM_LAYOUT_DRAWS = 16


@struct.dataclass
class EnvParams:
    """Layout and constants of one environment. Arrays, except the static sizes/solver.

    starts, goals [N, 2]; obstacles [M, 2]; agent_radii [N]; obstacle_radii [M];
    agent_mask [N], obstacle_mask [M] bool (False = padding); the scalars of
    ControllerConfig; perturbation half-widths (m); max_steps (int32); the neighbour model
    as the weights (neighbour_velocity_weight, agent_barrier_share): (1, 1) "velocity",
    (0, 1/2) "reciprocal". Static: the sizes, the solver, ``tables`` (the capped QP's
    :class:`~jcbf.model.tables.TableSpec`, None = all rows) and ``perturbed`` (False when
    the scenario has no perturbation, so that reset skips its O(N^2) overlap draws).
    """

    starts: jax.Array
    goals: jax.Array
    obstacles: jax.Array
    agent_radii: jax.Array
    obstacle_radii: jax.Array
    agent_mask: jax.Array
    obstacle_mask: jax.Array
    perturb: jax.Array
    obstacle_perturb: jax.Array
    shift: jax.Array
    max_steps: jax.Array
    dt: jax.Array
    u_max: jax.Array
    sigma: jax.Array
    xi: jax.Array
    eps: jax.Array
    goal_tol: jax.Array
    beta: jax.Array
    collision_penalty: jax.Array
    completion_bonus: jax.Array
    unfinished_cost: jax.Array
    target_fade: jax.Array
    neighbour_velocity_weight: jax.Array
    agent_barrier_share: jax.Array
    num_agents: int = struct.field(pytree_node=False, default=0)
    num_obstacles: int = struct.field(pytree_node=False, default=0)
    solver: SolverConfig = struct.field(pytree_node=False, default=SolverConfig())
    tables: TableSpec | None = struct.field(pytree_node=False, default=None)
    perturbed: bool = struct.field(pytree_node=False, default=True)
    draw_priorities: bool = struct.field(pytree_node=False, default=False)


@struct.dataclass
class EnvState:
    """positions, velocities, goals, starts [N, 2]; obstacles [M, 2]; reached [N] bool
    (sticky); t [] int32 steps taken; done [] bool; priorities [N] or None."""

    positions: jax.Array
    velocities: jax.Array
    goals: jax.Array
    starts: jax.Array
    obstacles: jax.Array
    reached: jax.Array
    t: jax.Array
    done: jax.Array
    # [N] in [0, 1): each robot's priority, drawn at reset and broadcast with its state
    # (ControllerConfig.draw_priorities; the policy's tie-breaking input), else None.
    priorities: jax.Array | None = None


def make_env_params(scenario: Scenario, config: ControllerConfig = ControllerConfig(), *,
                    num_agents: int | None = None, num_obstacles: int | None = None,
                    max_steps: int | None = None) -> EnvParams:
    """EnvParams for `scenario`, padded to `num_agents` / `num_obstacles` if given.

    Padding agents sit far away (1e3 m apart, never neighbours) with their goal at their
    start; padding obstacles are far away with zero-size masks.
    """
    n, m = scenario.num_agents, scenario.num_obstacles
    n_pad = n if num_agents is None else num_agents
    m_pad = m if num_obstacles is None else num_obstacles
    if n_pad < n or m_pad < m:
        raise InputError.for_field(
            "num_agents" if n_pad < n else "num_obstacles",
            f"cannot pad {n} agents / {m} obstacles down to {n_pad} / {m_pad}")
    far = 1e3 * (1 + np.arange(max(n_pad - n, 0) + max(m_pad - m, 0)))[:, None] * [1.0, 0.0]
    far_agents, far_obstacles = far[: n_pad - n], far[n_pad - n:] + [0.0, 1e3]
    f32 = lambda x: jnp.asarray(x, jnp.float32)
    reach = (float(np.max(scenario.perturb)) + float(np.max(scenario.obstacle_perturb))
             + float(np.max(scenario.shift)))
    spec = table_spec(config, scenario.starts, scenario.goals, scenario.obstacles,
                      scenario.obstacle_radii, reach, n_pad, m_pad)
    return EnvParams(
        starts=f32(np.concatenate([scenario.starts, far_agents]).reshape(n_pad, 2)),
        goals=f32(np.concatenate([scenario.goals, far_agents]).reshape(n_pad, 2)),
        obstacles=f32(np.concatenate([scenario.obstacles, far_obstacles]).reshape(m_pad, 2)),
        agent_radii=f32(np.concatenate([scenario.agent_radii, np.full(n_pad - n, 0.15)])),
        obstacle_radii=f32(np.concatenate([scenario.obstacle_radii, np.full(m_pad - m, 0.5)])),
        agent_mask=jnp.arange(n_pad) < n,
        obstacle_mask=jnp.arange(m_pad) < m,
        perturb=f32(scenario.perturb),
        obstacle_perturb=f32(scenario.obstacle_perturb),
        shift=f32(scenario.shift),
        max_steps=jnp.asarray(scenario.max_steps if max_steps is None else max_steps,
                              jnp.int32),
        dt=f32(config.dt), u_max=f32(config.u_max), sigma=f32(config.sigma),
        xi=f32(config.xi), eps=f32(config.eps), goal_tol=f32(config.goal_tol),
        beta=f32(config.beta), collision_penalty=f32(config.collision_penalty),
        completion_bonus=f32(config.completion_bonus),
        unfinished_cost=f32(config.unfinished_cost),
        target_fade=f32(config.target_fade),
        # The neighbour model as two weights of the agent rows (see jcbf.model.cbf.agent_qp).
        neighbour_velocity_weight=f32(1.0 if config.neighbour_model == "velocity" else 0.0),
        agent_barrier_share=f32(1.0 if config.neighbour_model == "velocity" else 0.5),
        num_agents=n_pad, num_obstacles=m_pad, solver=config.solver, tables=spec,
        perturbed=reach > 0.0, draw_priorities=config.draw_priorities,
    )


def training_env_params(scenario: Scenario, config: ControllerConfig = ControllerConfig()
                        ) -> EnvParams:
    """:func:`make_env_params` for a trainer: a layout without obstacles gets one padding
    obstacle (far away, masked), because a checkpoint cannot store an empty array (orbax
    refuses zero-size arrays) and the runner state holds the obstacles."""
    return make_env_params(scenario, config,
                           num_obstacles=max(scenario.num_obstacles, 1))


def _layout_is_clear(starts, goals, obstacles, params: EnvParams) -> jax.Array:
    """True when no two real starts (or goals) overlap and none overlaps an obstacle."""
    r, ro = params.agent_radii, params.obstacle_radii
    am, om = params.agent_mask, params.obstacle_mask
    n = starts.shape[0]
    pair = am[:, None] & am[None, :] & ~jnp.eye(n, dtype=bool)
    with_obs = am[:, None] & om[None, :]
    clear = jnp.array(True)
    for pts in (starts, goals):
        d_aa = safe_norm(pairwise_offsets(pts, pts))
        d_ao = safe_norm(pairwise_offsets(pts, obstacles))
        clear &= jnp.all(jnp.where(pair, d_aa >= r[:, None] + r[None, :], True))
        clear &= jnp.all(jnp.where(with_obs, d_ao >= r[:, None] + ro[None, :], True))
    return clear


# fold_in stream of the priorities' draw, apart from the layout's (unchanged by it).
PRIORITY_STREAM = 0x9e10


def reset(key: jax.Array, params: EnvParams) -> EnvState:
    """Initial state: the base layout plus its seeded perturbation (no overlaps), and with
    ``params.draw_priorities`` every robot's priority, uniform in [0, 1) from a stream of
    its own (so the layout is that of the same key without priorities)."""
    state = _reset_layout(key, params)
    if params.draw_priorities:
        state = state.replace(priorities=jax.random.uniform(
            jax.random.fold_in(key, PRIORITY_STREAM), (params.num_agents,)))
    return state


def _reset_layout(key: jax.Array, params: EnvParams) -> EnvState:
    n, m = params.num_agents, params.num_obstacles
    if not params.perturbed:  # the base layout is the only one (validated when built)
        return _initial_state(params.starts, params.goals, params.obstacles, params)
    k_shift, k_start, k_goal, k_obs = jax.random.split(key, 4)
    c = NUM_LAYOUT_DRAWS
    uniform = lambda k, shape, half: half * jax.random.uniform(k, shape, minval=-1.0, maxval=1.0)
    shift = uniform(k_shift, (c, 1, 2), params.shift)
    starts = params.starts + shift + uniform(k_start, (c, n, 2), params.perturb)
    goals = params.goals + shift + uniform(k_goal, (c, n, 2), params.perturb)
    obstacles = params.obstacles + shift + uniform(k_obs, (c, m, 2), params.obstacle_perturb)
    # Padding stays exactly where make_env_params put it.
    starts = jnp.where(params.agent_mask[:, None], starts, params.starts)
    goals = jnp.where(params.agent_mask[:, None], goals, params.goals)
    obstacles = jnp.where(params.obstacle_mask[:, None], obstacles, params.obstacles)
    clear = jax.vmap(lambda s, g, o: _layout_is_clear(s, g, o, params))(starts, goals, obstacles)
    first = jnp.argmax(clear)
    any_clear = clear[first]
    pick = lambda draws, base: jnp.where(any_clear, draws[first], base)
    starts = pick(starts, params.starts)
    goals = pick(goals, params.goals)
    obstacles = pick(obstacles, params.obstacles)
    return _initial_state(starts, goals, obstacles, params)


def _initial_state(starts, goals, obstacles, params: EnvParams) -> EnvState:
    reached = _reached(starts, goals, params)
    return EnvState(
        positions=starts, velocities=jnp.zeros_like(starts), goals=goals, starts=starts,
        obstacles=obstacles, reached=reached, t=jnp.zeros((), jnp.int32),
        done=jnp.all(reached),
    )


def _reached(positions, goals, params: EnvParams) -> jax.Array:
    """[N] bool: within goal_tol of the goal; padding agents count as reached."""
    close = safe_norm(positions - goals) <= params.goal_tol
    return close | ~params.agent_mask


def in_collision(positions, obstacles, params: EnvParams,
                 tables: StepTables | None = None) -> jax.Array:
    """[N] bool: agent i overlaps another real agent or a real obstacle (padding never).
    With `tables` (this step's, from the positions before the step) only their entries
    are checked, O(N K); :func:`jcbf.model.tables.collision_check_complete` says where
    that is exact."""
    if tables is not None:
        c_a, c_o = pair_clearances(positions, obstacles, params, tables)
        return (jnp.any(c_a < 0.0, axis=1) | jnp.any(c_o < 0.0, axis=1)) & params.agent_mask
    n = positions.shape[0]
    r, ro = params.agent_radii, params.obstacle_radii
    am, om = params.agent_mask, params.obstacle_mask
    d_aa = safe_norm(pairwise_offsets(positions, positions))
    d_ao = safe_norm(pairwise_offsets(positions, obstacles))
    pair = am[:, None] & am[None, :] & ~jnp.eye(n, dtype=bool)
    hit_agent = jnp.any(pair & (d_aa < r[:, None] + r[None, :]), axis=1)
    hit_obstacle = jnp.any(am[:, None] & om[None, :] & (d_ao < r[:, None] + ro[None, :]),
                           axis=1)
    return hit_agent | hit_obstacle


def agent_reward(state: EnvState, u: jax.Array, feasible: jax.Array, collided: jax.Array,
                 params: EnvParams) -> jax.Array:
    """Paper eq. (reward) with DESIGN 1's sign, per agent [N]:
    ``r_i = (d_i - p_i)/||d_i - p_i|| . u_i - beta [QP of i not solved]`` minus the
    optional collision penalty (``collided`` [N]: overlapping after the step); 0 for an
    agent that had reached its goal. ``u`` [N, 2] is the applied control, i.e. the
    velocity it produces; ``feasible`` [N] bool."""
    to_goal = state.goals - state.positions
    direction = to_goal / jnp.maximum(safe_norm(to_goal), 1e-9)[:, None]
    nav = jnp.sum(direction * u, axis=-1)
    infeasible = ~feasible
    return jnp.where(~state.reached, nav - params.beta * infeasible
                     - params.collision_penalty * collided, 0.0)


def completion_shaping(reached_before: jax.Array, reached_after: jax.Array,
                       params: EnvParams) -> jax.Array:
    """The optional team-completion terms of the reward, per agent [N] (both 0 by
    default; ControllerConfig): ``- unfinished_cost`` for every real agent that starts the
    step away from its goal, and ``completion_bonus`` on the step the last agent reaches,
    split evenly over the agents reaching on that step, so that the team's reward gains
    exactly the bonus. reached_before / reached_after [N] bool (padding agents count as
    reached)."""
    active = ~reached_before & params.agent_mask
    arriving = reached_after & ~reached_before
    finished = jnp.all(reached_after) & ~jnp.all(reached_before)
    share = jnp.where(arriving, 1.0, 0.0) / jnp.maximum(jnp.sum(arriving), 1)
    return jnp.where(finished, params.completion_bonus * share, 0.0) \
        - params.unfinished_cost * active


def step(state: EnvState, cbf_params: jax.Array, params: EnvParams, sensed=None,
         tables: StepTables | None = None):
    """One control step for all agents.

    cbf_params: :class:`~jcbf.model.cbf_params.CBFParams` of every agent ([N] fields), or
    its gains [N, 4] (zeta_a, zeta_o, eta_a, eta_o). sensed: what each agent
    senses (:class:`jcbf.model.perception.Sensed`), which its QP uses; None, the true
    state. Dynamics, collisions and rewards always use the true state. tables: this
    step's neighbour tables, required when params are capped (computed once per step by
    :func:`jcbf.rollout.step.policy_step`, which every loop calls).
    Returns (state, reward [N], done [], info) with info = {"controls" [N, 2],
    "status" [N] int32, "feasible" [N] bool, "delta" [N], "collided" [N] bool (after
    the step), "truncated" [N] bool, "uncertified" [N] bool (capped QPs, see
    :class:`jcbf.model.controller.Controls`; False otherwise)}. Team reward is
    reward.sum().
    """
    controls = clf_cbf_controls(state, cbf_params, params, sensed, tables)
    u = controls.u
    positions = state.positions + params.dt * u  # paper eq. (linearsystemdynamics)
    collided = in_collision(positions, state.obstacles, params, tables)
    reward = agent_reward(state, u, controls.feasible, collided, params)

    reached = state.reached | _reached(positions, state.goals, params)
    reward = reward + completion_shaping(state.reached, reached, params)
    t = state.t + 1
    done = jnp.all(reached) | (t >= params.max_steps)
    new_state = state.replace(positions=positions, velocities=u, reached=reached, t=t,
                              done=done)
    info = {"controls": u, "status": controls.status, "feasible": controls.feasible,
            "delta": controls.delta, "collided": collided, "truncated": controls.truncated,
            "uncertified": controls.uncertified}
    return new_state, reward, done, info
