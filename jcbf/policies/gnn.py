"""The GNN CBF-tuning policy, paper eq. (GNN): one round of message passing per agent.

::

    h_i = F_u( AGG_j F_ma(e_ij) , AGG_l F_mo(e_il) [, ego_i] )

with F_ma, F_mo, F_u MLPs shared by all agents, over the fixed-size edge arrays of
:func:`jcbf.policies.features.local_graph`, aggregated per receiver with ``jax.ops``
segment reductions (static ``num_segments``). So the policy is decentralised (i's output
depends on its neighbours only), permutation equivariant (shared functions, aggregations
symmetric in a receiver's edges) and translation invariant (every feature is relative).
Messages of masked edges are multiplied by the mask (and get attention weight exactly 0),
so they contribute exactly 0 despite the MLP biases; padding agents get zero outputs
(mean 0, value 0).

**Aggregation** (``PolicyConfig.aggregation``; AGG above), over the *real* edges into i:

* ``"sum"`` (the paper's): ``sum_j m_ij``;
* ``"mean"``: ``sum_j m_ij / max(n_i, 1)``, n_i = i's number of real edges;
* ``"attention"``: ``sum_j a_ij m_ij`` with ``a_ij = softmax_j(w . m_ij)`` over i's real
  edges, a scalar logit per edge from a bias-free Dense on the edge's message (the message
  already sees the pair j -> i; a bias would cancel in the softmax). Its kernel starts at
  0, so an untrained attention trunk is the mean. A one-head form of the softmax attention
  over neighbours of graph attention networks (GAT, Velickovic et al. 2018).

An agent with no neighbour of a kind gets 0 from all three. Sum is what the paper
trains, but its scale grows with the number of neighbours: a policy trained where agents
see ~3 others meets sums several times larger when 16 are in range, far outside what F_u
was fitted on. Mean and attention give convex combinations of the messages (inside their
convex hull, so in the tanh range [-1, 1] whatever the density), so they transfer to
denser teams; mean treats all neighbours alike, attention can weight e.g. the nearest.
The mean and attention trunks have the sum's parameters, attention adds ``F_ma_attention``
and ``F_mo_attention``; sum's parameters and outputs are exactly the paper form's.

**Actor-critic.** Two separate GNN trunks of the same shape (no shared parameters, so the
value loss cannot disturb the policy features). Actor: the mean [N, 4] of a diagonal
Gaussian over the pre-squash variable z (last layer initialised at 1% of the LeCun-normal
scale, so the initial mean is ~0, i.e. zeta = 1, eta = 1.5; see
:mod:`jcbf.policies.distribution`) and a state-independent learned log_std [4] (the
top-level ``params["log_std"]``), initialised to ``init_log_std``; with
``state_dependent_std`` (issue 24) plus a per-agent offset from the actor's features
(``actor_log_std``, zero at initialisation, bounded by +-STD_OFFSET_BOUND).
Critics (training only; the actor is all that runs on a robot): the critic trunk gives
every agent a value of *its own* return from its own local view, ``value [N]`` (the
``individual`` objective); pooled over the real agents, the same embeddings give
``team_value []``, the value of the *team's* return from the whole team's state (the
``team`` objective, the paper's eq. expectedDiscounted). A critic may be centralised
because it is only used to compute advantages during training; the actor must stay
decentralised because it is what each robot runs on what it senses. Hidden layers are LeCun-normal
initialised Dense + tanh (the usual PPO choice; bounded messages keep the sums over
neighbours of moderate size).
"""

from __future__ import annotations

import flax.linen as nn
import jax
import jax.numpy as jnp
from flax import struct

from jcbf.common.arrays import masked_mean
from jcbf.config import CBF_PARAM_NAMES, PolicyConfig
from jcbf.model.env import EnvParams, EnvState
from jcbf.model.graph import Edges
from jcbf.policies.features import LocalGraph, local_graph
from jcbf.policies.layers import MLP
from jcbf.policies.layers import hidden_init as _hidden_init
from jcbf.policies.layers import small_init as _small_init
from jcbf.policies.outputs import action_size
from jcbf.policies.shares import ShareLogits

NUM_CBF_PARAMS = len(CBF_PARAM_NAMES)
# The state-dependent log-std offset lies in (-STD_OFFSET_BOUND, STD_OFFSET_BOUND).
STD_OFFSET_BOUND = 2.0

