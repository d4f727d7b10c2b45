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

Every output is per agent and computed by the agent's own actor from its own graph, so
the policy stays decentralised; a bounded output keeps every safety property of the QP,
which holds for any radius (a larger radius only tightens the agent's rows).
"""

from __future__ import annotations

import jax

from jcbf.config import CBF_PARAM_NAMES, PolicyConfig
from jcbf.model.cbf_params import CBFParams, OutputField
from jcbf.policies.distribution import to_cbf_params

NUM_GAINS = len(CBF_PARAM_NAMES)
# z components of each output beyond the gains.
_SIZES = {"margin": 1}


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
    return tuple(fields)


def cbf_params_from_z(z: jax.Array, config: PolicyConfig) -> jax.Array | CBFParams:
    """What the QPs use for a pre-squash action z [..., A]: the gains [..., 4] alone for
    the paper's head (so its programs are unchanged), else a CBFParams with the declared
    extras."""
    gains = to_cbf_params(z[..., :NUM_GAINS])
    if len(config.outputs) == 1:
        return gains
    extras, at = {}, NUM_GAINS
    for name in config.outputs[1:]:
        if name == "margin":
            extras["radius_margins"] = config.margin_max * jax.nn.sigmoid(z[..., at])
        at += _SIZES[name]
    return CBFParams.from_array(gains, extras)
