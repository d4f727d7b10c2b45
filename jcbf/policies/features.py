"""The GNN's input: every agent's local graph, with relative features (DESIGN 5).

Each agent i sees only edges j -> i from neighbouring agents and l -> i from neighbouring
obstacles (within sigma, :mod:`jcbf.model.graph`).

**Features** (lengths in units of sigma, velocities in units of u_max, so that all are O(1);
this rescaling by constants keeps every invariance):

* agent edge j -> i: ``p_j - p_i`` (2), ``v_j - v_i`` (2); rich variant adds the distance
  ``||p_j - p_i||`` and the clearance ``||p_j - p_i|| - R_i - R_j`` (6 in all, else 4);
* obstacle edge l -> i: ``o_l - p_i`` (2); rich adds the distance and the clearance
  ``||o_l - p_i|| - R_i - R_l`` (4 in all, else 2);
* ego (rich only): ``d_i - p_i`` (2), ``||d_i - p_i||`` (1), ``v_i`` (2) (5, else 0);
* with ``PolicyConfig.priority_input``, each agent edge also carries ``prio_j - prio_i``
  (1), the priorities the robots drew at reset and broadcast (tie-breaking, issue 24).

``PolicyConfig(ego_features=False)`` is the paper-exact variant: the messages see only
``x_j - x_i`` and ``o_l - p_i``, and F_u sees only the two aggregated messages.

Masked edges (non-neighbours, self-pairs, padding 1e3 m away) have their features zeroed
with ``jnp.where`` before any MLP, so that they carry nothing (:mod:`jcbf.policies.gnn`
also multiplies their messages by the mask). Padding agents get zero ego features.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from jcbf.common.arrays import safe_norm
from jcbf.common.errors import InputError
from jcbf.config import PolicyConfig, refuse_second_cap
from jcbf.model import graph
from jcbf.model.env import EnvParams, EnvState
from jcbf.model.perception import Sensed
from jcbf.model.tables import gatherable_obstacles


@struct.dataclass
class LocalGraph:
    """Every agent's local view, for ONE environment.

    agent_features [Ea, Fa] (edge j -> i), obstacle_features [Eo, Fo] (edge l -> i), zero
    on masked edges; agent_edges, obstacle_edges: the :class:`jcbf.model.graph.Edges`;
    ego [N, F_ego] (F_ego = 0 in the paper-exact variant), zero for padding agents;
    node_mask [N] bool (False = padding agent). Sizes: see PolicyConfig.feature_sizes.
    """

    agent_features: jax.Array
    obstacle_features: jax.Array
    agent_edges: graph.Edges
    obstacle_edges: graph.Edges
    ego: jax.Array
    node_mask: jax.Array


def local_graph(state: EnvState, params: EnvParams, config: PolicyConfig,
                sensed: Sensed | None = None, tables=None,
                num_receivers: int | None = None) -> LocalGraph:
    """The local graph of every agent: relative features on edges within sigma.

    sensed: what each agent senses (:mod:`jcbf.model.perception`): its edges and
    features come from its own view; None reads the true state. Ego features are the
    agent's own state, always exact. tables: this step's
    :class:`jcbf.model.tables.StepTables` of a capped environment; the edges are then
    the tables' (N K_a and N K_o of them, the QP's neighbours), not recomputed; a
    config that also sets ``max_*_neighbours`` (a second cap) is refused.
    num_receivers (static, true state only): the graph of the first R agents alone, their
    edges, ego [R, F_ego] and node_mask [R]; the policy's outputs for them are those of
    the whole graph (one round of message passing reads only the edges into a receiver).
    One robot's controller uses R = 1: K edges, not (K + 1)^2.
    """
    if num_receivers is not None and (tables is not None or sensed is not None):
        raise InputError("local_graph: num_receivers reads the true state of an uncapped "
                         "environment; it takes neither tables nor a perception model")
    if tables is not None and sensed is not None:
        raise InputError("local_graph: tables (capped QP rows) read the true state; a "
                         "perception model is not supported with them")
    if tables is not None:
        refuse_second_cap(config)
    p, v = state.positions, state.velocities
    r, ro = params.agent_radii, params.obstacle_radii
    mask = params.agent_mask
    length = 1.0 / params.sigma
    speed = 1.0 / params.u_max

    if tables is not None:
        ea = graph.table_edges(tables.agents)
        eo = graph.table_edges(tables.obstacles)
        obstacles, ro = gatherable_obstacles(state.obstacles, ro)  # M = 0: a dummy
        seen_p = lambda i, j: p[j]
        seen_v = lambda i, j: v[j]
        seen_o = lambda i, m: obstacles[m]
    elif sensed is None:
        ea = graph.agent_edges(p, mask, params.sigma, config.max_agent_neighbours,
                               num_receivers)
        eo = graph.obstacle_edges(p, mask, state.obstacles, ro, params.obstacle_mask,
                                  params.sigma, config.max_obstacle_neighbours,
                                  num_receivers)
        seen_p = lambda i, j: p[j]
        seen_v = lambda i, j: v[j]
        seen_o = lambda i, m: state.obstacles[m]
    else:
        ea = graph.sensed_agent_edges(p, sensed.positions, mask, params.sigma,
                                      config.max_agent_neighbours)
        eo = graph.sensed_obstacle_edges(p, mask, sensed.obstacles, ro, params.obstacle_mask,
                                         params.sigma, config.max_obstacle_neighbours)
        seen_p = lambda i, j: sensed.positions[i, j]
        seen_v = lambda i, j: sensed.velocities[i, j]
        seen_o = lambda i, m: sensed.obstacles[i, m]

    i, j = ea.receivers, ea.senders
    rel_p = seen_p(i, j) - p[i]
    parts = [rel_p * length, (seen_v(i, j) - v[i]) * speed]
    if config.ego_features:
        dist = safe_norm(rel_p)
        parts += [dist[:, None] * length, (dist - r[i] - r[j])[:, None] * length]
    if config.priority_input:
        if state.priorities is None:
            raise InputError("local_graph: the policy reads priorities "
                             "(PolicyConfig.priority_input) but the state has none: set "
                             "ControllerConfig.draw_priorities")
        parts.append((state.priorities[j] - state.priorities[i])[:, None])
    agent_features = jnp.where(ea.mask[:, None], jnp.concatenate(parts, axis=-1), 0.0)

    i, m = eo.receivers, eo.senders
    rel_o = seen_o(i, m) - p[i]
    parts = [rel_o * length]
    if config.ego_features:
        dist = safe_norm(rel_o)
        parts += [dist[:, None] * length, (dist - r[i] - ro[m])[:, None] * length]
    obstacle_features = jnp.where(eo.mask[:, None], jnp.concatenate(parts, axis=-1), 0.0)

    r = p.shape[0] if num_receivers is None else num_receivers
    if config.ego_features:
        to_goal = state.goals[:r] - p[:r]
        ego = jnp.concatenate([to_goal * length, safe_norm(to_goal)[:, None] * length,
                               v[:r] * speed], axis=-1)
        ego = jnp.where(mask[:r, None], ego, 0.0)
    else:
        ego = jnp.zeros((r, 0), p.dtype)
    return LocalGraph(agent_features=agent_features, obstacle_features=obstacle_features,
                      agent_edges=ea, obstacle_edges=eo, ego=ego, node_mask=mask[:r])
