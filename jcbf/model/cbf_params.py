"""What a policy hands each agent's QP at one step: :class:`CBFParams`, typed and named.

The paper's policy outputs four class-K gains per agent, ``(zeta_a, zeta_o, eta_a,
eta_o)``, DESIGN 1. They are named fields here, read by name by the QP's row builder
(:func:`jcbf.model.cbf.agent_qp`); the rollout file keeps DESIGN 4's ``cbf_params [T, N,
4]`` in :data:`GAIN_NAMES` order (:meth:`CBFParams.to_array`).

**More outputs** (DESIGN 1, "Beyond the paper") live in ``extras``, a dict from a
rollout-file key to an array, declared by the policy that makes them with
:class:`OutputField` s (its ``output_fields``), so that the rollout file, the plots and the
robot's schema pick them up from that declaration without knowing the policy:

* a *per-agent* output (``per="agent"``): ``[N, *shape]``, e.g. a CLF target offset
  ``[N, 2]`` or a radius margin ``[N]``;
* a *per-edge* output (``per="edge"``): ``[N, K, *shape]``, one value for each of agent i's
  agent rows, column k belonging to the k-th agent row of i's QP (the agent of index k
  when the QP has a row for every agent, the k-th table slot in index order when it is
  capped; :func:`jcbf.model.controller.agent_problems`). A responsibility share s_ij is
  such an output.

Under ``vmap`` over agents each field loses its leading N, so the row builder sees one
agent's scalars (and its [K] edge values).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
from flax import struct

from jcbf.common.errors import InputError
from jcbf.config import CBF_PARAM_NAMES

GAIN_NAMES = CBF_PARAM_NAMES  # (zeta_a, zeta_o, eta_a, eta_o): DESIGN 4's order
OUTPUT_KINDS = ("agent", "edge")
# DESIGN 4's optional rollout-file keys of outputs beyond the gains: key -> (per, shape).
# A declared output uses one of them (a new kind of output adds its key here and to
# DESIGN 4), so that every reader of rollout files knows it.
RECORD_OUTPUTS: dict[str, tuple[str, tuple[int, ...]]] = {
    "clf_targets": ("agent", (2,)),  # [T, N, 2]: the point the CLF row used
    # [T, N, 2]: that point minus the goal, what a steering policy outputs (in memory and
    # in CBFParams.extras; rollout files write clf_targets = goals + clf_offsets).
    "clf_offsets": ("agent", (2,)),
    "pair_shares": ("edge", ()),  # [T, N, K]: s_ij of agent i's k-th agent row
    "radius_margins": ("agent", ()),  # [T, N]: the margin added to R_i in its rows
}


@struct.dataclass
class CBFParams:
    """The QP parameters of every agent of ONE environment at one step.

    zeta_a, zeta_o [N] (> 0), eta_a, eta_o [N] (>= 1): the class-K gains of the agent and
    obstacle rows, ``alpha(h) = zeta max(h, 0)^eta``; extras: declared outputs beyond the
    gains, key -> [N, ...] (module docstring; empty for the paper's policy).
    """

    zeta_a: jax.Array
    zeta_o: jax.Array
    eta_a: jax.Array
    eta_o: jax.Array
    extras: dict = struct.field(default_factory=dict)

    @classmethod
    def from_array(cls, theta: jax.Array, extras: dict | None = None) -> CBFParams:
        """From gains [..., 4] in GAIN_NAMES order."""
        return cls(zeta_a=theta[..., 0], zeta_o=theta[..., 1], eta_a=theta[..., 2],
                   eta_o=theta[..., 3], extras={} if extras is None else dict(extras))

    def to_array(self) -> jax.Array:
        """The gains as DESIGN 4's [..., 4] (GAIN_NAMES order)."""
        return jnp.stack([self.zeta_a, self.zeta_o, self.eta_a, self.eta_o], axis=-1)


def as_cbf_params(value) -> CBFParams:
    """A CBFParams, or gains [..., 4] in GAIN_NAMES order (what fixed CBFs and the
    paper's policies give) turned into one; anything else is refused naming the field."""
    if isinstance(value, CBFParams):
        return value
    theta = jnp.asarray(value)
    if theta.ndim < 1 or theta.shape[-1] != len(GAIN_NAMES):
        raise InputError.for_field(
            "cbf_params", f"must be a CBFParams or gains [..., {len(GAIN_NAMES)}] "
            f"{GAIN_NAMES}, got shape {tuple(theta.shape)}")
    return CBFParams.from_array(theta)


@dataclasses.dataclass(frozen=True)
class OutputField:
    """The declaration of one policy output beyond the four gains.

    key: its key in CBFParams.extras and in the rollout file (DESIGN 4's optional keys,
    e.g. ``clf_targets``); per: "agent" ([N, *shape]) or "edge" ([N, K, *shape], K = the
    agent rows of the QP); shape: the trailing shape (() for a scalar); unit and
    description: for the plots and the robot's schema; low, high: its bounds.
    """

    key: str
    per: str = "agent"
    shape: tuple[int, ...] = ()
    unit: str = ""
    description: str = ""
    low: float | None = None
    high: float | None = None

    def __post_init__(self):
        if self.per not in OUTPUT_KINDS:
            raise InputError.for_field("per", f"must be one of {OUTPUT_KINDS}, got "
                                       f"{self.per!r}")
        if self.key not in RECORD_OUTPUTS:
            raise InputError.for_field("key", f"must be one of {tuple(RECORD_OUTPUTS)} "
                                       f"(DESIGN 4), got {self.key!r}")
        if (self.per, tuple(self.shape)) != RECORD_OUTPUTS[self.key]:
            raise InputError.for_field(
                "shape", f"of {self.key!r} must be per {RECORD_OUTPUTS[self.key][0]} with "
                f"trailing shape {RECORD_OUTPUTS[self.key][1]}, got per {self.per} and "
                f"{tuple(self.shape)}")

    def describe(self) -> dict:
        """A JSON-able description (rollout files, the robot's schema)."""
        return {"key": self.key, "per": self.per, "shape": list(self.shape),
                "unit": self.unit, "description": self.description,
                "low": self.low, "high": self.high}


def output_fields(policy) -> tuple[OutputField, ...]:
    """What `policy` declares beyond the gains (``output_fields``; none by default)."""
    return tuple(getattr(policy, "output_fields", ()))
