"""The GNN CBF-tuning policy (paper eq. GNN, DESIGN 5) and its distribution over CBF params.

Each agent i sees only its local graph: edges j -> i from neighbouring agents and l -> i from
neighbouring obstacles (within sigma, :mod:`jcbf.model.graph`). One round of message passing::

    h_i = F_u( sum_j F_ma(e_ij) + sum_l F_mo(e_il) [, ego_i] )

with F_ma, F_mo, F_u MLPs shared by all agents, so the policy is decentralised (i's output
depends on its neighbours only), permutation equivariant (shared functions, sum
aggregation) and translation invariant (every feature is relative).

**Features** (lengths in units of sigma, velocities in units of u_max, so that all are O(1);
this rescaling by constants keeps every invariance):

* agent edge j -> i: ``p_j - p_i`` (2), ``v_j - v_i`` (2); rich variant adds the distance
  ``||p_j - p_i||`` and the clearance ``||p_j - p_i|| - R_i - R_j`` (6 in all, else 4);
* obstacle edge l -> i: ``o_l - p_i`` (2); rich adds the distance and the clearance
  ``||o_l - p_i|| - R_i - R_l`` (4 in all, else 2);
* ego (rich only): ``d_i - p_i`` (2), ``||d_i - p_i||`` (1), ``v_i`` (2) (5, else 0).

``PolicyConfig(ego_features=False)`` is the paper-exact variant: the messages see only
``x_j - x_i`` and ``o_l - p_i``, and F_u sees only the two aggregated messages.

Masked edges (non-neighbours, self-pairs, padding 1e3 m away) have their features zeroed
with ``jnp.where`` before any MLP, and their messages are multiplied by the mask, so they
contribute exactly 0 despite the MLP biases. Padding agents get zero ego features and
zero outputs (mean 0, value 0).

**Actor-critic.** Two separate GNN trunks of the same shape (no shared parameters, so the
value loss cannot disturb the policy features). Actor: the mean [N, 4] of a diagonal
Gaussian over the pre-squash variable z (last layer initialised at 1% of the LeCun-normal
scale, so the initial mean is ~0, i.e. zeta = 1, eta = 1.5) and a state-independent learned
log_std [4] (the top-level ``params["log_std"]``), initialised to ``init_log_std``.
Critic: a per-agent value [N]. The critic is *per agent and decentralised*: each agent's
value estimates its own discounted return from its own local view. Rewards are per agent
(DESIGN 1), so a per-agent critic matches decentralised execution and gives every agent
its own advantage; a team-level critic would need the global state, and its advantage
would hand every agent the other agents' reward noise. Hidden layers are LeCun-normal
initialised Dense + tanh (the usual PPO choice; bounded messages keep the sums over
neighbours of moderate size).

**Distribution.** ``z ~ N(mean, exp(log_std))`` per component, ``s = sigmoid(z)``, then
``zeta = lo * (hi / lo) ** s`` (geometric on ZETA_RANGE) and ``eta = lo + (hi - lo) * s``
(linear on ETA_RANGE), in the order CBF_PARAM_NAMES = (zeta_a, zeta_o, eta_a, eta_o).
PPO stores z and uses :func:`log_prob_raw` for its ratios: the log-Jacobian of the
squashing depends on z only, so it cancels in ``log pi_new(theta) - log pi_old(theta)``.
:func:`log_prob` is the density of theta itself (for evaluation and tests).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import flax.linen as nn
import jax
import jax.numpy as jnp
from flax import struct

from jcbf.config import CBF_PARAM_NAMES, ETA_RANGE, ZETA_RANGE
from jcbf.model import graph
from jcbf.model.env import EnvParams, EnvState

NUM_CBF_PARAMS = len(CBF_PARAM_NAMES)

# Feature sizes: (rich, paper-exact).
AGENT_EDGE_FEATURES = (6, 4)
OBSTACLE_EDGE_FEATURES = (4, 2)
EGO_FEATURES = (5, 0)


def _positive_int(name: str, value: Any) -> None:
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise ValueError(f"{name} must be an int >= 1, got {value!r}")


@dataclasses.dataclass(frozen=True)
class PolicyConfig:
    """Architecture of the GNN policy. Hashable: static under jit.

    hidden: width of every MLP layer; layers: hidden layers per MLP (F_ma, F_mo, F_u);
    ego_features: the rich variant (True) or the paper-exact one (False, see the module
    docstring); max_agent_neighbours / max_obstacle_neighbours: None = all pairs, K = the K
    nearest neighbours of each agent (jcbf.model.graph); init_log_std: log of the std of the
    pre-squash Gaussian at initialisation.
    """

    hidden: int = 64
    layers: int = 2
    ego_features: bool = True
    max_agent_neighbours: int | None = None
    max_obstacle_neighbours: int | None = None
    init_log_std: float = -0.5

    def __post_init__(self):
        _positive_int("hidden", self.hidden)
        _positive_int("layers", self.layers)
        if not isinstance(self.ego_features, bool):
            raise ValueError(f"ego_features must be a bool, got {self.ego_features!r}")
        for name in ("max_agent_neighbours", "max_obstacle_neighbours"):
            value = getattr(self, name)
            if value is not None:
                _positive_int(name, value)
        value = self.init_log_std
        if isinstance(value, bool) or not isinstance(value, (int, float)) \
                or not math.isfinite(value):
            raise ValueError(f"init_log_std must be a finite number, got {value!r}")

    @property
    def feature_sizes(self) -> tuple[int, int, int]:
        """(agent-edge, obstacle-edge, ego) feature sizes of this variant."""
        v = 0 if self.ego_features else 1
        return AGENT_EDGE_FEATURES[v], OBSTACLE_EDGE_FEATURES[v], EGO_FEATURES[v]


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


def local_graph(state: EnvState, params: EnvParams, config: PolicyConfig) -> LocalGraph:
    """The local graph of every agent: relative features on edges within sigma."""
    p, v = state.positions, state.velocities
    r, ro = params.agent_radii, params.obstacle_radii
    mask = params.agent_mask
    length = 1.0 / params.sigma
    speed = 1.0 / params.u_max

    ea = graph.agent_edges(p, mask, params.sigma, config.max_agent_neighbours)
    eo = graph.obstacle_edges(p, mask, state.obstacles, ro, params.obstacle_mask,
                              params.sigma, config.max_obstacle_neighbours)

    i, j = ea.receivers, ea.senders
    rel_p = p[j] - p[i]
    parts = [rel_p * length, (v[j] - v[i]) * speed]
    if config.ego_features:
        dist = graph.safe_norm(rel_p)
        parts += [dist[:, None] * length, (dist - r[i] - r[j])[:, None] * length]
    agent_features = jnp.where(ea.mask[:, None], jnp.concatenate(parts, axis=-1), 0.0)

    i, m = eo.receivers, eo.senders
    rel_o = state.obstacles[m] - p[i]
    parts = [rel_o * length]
    if config.ego_features:
        dist = graph.safe_norm(rel_o)
        parts += [dist[:, None] * length, (dist - r[i] - ro[m])[:, None] * length]
    obstacle_features = jnp.where(eo.mask[:, None], jnp.concatenate(parts, axis=-1), 0.0)

    if config.ego_features:
        to_goal = state.goals - p
        ego = jnp.concatenate([to_goal * length, graph.safe_norm(to_goal)[:, None] * length,
                               v * speed], axis=-1)
        ego = jnp.where(mask[:, None], ego, 0.0)
    else:
        ego = jnp.zeros((p.shape[0], 0), p.dtype)
    return LocalGraph(agent_features=agent_features, obstacle_features=obstacle_features,
                      agent_edges=ea, obstacle_edges=eo, ego=ego, node_mask=mask)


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
    """mean [N, 4] and log_std [N, 4] of the pre-squash Gaussian; value [N]."""

    mean: jax.Array
    log_std: jax.Array
    value: jax.Array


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
        return PolicyOutput(mean=jnp.where(node, mean, 0.0),
                            log_std=jnp.broadcast_to(log_std, mean.shape),
                            value=jnp.where(g.node_mask, value, 0.0))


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


def apply(net_params, state: EnvState, env_params: EnvParams,
          config: PolicyConfig = PolicyConfig()) -> PolicyOutput:
    """Policy and value for every agent of ONE environment (pure; vmap for batches)."""
    return ActorCritic(config).apply(net_params, local_graph(state, env_params, config))


# --- The distribution over CBF parameters ------------------------------------------------

_LO = (ZETA_RANGE[0], ZETA_RANGE[0], ETA_RANGE[0], ETA_RANGE[0])
_HI = (ZETA_RANGE[1], ZETA_RANGE[1], ETA_RANGE[1], ETA_RANGE[1])
_GEOMETRIC = (True, True, False, False)  # zeta geometric, eta linear
assert CBF_PARAM_NAMES == ("zeta_a", "zeta_o", "eta_a", "eta_o")
# s is clipped into (TINY, 1 - TINY) when inverting (float32 keeps 1 - 1e-6 < 1).
TINY = 1e-6


def _ranges(dtype):
    lo, hi = jnp.asarray(_LO, dtype), jnp.asarray(_HI, dtype)
    geo = jnp.asarray(_GEOMETRIC)
    # log(hi/lo) for geometric components, (hi - lo) for linear ones.
    scale = jnp.where(geo, jnp.log(hi / lo), hi - lo)
    return lo, hi, geo, scale


def _float(x) -> jax.Array:
    x = jnp.asarray(x)
    return x if jnp.issubdtype(x.dtype, jnp.floating) else x.astype(jnp.float32)


def to_cbf_params(z: jax.Array) -> jax.Array:
    """z [..., 4] (pre-squash) -> theta [..., 4] in [0.1, 10]^2 x [1, 2]^2 (closed ranges,
    reached exactly for saturated z)."""
    z = _float(z)
    lo, hi, geo, scale = _ranges(z.dtype)
    s = jax.nn.sigmoid(z)
    theta = jnp.where(geo, lo * jnp.exp(s * scale), lo + scale * s)
    return jnp.clip(theta, lo, hi)  # exp rounding must not step outside the range


def from_cbf_params(theta: jax.Array) -> jax.Array:
    """Inverse of :func:`to_cbf_params`: theta [..., 4] -> z [..., 4]; s is clipped into
    (TINY, 1 - TINY), so the range ends map to finite z (about +-13.8)."""
    theta = _float(theta)
    lo, _, geo, scale = _ranges(theta.dtype)
    safe = jnp.where(geo, jnp.maximum(theta, lo), theta)
    s = jnp.where(geo, jnp.log(safe / lo), theta - lo) / scale
    s = jnp.clip(s, TINY, 1.0 - TINY)
    return jnp.log(s) - jnp.log1p(-s)


def sample(key: jax.Array, mean: jax.Array, log_std: jax.Array) -> jax.Array:
    """z ~ N(mean, exp(log_std)), same shape as mean [..., 4]."""
    return mean + jnp.exp(log_std) * jax.random.normal(key, mean.shape, mean.dtype)


def log_prob_raw(z: jax.Array, mean: jax.Array, log_std: jax.Array) -> jax.Array:
    """Gaussian log density of z [..., 4], summed over the 4 components -> [...].

    PPO stores z and takes ratios of this: the squashing Jacobian depends on z only and
    cancels in the ratio pi_new / pi_old.
    """
    u = (z - mean) * jnp.exp(-log_std)
    return jnp.sum(-0.5 * u * u - log_std - 0.5 * math.log(2 * math.pi), axis=-1)


def _log_det_components(z: jax.Array) -> jax.Array:
    """log |d theta_k / d z_k| per component [..., 4]."""
    z = _float(z)
    lo, _, geo, scale = _ranges(z.dtype)
    log_sigmoid_grad = -jax.nn.softplus(-z) - jax.nn.softplus(z)  # log s (1 - s)
    s = jax.nn.sigmoid(z)
    # geometric: d theta / d s = theta log(hi/lo), log theta = log lo + s log(hi/lo).
    log_dtheta_ds = jnp.where(geo, jnp.log(lo) + s * scale, 0.0) + jnp.log(scale)
    return log_dtheta_ds + log_sigmoid_grad


def log_det_jacobian(z: jax.Array) -> jax.Array:
    """log |det d theta / d z| of :func:`to_cbf_params` at z [..., 4] -> [...] (the map is
    elementwise, so this is the sum of the 4 log-derivatives; stable for any z)."""
    return jnp.sum(_log_det_components(z), axis=-1)


def component_log_prob(theta: jax.Array, mean: jax.Array, log_std: jax.Array) -> jax.Array:
    """Per-component log densities of theta [..., 4] -> [..., 4] (they factorise)."""
    z = from_cbf_params(theta)
    u = (z - mean) * jnp.exp(-log_std)
    raw = -0.5 * u * u - log_std - 0.5 * math.log(2 * math.pi)
    return raw - _log_det_components(z)


def log_prob(theta: jax.Array, mean: jax.Array, log_std: jax.Array) -> jax.Array:
    """Log density of theta [..., 4] itself -> [...]: log_prob_raw(z) - log_det_jacobian(z)
    with z = from_cbf_params(theta)."""
    z = from_cbf_params(theta)
    return log_prob_raw(z, mean, log_std) - log_det_jacobian(z)


def entropy(log_std: jax.Array) -> jax.Array:
    """Entropy of the Gaussian over z, summed over the 4 components: [..., 4] -> [...].

    The entropy of the squashed distribution over theta has no closed form; the Gaussian
    entropy in z space is the standard surrogate for the entropy bonus.
    """
    return jnp.sum(log_std + 0.5 * (1.0 + math.log(2 * math.pi)), axis=-1)


@struct.dataclass
class OnlineCBF:
    """The online-CBF policy for :func:`jcbf.rollout.rollout`: ``(key, state) -> theta [N, 4]``.

    net_params: from :func:`init`; env_params: the environment's EnvParams (a pytree);
    config (static); deterministic (static): use the mean of z (True) or sample it.
    """

    net_params: Any
    env_params: EnvParams
    config: PolicyConfig = struct.field(pytree_node=False, default=PolicyConfig())
    deterministic: bool = struct.field(pytree_node=False, default=True)

    def __call__(self, key: jax.Array, state: EnvState) -> jax.Array:
        out = apply(self.net_params, state, self.env_params, self.config)
        z = out.mean if self.deterministic else sample(key, out.mean, out.log_std)
        return to_cbf_params(z)


__all__ = [
    "ActorCritic", "LocalGraph", "OnlineCBF", "PolicyConfig", "PolicyOutput", "apply",
    "component_log_prob", "entropy", "from_cbf_params", "init", "local_graph",
    "log_det_jacobian", "log_prob", "log_prob_raw", "sample", "to_cbf_params",
]
