"""The GNN's outputs beyond the paper's gains (``PolicyConfig.outputs``), one place.

The actor's Gaussian is over a pre-squash action z [N, A]: the four gains' z first (the
squashing of :mod:`jcbf.policies.distribution`), then one component per further output,
in the order of ``PolicyConfig.outputs``. Each output maps its z to a bounded value and
is declared as a :class:`jcbf.model.cbf_params.OutputField`, so that the rollout file,
the plots and the robot's schema pick it up (DESIGN 4's optional keys):

* ``"margin"`` (issue 27): ``radius_margins [N] = margin_max * sigmoid(z)`` in
  [0, margin_max] m, added to the agent's own radius in its own QP rows
  (:func:`jcbf.model.controller.own_radii`); collisions and metrics keep the true radii.
  At initialisation z ~ 0, i.e. a margin of margin_max / 2.
* ``"target"`` (issue 26): ``clf_offsets [N, 2] = target_max tanh(|z|) z / |z|``, an offset
  w_i with |w_i| <= target_max m (in float32, up to rounding) of the point the agent's
  CLF row steers to, ``V = ||p_i - (d_i + w_i)||^2``
  (:func:`jcbf.model.controller.own_targets`); the CBF rows, the box, the reward and
  every metric keep the true goal d_i. It is in the world frame, the frame of the
  features (:mod:`jcbf.policies.features`), so it keeps their invariances (translation,
  permutation of the agents). z = 0 gives w = 0 exactly: the paper's CLF. The rollout
  file records the point itself as DESIGN 4's ``clf_targets = goals + clf_offsets``.
* ``"share"`` (issue 26): ``pair_shares [N, N]``, s_ij of agent i's row for agent j in
  the reciprocal agent rows, from the network's pair logits (not from z: a share is a
  deterministic function of the pair, :mod:`jcbf.policies.shares`); no z component.

Every output is per agent and computed by the agent's own actor from its own graph, so
the policy stays decentralised; a bounded output keeps every safety property of the QP,
which holds for any radius (a larger radius only tightens the agent's rows).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from jcbf.config import CBF_PARAM_NAMES, PolicyConfig
from jcbf.model.cbf_params import CBFParams, OutputField
from jcbf.policies.distribution import to_cbf_params
from jcbf.policies.shares import shares_from_logits

NUM_GAINS = len(CBF_PARAM_NAMES)
# z components of each output beyond the gains.
_SIZES = {"margin": 1, "target": 2, "share": 0}


def action_size(config: PolicyConfig) -> int:
    """A: the length of the pre-squash action z of one agent (4 for the paper's head)."""
    return NUM_GAINS + sum(_SIZES[name] for name in config.outputs[1:])


def output_fields(config: PolicyConfig) -> tuple[OutputField, ...]:
    """The declarations of the outputs beyond the gains."""
    fields = []
    for name in config.outputs[1:]:
        if name == "margin":
            fields.append(OutputField(
                "radius_margins", per="agent", shape=(), unit="m", low=0.0,
                high=float(config.margin_max),
                description="added to the robot's radius in its own QP rows"))
        elif name == "target":
            fields.append(OutputField(
                "clf_offsets", per="agent", shape=(2,), unit="m", low=-float(config.target_max),
                high=float(config.target_max),
                description="offset of the point the robot's CLF row steers to from its "
                            f"goal (world frame; its length is at most {config.target_max:g})"))
        elif name == "share":
            fields.append(OutputField(
                "pair_shares", per="edge", shape=(), unit="", low=0.0, high=1.0,
                description="the robot's share of each neighbour pair's barrier decrease "
                            "(its right of way; the neighbour holds the rest)"))
    return tuple(fields)


def bounded_offset(z: jax.Array, bound: float) -> jax.Array:
    """z [..., 2] -> w = bound tanh(|z|) z / |z| [..., 2]: a smooth bijection onto the open
    disk of radius `bound`, with w = 0 exactly at z = 0 and dw/dz = bound there."""
    r2 = jnp.sum(z * z, axis=-1, keepdims=True)
    small = r2 < 1e-12
    r = jnp.sqrt(jnp.where(small, 1.0, r2))
    scale = jnp.where(small, 1.0 - r2 / 3.0, jnp.tanh(r) / r)  # tanh(r)/r near r = 0
    return bound * scale * z


def cbf_params_from_z(z: jax.Array, config: PolicyConfig,
                      pair_logits: jax.Array | None = None) -> jax.Array | CBFParams:
    """What the QPs use for a pre-squash action z [..., A]: the gains [..., 4] alone for
    the paper's head (so its programs are unchanged), else a CBFParams with the declared
    extras. pair_logits [..., N]: the network's share logits (the "share" output)."""
    gains = to_cbf_params(z[..., :NUM_GAINS])
    if len(config.outputs) == 1:
        return gains
    extras, at = {}, NUM_GAINS
    for name in config.outputs[1:]:
        if name == "margin":
            extras["radius_margins"] = config.margin_max * jax.nn.sigmoid(z[..., at])
        elif name == "target":
            extras["clf_offsets"] = bounded_offset(z[..., at:at + 2], config.target_max)
        elif name == "share":
            if pair_logits is None:
                raise ValueError("the 'share' output needs the network's pair_logits")
            extras["pair_shares"] = shares_from_logits(pair_logits)
        at += _SIZES[name]
    return CBFParams.from_array(gains, extras)
