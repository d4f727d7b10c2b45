"""Learned pairwise responsibility shares (issue 26, ``PolicyConfig.outputs`` "share").

Agent i's row for neighbour j is the reciprocal model's with a learned share in place of
its 1/2: ``2 (p_i - p_j)^T u_i >= - s_ij zeta_a,i max(h_ij, 0)^eta_a,i``
(:func:`jcbf.model.cbf.agent_qp`). s_ij is i's right of way: near 1, i may close the gap
at its full class-K rate and j must not close it at all (s_ji near 0); near 0, i yields.

**Both robots compute the same split.** ``s_ij = SHARE_SCALE * sigmoid(g(x_ij) -
g(x_ji))``, g a small MLP shared by all robots, x_ij the pair's inputs as i holds them:

* antisymmetric: ``(p_j - p_i) / sigma``, ``(v_j - v_i) / u_max``, and ``prio_j - prio_i``
  with ``PolicyConfig.priority_input``;
* symmetric: ``||p_j - p_i|| / sigma``.

With ``PolicyConfig.share_priority_gain`` k > 0 the logit also carries k (prio_i - prio_j),
a fixed order (the lower priority yields) that g can only move away from.

x_ji is x_ij with its antisymmetric part negated (IEEE negation and subtraction are
exact, so j's inputs are bit for bit i's mirrored), so the logit of (j, i) is minus the
logit of (i, j) and ``s_ij + s_ji = SHARE_SCALE (sigmoid(l) + sigmoid(-l))``. The scale
1 - 1e-5 keeps the sum <= 1 in float32, where sigmoid(l) + sigmoid(-l) may exceed 1 by a
few ulps. At initialisation g's head is ~0, so every share is ~1/2: the reciprocal model.

The pairwise safety this gives, and its assumptions, are proved in docs/safety.md
("Learned shares"). The shares are a deterministic function of the pair (a sampled share
could not be the same for both robots), so they are trained with APG, whose gradient
reaches them through the QP, or with ES, which perturbs them with the mean action it
plays; PPO refuses them (:class:`jcbf.config.TrainConfig`).
"""

from __future__ import annotations

import flax.linen as nn
import jax
import jax.numpy as jnp

from jcbf.common.arrays import safe_norm
from jcbf.config import PolicyConfig
from jcbf.policies.layers import MLP, small_init

SHARE_SCALE = 1.0 - 1e-5
# Columns of the agent-edge features (jcbf.policies.features): p_j - p_i (0:2) and
# v_j - v_i (2:4), then distance and clearance (ego_features), then prio_j - prio_i last.
_REL = slice(0, 4)
_PRIO = 4  # prio_j - prio_i in the pair inputs, with PolicyConfig.priority_input


def pair_inputs(agent_features: jax.Array, config: PolicyConfig) -> tuple[jax.Array,
                                                                          jax.Array]:
    """(x_ij, x_ji) [E, F_s] of every agent edge j -> i, from its features [E, Fa]
    (module docstring): the antisymmetric part, then the symmetric distance."""
    anti = agent_features[:, _REL]
    if config.priority_input:
        anti = jnp.concatenate([anti, agent_features[:, -1:]], axis=-1)
    sym = safe_norm(agent_features[:, 0:2])[:, None]
    return (jnp.concatenate([anti, sym], axis=-1),
            jnp.concatenate([-anti, sym], axis=-1))


class ShareLogits(nn.Module):
    """l_ij = g(x_ij) - g(x_ji) [E], -inf on masked edges (so their share is exactly 0,
    DESIGN 4's "0 off the neighbourhood"), g = MLP + a linear head whose initial weights
    are ~0 (so every share starts at ~1/2)."""

    config: PolicyConfig

    @nn.compact
    def __call__(self, agent_features: jax.Array, edge_mask: jax.Array) -> jax.Array:
        c = self.config
        mlp = MLP(c.hidden, c.layers, name="g")
        head = nn.Dense(1, kernel_init=small_init, name="g_head")
        x_ij, x_ji = pair_inputs(agent_features, c)
        both = head(mlp(jnp.concatenate([x_ij, x_ji], axis=0)))[:, 0]
        e = x_ij.shape[0]
        logits = both[:e] - both[e:]
        if c.share_priority_gain > 0:
            # + k (prio_i - prio_j); x_ij's last antisymmetric column is prio_j - prio_i.
            # Negating both terms negates their sum exactly (IEEE rounding is symmetric),
            # so the pair's logits stay exact opposites.
            logits = logits + c.share_priority_gain * -x_ij[:, _PRIO]
        return jnp.where(edge_mask, logits, -jnp.inf)


def shares_from_logits(logits: jax.Array) -> jax.Array:
    """s = SHARE_SCALE * sigmoid(l), same shape as the logits."""
    return SHARE_SCALE * jax.nn.sigmoid(logits)
