"""The per-robot controller as a pure, jittable function of padded arrays, for ONE robot.

A robot's padded observation (:class:`PaddedObservation`: itself, C neighbour slots, Co
obstacle slots, masks) is read as a small environment of 1 + C agents and Co obstacles
in which agent 0 is the robot (:func:`local_env`). Then the library's own functions
compute what the batched environment computes for an agent: the policy's CBF parameters
(:class:`jcbf.policies.FixedCBF`, or :class:`jcbf.policies.OnlineCBF` with
``deterministic=True``, i.e. the mean), then
:func:`jcbf.model.controller.first_agent_controls`, the batched controller restricted to
agent 0 (neighbourhoods within sigma by :mod:`jcbf.model.graph`, the rows of
:func:`jcbf.model.cbf.agent_qp`, the configured solver, u = 0 when reached or not
solved): the robot's command. Nothing is re-implemented
here, so there is one function per paper equation, as everywhere else.

Why this is what the batched environment computes for agent i: everything agent i
computes depends only on itself and its neighbours within sigma, bit for bit (README,
Layout; ``tests/test_controller.py``, ``tests/test_policy.py``), and the local
environment holds exactly those, with the velocity neighbour model's v_j = the
neighbours' last velocities. Only the robot's own work is done: its graph alone (its C
agent and Co obstacle edges, ``local_graph(..., num_receivers=1)``, not the (C + 1)^2 of
the whole local environment), the actor alone (:func:`jcbf.policies.gnn.actor_mean`; no
critic), and its own QP. ``tests/test_robot.py`` checks the equivalence against the
batched environment to 1e-6.

**One buffer in, one out.** A robot calls the controller once per control step, so the
cost of a call is dominated by fixed per-call work: argument handling and host/device
transfers, one per array. :func:`pack_observation` lays a PaddedObservation out as one
float32 vector (:func:`input_layout`) and :func:`pack_output` the RobotOutput as another
(:data:`OUTPUT_LAYOUT`), so that :func:`packed_command` is one call with one transfer in
and one out; :class:`jcbf.robot.RobotController` and the exported artifact both call it.

:func:`agent_views` goes the other way, from an environment state to every agent's
padded observation, so that ``jax.vmap`` of a command function over it is the batched
controller again.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from jcbf.config import ControllerConfig, PolicyConfig
from jcbf.model import env
from jcbf.model.cbf_params import RECORD_OUTPUTS, as_cbf_params
from jcbf.model.controller import first_agent_controls
from jcbf.policies import FixedCBF
from jcbf.policies.features import local_graph
from jcbf.policies.gnn import actor_mean, actor_pair_logits
from jcbf.policies.outputs import cbf_params_from_z
from jcbf.scenarios import Scenario

# The policies' key argument; neither FixedCBF nor a deterministic OnlineCBF reads it.
_UNUSED_KEY = np.zeros(2, np.uint32)


@struct.dataclass
class PaddedObservation:
    """One robot's observation in fixed shapes (float32), C neighbour and Co obstacle slots.

    position, velocity, goal [2]; radius []; neighbour_positions, neighbour_velocities
    [C, 2]; neighbour_radii [C]; neighbour_mask [C] bool (False = empty slot);
    obstacle_centres [Co, 2]; obstacle_radii [Co]; obstacle_mask [Co] bool. Occupied slots
    beyond sigma are allowed: the sigma rule of :mod:`jcbf.model.graph` masks them, as
    the environment does.
    """

    position: jax.Array
    velocity: jax.Array
    goal: jax.Array
    radius: jax.Array
    neighbour_positions: jax.Array
    neighbour_velocities: jax.Array
    neighbour_radii: jax.Array
    neighbour_mask: jax.Array
    obstacle_centres: jax.Array
    obstacle_radii: jax.Array
    obstacle_mask: jax.Array

    @property
    def max_neighbours(self) -> int:
        return self.neighbour_mask.shape[-1]

    @property
    def max_obstacles(self) -> int:
        return self.obstacle_mask.shape[-1]


@struct.dataclass
class RobotOutput:
    """What one robot computes: u [2] (m/s, applied), cbf_params [4] (zeta_a, zeta_o,
    eta_a, eta_o), status [] int32 (jcbf.model.qp codes, SOLVED when reached, as the
    env's ``info["status"]``), delta [] (the QP's slack, 0 unless moving), reached [] bool
    (within goal_tol of the goal); extras: the policy's declared outputs beyond the gains
    (:mod:`jcbf.policies.outputs`), key -> [] (``radius_margins``, m), [2]
    (``clf_offsets``, m) or, per edge, [K] (``pair_shares``, one per neighbour slot)."""

    u: jax.Array
    cbf_params: jax.Array
    status: jax.Array
    delta: jax.Array
    reached: jax.Array
    extras: dict = struct.field(default_factory=dict)


def local_params(config: ControllerConfig, max_neighbours: int, max_obstacles: int
                 ) -> env.EnvParams:
    """The template EnvParams of a robot's local environment: 1 + max_neighbours agents,
    max_obstacles obstacles, the constants (and neighbour model, solver) of `config`.

    Built by :func:`jcbf.model.env.make_env_params` from a one-agent layout padded to
    those sizes, so that the constants are exactly the environment's. Its layout arrays
    (radii, masks, positions) are placeholders that :func:`local_env` replaces.
    """
    robot_only = Scenario(name="robot", starts=np.zeros((1, 2)), goals=np.zeros((1, 2)),
                          obstacles=np.zeros((0, 2)), agent_radii=np.full(1, 0.15),
                          obstacle_radii=np.zeros(0), max_steps=1)
    return env.make_env_params(robot_only, config, num_agents=1 + max_neighbours,
                               num_obstacles=max_obstacles)


def local_env(obs: PaddedObservation, base: env.EnvParams
              ) -> tuple[env.EnvState, env.EnvParams]:
    """The robot's observation as an environment (state, params) in which agent 0 is the
    robot and agent 1 + k the neighbour slot k. `base`: :func:`local_params` of the same
    sizes. Neighbours' goals are set at their positions (their own commands are unused)."""
    positions = jnp.concatenate([obs.position[None], obs.neighbour_positions])
    velocities = jnp.concatenate([obs.velocity[None], obs.neighbour_velocities])
    goals = jnp.concatenate([obs.goal[None], obs.neighbour_positions])
    radii = jnp.concatenate([obs.radius[None], obs.neighbour_radii])
    agent_mask = jnp.concatenate([jnp.ones(1, bool), obs.neighbour_mask])
    params = base.replace(starts=positions, goals=goals, obstacles=obs.obstacle_centres,
                          agent_radii=radii, obstacle_radii=obs.obstacle_radii,
                          agent_mask=agent_mask, obstacle_mask=obs.obstacle_mask)
    # The env's reached rule (sticky in the env, but an agent that reached stays put, so
    # within goal_tol now is the same thing in every state an episode can reach).
    reached = env._reached(positions, goals, params)
    state = env.EnvState(positions=positions, velocities=velocities, goals=goals,
                         starts=positions, obstacles=obs.obstacle_centres, reached=reached,
                         t=jnp.zeros((), jnp.int32), done=jnp.zeros((), bool))
    return state, params