def mean_aggregate(messages: jax.Array, edges: Edges, n: int) -> jax.Array:
    """[N, H]: each receiver's mean of its real edges' messages [E, H] (already zero on
    masked edges); 0 for a receiver without real edges."""
    count = jax.ops.segment_sum(edges.mask.astype(messages.dtype), edges.receivers,
                                num_segments=n)
    total = jax.ops.segment_sum(messages, edges.receivers, num_segments=n)
    return total / jnp.maximum(count, 1.0)[:, None]


def attention_weights(logits: jax.Array, edges: Edges, n: int) -> jax.Array:
    """[E]: softmax of logits [E] over each receiver's real edges; exactly 0 on masked
    edges, so a receiver without real edges has all weights 0 (no 0/0, no NaN gradient)."""
    mask = edges.mask
    # Shift by the receiver's largest real logit, so exp never overflows. An empty
    # segment's max is -inf; use 0 there (its edges are all masked anyway). The shift
    # cancels in the softmax, so no gradient needs to flow through it.
    top = jax.ops.segment_max(jnp.where(mask, logits, -jnp.inf), edges.receivers,
                              num_segments=n)
    top = jax.lax.stop_gradient(jnp.where(jnp.isfinite(top), top, 0.0))
    # Double where: a masked edge's shifted logit may be large (its receiver's real logits
    # are smaller), and exp(inf) in the unused branch would give 0 * inf = NaN gradients.
    shifted = jnp.where(mask, logits - top[edges.receivers], 0.0)
    w = jnp.where(mask, jnp.exp(shifted), 0.0)
    total = jax.ops.segment_sum(w, edges.receivers, num_segments=n)
    # total >= 1 for a receiver with a real edge (its top edge has exp(0) = 1).
    return w / jnp.where(total > 0, total, 1.0)[edges.receivers]


def attention_aggregate(messages: jax.Array, logits: jax.Array, edges: Edges,
                        n: int) -> jax.Array:
    """[N, H]: each receiver's attention-weighted sum of its real edges' messages [E, H],
    weights :func:`attention_weights` of logits [E]; 0 for a receiver without real edges."""
    w = attention_weights(logits, edges, n)
    return jax.ops.segment_sum(w[:, None] * messages, edges.receivers, num_segments=n)


class GNNTrunk(nn.Module):
    """One round of message passing: [N, hidden] node embeddings from a LocalGraph, with
    the config's aggregation (module docstring)."""

    config: PolicyConfig

    @nn.compact
    def __call__(self, g: LocalGraph):
        c = self.config
        n = g.node_mask.shape[0]

        def aggregate(mlp_name, features, edges):
            messages = MLP(c.hidden, c.layers, name=mlp_name)(features)
            messages = messages * edges.mask[:, None].astype(messages.dtype)
            if c.aggregation == "sum":
                return jax.ops.segment_sum(messages, edges.receivers, num_segments=n)
            if c.aggregation == "mean":
                return mean_aggregate(messages, edges, n)
            logits = nn.Dense(1, use_bias=False, kernel_init=nn.initializers.zeros,
                              name=f"{mlp_name}_attention")(messages)[:, 0]
            return attention_aggregate(messages, logits, edges, n)

        agg_a = aggregate("F_ma", g.agent_features, g.agent_edges)
        agg_o = aggregate("F_mo", g.obstacle_features, g.obstacle_edges)
        return MLP(c.hidden, c.layers, name="F_u")(jnp.concatenate([agg_a, agg_o, g.ego], -1))


@struct.dataclass
class PolicyOutput:
    """mean [N, A] and log_std [N, A] of the pre-squash Gaussian (A = 4 gains, plus the
    outputs beyond them, :func:`jcbf.policies.outputs.action_size`); value [N], each
    agent's value of its own return; team_value [], the value of the team's return;
    pair_logits [R, N] (only with the "share" output, else None): l_ij of receiver i's
    edge from agent j (:mod:`jcbf.policies.shares`), -inf off the neighbourhood."""

    mean: jax.Array
    log_std: jax.Array
    value: jax.Array
    team_value: jax.Array
    pair_logits: jax.Array | None = None


