"""The GNN CBF-tuning policy, paper eq. (GNN): one round of message passing per agent.

::

    h_i = F_u( sum_j F_ma(e_ij) + sum_l F_mo(e_il) [, ego_i] )

with F_ma, F_mo, F_u MLPs shared by all agents, over the fixed-size edge arrays of
:func:`jcbf.policies.features.local_graph`, aggregated with ``jax.ops.segment_sum``
(static ``num_segments``). So the policy is decentralised (i's output depends on its
neighbours only), permutation equivariant (shared functions, sum aggregation) and
translation invariant (every feature is relative). Messages of masked edges are
multiplied by the mask, so they contribute exactly 0 despite the MLP biases; padding
agents get zero outputs (mean 0, value 0).

**Actor-critic.** Two separate GNN trunks of the same shape (no shared parameters, so the
value loss cannot disturb the policy features). Actor: the mean [N, 4] of a diagonal
Gaussian over the pre-squash variable z (last layer initialised at 1% of the LeCun-normal
scale, so the initial mean is ~0, i.e. zeta = 1, eta = 1.5; see
:mod:`jcbf.policies.distribution`) and a state-independent learned log_std [4] (the
top-level ``params["log_std"]``), initialised to ``init_log_std``.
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
from jcbf.policies.features import LocalGraph, local_graph

NUM_CBF_PARAMS = len(CBF_PARAM_NAMES)

_hidden_init = nn.initializers.lecun_normal()
# The actor head: 1% of LeCun scale, so the initial mean of z is ~0 (theta ~ (1, 1, 1.5, 1.5)).
_small_init = nn.initializers.variance_scaling(1e-4, "fan_in", "truncated_normal")


class MLP(nn.Module):
    """``layers`` Dense(hidden) + tanh layers."""

    hidden: int
    layers: int

    @nn.compact
    def __call__(self, x):
        for k in range(self.layers):
            x = nn.tanh(nn.Dense(self.hidden, kernel_init=_hidden_init, name=f"dense_{k}")(x))
        return x


class GNNTrunk(nn.Module):
    """One round of message passing: [N, hidden] node embeddings from a LocalGraph."""

    config: PolicyConfig

    @nn.compact
    def __call__(self, g: LocalGraph):
        c = self.config
        n = g.node_mask.shape[0]

        def aggregate(mlp_name, features, edges):
            messages = MLP(c.hidden, c.layers, name=mlp_name)(features)
            messages = messages * edges.mask[:, None].astype(messages.dtype)
            return jax.ops.segment_sum(messages, edges.receivers, num_segments=n)

        sum_a = aggregate("F_ma", g.agent_features, g.agent_edges)
        sum_o = aggregate("F_mo", g.obstacle_features, g.obstacle_edges)
        return MLP(c.hidden, c.layers, name="F_u")(jnp.concatenate([sum_a, sum_o, g.ego], -1))


@struct.dataclass
class PolicyOutput:
    """mean [N, 4] and log_std [N, 4] of the pre-squash Gaussian; value [N], each agent's
    value of its own return; team_value [], the value of the team's return."""

    mean: jax.Array
    log_std: jax.Array
    value: jax.Array
    team_value: jax.Array


class ActorCritic(nn.Module):
    """Separate actor and critic GNN trunks; see the module docstring."""

    config: PolicyConfig

    @nn.compact
    def __call__(self, g: LocalGraph) -> PolicyOutput:
        node = g.node_mask[:, None]
        h_actor = GNNTrunk(self.config, name="actor")(g)
        mean = nn.Dense(NUM_CBF_PARAMS, kernel_init=_small_init,
                        name="actor_mean")(h_actor)
        log_std = self.param("log_std", nn.initializers.constant(self.config.init_log_std),
                             (NUM_CBF_PARAMS,))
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
                            value=jnp.where(g.node_mask, value, 0.0), team_value=team_value)


def _placeholder_state(params: EnvParams) -> EnvState:
    """A state of the right shapes (the base layout at rest), for initialisation."""
    n = params.num_agents
    return EnvState(positions=params.starts, velocities=jnp.zeros_like(params.starts),
                    goals=params.goals, starts=params.starts, obstacles=params.obstacles,
                    reached=jnp.zeros(n, bool), t=jnp.zeros((), jnp.int32),
                    done=jnp.zeros((), bool))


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


def apply(net_params, state: EnvState, env_params: EnvParams,
          config: PolicyConfig = PolicyConfig(), sensed=None) -> PolicyOutput:
    """Policy and values for every agent of ONE environment (pure; vmap for batches).
    sensed: each agent's view (:class:`jcbf.model.perception.Sensed`; None: the true
    state)."""
    return apply_graph(net_params, local_graph(state, env_params, config, sensed), config)