def command(own_params_of, obs: PaddedObservation, base: env.EnvParams) -> RobotOutput:
    """The robot's command, with ``own_params_of(state, params)``, the robot's CBF
    parameters in its local environment (state, params): gains [4] or a CBFParams of
    one agent (scalar fields and extras)."""
    state, params = local_env(obs, base)
    own = as_cbf_params(own_params_of(state, params))
    # Each agent's QP reads only its own parameters (jcbf.model.cbf.agent_qp), and only
    # agent 0's is solved: the others' rows get the robot's as placeholders.
    n = params.num_agents
    theta = jax.tree.map(lambda x: jnp.broadcast_to(jnp.asarray(x, jnp.float32),
                                                    (n, *jnp.shape(x))), own)
    controls = first_agent_controls(state, theta, params)
    return RobotOutput(u=controls.u[0], cbf_params=theta.to_array()[0],
                       status=controls.status[0], delta=controls.delta[0],
                       reached=state.reached[0],
                       extras={key: _robot_value(key, value[0])
                               for key, value in theta.extras.items()})


def _robot_value(key: str, value: jax.Array) -> jax.Array:
    """The robot's own value of an output: a per-edge one without its own column (slot
    0 of the local environment is the robot itself), so [K], one per neighbour slot."""
    return value[1:] if RECORD_OUTPUTS[key][0] == "edge" else value