class ActorCritic(nn.Module):
    """Separate actor and critic GNN trunks; see the module docstring."""

    config: PolicyConfig

    @nn.compact
    def __call__(self, g: LocalGraph) -> PolicyOutput:
        node = g.node_mask[:, None]
        h_actor = GNNTrunk(self.config, name="actor")(g)
        size = action_size(self.config)
        mean = nn.Dense(size, kernel_init=_small_init, name="actor_mean")(h_actor)
        log_std = self.param("log_std", nn.initializers.constant(self.config.init_log_std),
                             (size,))
        if self.config.state_dependent_std:
            # A per-agent offset from the actor's features (zero at initialisation), bounded
            # so that the std stays within a factor e^2 of the learned base.
            offset = nn.Dense(size, kernel_init=nn.initializers.zeros,
                              name="actor_log_std")(h_actor)
            log_std = log_std + STD_OFFSET_BOUND * jnp.tanh(offset / STD_OFFSET_BOUND)
        h_critic = GNNTrunk(self.config, name="critic")(g)
        value = nn.Dense(1, kernel_init=_hidden_init,
                         name="critic_value")(h_critic)[:, 0]
        # The team critic (training only): the critic trunk's embeddings pooled over the
        # real agents, so it values the whole team's state; the actor never sees it.
        pooled = masked_mean(h_critic, node, axis=0)
        team_value = nn.Dense(1, kernel_init=_hidden_init, name="team_value")(
            nn.tanh(nn.Dense(self.config.hidden, kernel_init=_hidden_init,
                             name="team_hidden")(pooled)))[0]
        return PolicyOutput(mean=jnp.where(node, mean, 0.0),
                            log_std=jnp.broadcast_to(log_std, mean.shape),
                            value=jnp.where(g.node_mask, value, 0.0), team_value=team_value,
                            pair_logits=_pair_logits(self.config, g))


def _pair_logits(config: PolicyConfig, g: LocalGraph, variables=None):
    """[R, N] share logits of the all-pairs agent edges (e = i N + j), or None without
    the "share" output; inside a module (variables None) or from `variables`."""
    if "share" not in config.outputs:
        return None
    module = ShareLogits(config, name=None if variables is not None else "share")
    if variables is None:
        logits = module(g.agent_features, g.agent_edges.mask)
    else:
        logits = module.apply({"params": variables}, g.agent_features, g.agent_edges.mask)
    r = g.node_mask.shape[0]
    return logits.reshape(r, -1)


def _placeholder_state(params: EnvParams) -> EnvState:
    """A state of the right shapes (the base layout at rest), for initialisation."""
    n = params.num_agents
    return EnvState(positions=params.starts, velocities=jnp.zeros_like(params.starts),
                    goals=params.goals, starts=params.starts, obstacles=params.obstacles,
                    reached=jnp.zeros(n, bool), t=jnp.zeros((), jnp.int32),
                    done=jnp.zeros((), bool), priorities=jnp.zeros(n))


def init(key: jax.Array, env_params: EnvParams, config: PolicyConfig = PolicyConfig()):
    """Network parameters (a flax variables dict) for environments shaped like env_params."""
    # Only the shapes of the graph matter: lazy_init traces the forward pass abstractly
    # and runs just the initialisers (no eager forward pass, far fewer small compiles).
    g = jax.eval_shape(lambda p: local_graph(_placeholder_state(p), p, config), env_params)
    return ActorCritic(config).lazy_init(key, g)


def apply_graph(net_params, graph: LocalGraph,
                config: PolicyConfig = PolicyConfig()) -> PolicyOutput:
    """Policy and values of ONE environment from its local graph (pure; vmap for batches).
    Training stores the graphs of its rollout and calls this, so that the loss does not
    rebuild any neighbourhood."""
    return ActorCritic(config).apply(net_params, graph)


def actor_pair_logits(net_params, graph: LocalGraph, config: PolicyConfig) -> jax.Array | None:
    """pair_logits of :func:`apply_graph` from the share network alone (None without
    the "share" output)."""
    if "share" not in config.outputs:
        return None
    return _pair_logits(config, graph, net_params["params"]["share"])


def actor_mean(net_params, graph: LocalGraph,
               config: PolicyConfig = PolicyConfig()) -> jax.Array:
    """mean [N, 4] of :func:`apply_graph` (bit for bit), from the actor's parameters
    alone: neither the critic trunk nor the std head runs. What a robot needs (the mean
    action), at half the network's cost."""
    variables = net_params["params"]
    h = GNNTrunk(config).apply({"params": variables["actor"]}, graph)
    mean = nn.Dense(action_size(config)).apply({"params": variables["actor_mean"]}, h)
    return jnp.where(graph.node_mask[:, None], mean, 0.0)


def apply(net_params, state: EnvState, env_params: EnvParams,
          config: PolicyConfig = PolicyConfig(), sensed=None, tables=None) -> PolicyOutput:
    """Policy and values for every agent of ONE environment (pure; vmap for batches).
    sensed: each agent's view (:class:`jcbf.model.perception.Sensed`; None: the true
    state); tables: a capped environment's step tables (:func:`local_graph`)."""
    return apply_graph(net_params, local_graph(state, env_params, config, sensed, tables),
                       config)