def robot_output_shapes(fields, max_neighbours: int) -> tuple[tuple[str, tuple], ...]:
    """(key, shape) of each declared output (OutputField) in a robot's command: per-agent
    outputs keep their shape, per-edge ones are [K] (one per neighbour slot)."""
    return tuple((f.key, (max_neighbours, *f.shape) if f.per == "edge" else tuple(f.shape))
                 for f in fields)


def fixed_command(cbf_params: jax.Array, obs: PaddedObservation, base: env.EnvParams
                  ) -> RobotOutput:
    """The command under a fixed CBF, cbf_params [4] (pure; jit or vmap it)."""
    fixed = FixedCBF(jnp.asarray(cbf_params, jnp.float32))
    return command(lambda state, params: fixed(_UNUSED_KEY, state)[0], obs, base)


def online_command(net_params, obs: PaddedObservation, base: env.EnvParams,
                   config: PolicyConfig = PolicyConfig()) -> RobotOutput:
    """The command under the GNN policy's mean CBF parameters (pure; jit it with `config`
    static, or vmap it): the actor on the robot's own graph (module docstring)."""
    def own_params(state, params):
        graph = local_graph(state, params, config, num_receivers=1)
        return jax.tree.map(lambda x: x[0], cbf_params_from_z(
            actor_mean(net_params, graph, config), config,
            actor_pair_logits(net_params, graph, config)))
    return command(own_params, obs, base)


jit_fixed_command = jax.jit(fixed_command)
jit_online_command = jax.jit(online_command, static_argnames="config")


# ---- one buffer in, one out --------------------------------------------------------

def input_layout(max_neighbours: int, max_obstacles: int
                 ) -> tuple[tuple[str, int, tuple[int, ...]], ...]:
    """(field, offset, shape) of each PaddedObservation field in the packed float32
    input, in field order; masks are stored as 1.0 (occupied) / 0.0 (empty)."""
    k, m = max_neighbours, max_obstacles
    shapes = (("position", (2,)), ("velocity", (2,)), ("goal", (2,)), ("radius", ()),
              ("neighbour_positions", (k, 2)), ("neighbour_velocities", (k, 2)),
              ("neighbour_radii", (k,)), ("neighbour_mask", (k,)),
              ("obstacle_centres", (m, 2)), ("obstacle_radii", (m,)),
              ("obstacle_mask", (m,)))
    layout, offset = [], 0
    for name, shape in shapes:
        layout.append((name, offset, shape))
        offset += int(np.prod(shape, dtype=int))
    return tuple(layout)


def input_size(max_neighbours: int, max_obstacles: int) -> int:
    """Length of the packed input: 7 + 6 K + 4 M."""
    name, offset, shape = input_layout(max_neighbours, max_obstacles)[-1]
    return offset + int(np.prod(shape, dtype=int))


# (field, offset, shape) of the packed float32 output; status and reached are exact
# small integers in float32 (status codes < 2^24, reached 0 or 1). A policy's declared
# per-agent outputs (:func:`output_layout`) follow, each flattened, in sorted-key order.
OUTPUT_LAYOUT = (("u", 0, (2,)), ("cbf_params", 2, (4,)), ("status", 6, ()),
                 ("delta", 7, ()), ("reached", 8, ()))
OUTPUT_SIZE = 9


def output_layout(extras=()) -> tuple:
    """:data:`OUTPUT_LAYOUT` and then each declared output, in the order given: `extras`
    are (key, shape) pairs (:func:`robot_output_shapes`, e.g. ``("clf_offsets", (2,))``)."""
    layout, offset = list(OUTPUT_LAYOUT), OUTPUT_SIZE
    for key, shape in extras:
        layout.append((key, offset, tuple(shape)))
        offset += int(np.prod(shape, dtype=int))
    return tuple(layout)


def output_size(extras=()) -> int:
    """Length of the packed output: 9 plus the sizes of the declared (key, shape)
    outputs."""
    return OUTPUT_SIZE + sum(int(np.prod(shape, dtype=int)) for _, shape in extras)


def pack_observation(obs: PaddedObservation, xp=np) -> jax.Array:
    """[7 + 6K + 4M] float32: `obs` in :func:`input_layout` order (xp: numpy or jnp)."""
    parts = [xp.asarray(getattr(obs, name), xp.float32).reshape(-1)
             for name, _, _ in input_layout(obs.max_neighbours, obs.max_obstacles)]
    return xp.concatenate(parts)


def unpack_observation(flat: jax.Array, max_neighbours: int, max_obstacles: int,
                       xp=jnp) -> PaddedObservation:
    """The PaddedObservation of a packed input [7 + 6K + 4M] (xp: jnp or numpy)."""
    fields = {}
    for name, offset, shape in input_layout(max_neighbours, max_obstacles):
        size = int(np.prod(shape, dtype=int))
        value = flat[offset:offset + size].reshape(shape)
        fields[name] = value > 0.5 if name.endswith("_mask") else value
    return PaddedObservation(**fields)


def pack_output(out: RobotOutput) -> jax.Array:
    """[9 + X] float32: u, cbf_params, status, delta, reached, then the extras in
    their (sorted-key) order, each flattened (:func:`output_layout`)."""
    scalars = [out.status, out.delta, out.reached]
    extras = [jnp.ravel(jnp.asarray(out.extras[key])).astype(jnp.float32)
              for key in sorted(out.extras)]
    return jnp.concatenate([out.u.astype(jnp.float32), out.cbf_params.astype(jnp.float32),
                            jnp.stack([jnp.asarray(x).astype(jnp.float32)
                                       for x in scalars]), *extras])


def unpack_output(flat, extras=()) -> dict[str, Any]:
    """Host numpy fields of a packed output [9 + X]: u [2], cbf_params [4], status (int),
    delta (float), reached (bool), extras {key: float, or a list for a vector output}
    (`extras`: (key, shape) pairs, as :func:`output_layout`; packed in sorted-key order)."""
    flat = np.asarray(flat)
    values = {}
    for key, offset, shape in output_layout(sorted(extras))[len(OUTPUT_LAYOUT):]:
        value = flat[offset:offset + int(np.prod(shape, dtype=int))]
        values[key] = float(value[0]) if shape == () else value.reshape(shape).tolist()
    return {"u": flat[0:2], "cbf_params": flat[2:6], "status": int(flat[6]),
            "delta": float(flat[7]), "reached": bool(flat[8] > 0.5), "extras": values}


def packed_command(command_fn, flat: jax.Array, base: env.EnvParams) -> jax.Array:
    """``command_fn(obs, base) -> RobotOutput`` on a packed input, packed output [9];
    the sizes K, M are read from `base` (static)."""
    obs = unpack_observation(flat, base.num_agents - 1, base.num_obstacles)
    return pack_output(command_fn(obs, base))


def agent_views(state: env.EnvState, params: env.EnvParams) -> PaddedObservation:
    """Every agent's padded observation in an environment state, leading axis N, with
    C = N - 1 neighbour slots (all other agents, masked where padding) and Co = M
    obstacle slots: ``jax.vmap(lambda o: fixed_command(theta, o, local_params(config, N -
    1, M)))(agent_views(state, params))`` is the batched controller for the real agents
    of any state whose ``reached`` flags are the goal_tol rule's."""
    n = params.num_agents
    others = np.array([[j for j in range(n) if j != i] for i in range(n)], np.int32)
    others = others.reshape(n, n - 1)
    tile = lambda x: jnp.broadcast_to(x, (n, *x.shape))
    return PaddedObservation(
        position=state.positions, velocity=state.velocities, goal=state.goals,
        radius=params.agent_radii, neighbour_positions=state.positions[others],
        neighbour_velocities=state.velocities[others],
        neighbour_radii=params.agent_radii[others],
        neighbour_mask=params.agent_mask[others],
        obstacle_centres=tile(state.obstacles), obstacle_radii=tile(params.obstacle_radii),
        obstacle_mask=tile(params.obstacle_mask))
