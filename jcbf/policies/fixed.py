"""The paper's two baselines as policies ``(key, state) -> cbf_params [N, 4]``: fixed CBFs
and random CBFs redrawn every 10 steps (paper, Sec. V and Fig. 5); and a fixed CBF whose
reciprocal rows are split by the robots' priorities (:class:`PriorityShareCBF`, issue 26)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from jcbf.common.errors import InputError
from jcbf.common.validate import check_number
from jcbf.config import ETA_RANGE, ZETA_RANGE
from jcbf.model.cbf_params import CBFParams, OutputField
from jcbf.policies.shares import shares_from_logits


@struct.dataclass
class FixedCBF:
    """The fixed-CBF policy: constant (zeta_a, zeta_o, eta_a, eta_o) [4] for every agent
    and step. A pytree, so a jitted rollout compiles once for all parameter values."""

    cbf_params: jax.Array

    def __call__(self, key, state, sensed=None, tables=None):
        del key, sensed, tables  # a fixed CBF reads nothing of what the agents sense
        return jnp.broadcast_to(self.cbf_params, (state.positions.shape[0], 4))


@struct.dataclass
class PriorityShareCBF:
    """A fixed CBF whose agent rows are split by priority: constant gains [4] and
    ``s_ij = SHARE_SCALE * sigmoid(sharpness * (prio_i - prio_j))`` in agent i's row for j,
    ``2 (p_i - p_j)^T u_i >= - s_ij zeta_a max(h_ij, 0)^eta_a`` (the reciprocal rows with the
    learned shares' split, :mod:`jcbf.policies.shares`). The higher priority takes the larger
    share: at a large sharpness the lower one may not close the gap to the higher one at
    all, i.e. it waits, and the higher one may close it at its full class-K rate. The logit
    is antisymmetric in the pair (IEEE subtraction and negation are exact), so s_ij + s_ji
    <= 1 and the pairwise safety of docs/safety.md ("Learned shares") holds, under its
    assumptions plus one: both robots know both priorities. sharpness 0 is the reciprocal
    model's 1/2 (times SHARE_SCALE). Needs ``ControllerConfig(neighbour_model="reciprocal",
    draw_priorities=True)``.

    Fields: cbf_params [4] (zeta_a, zeta_o, eta_a, eta_o); sharpness [] (1 / priority
    units; priorities are uniform in [0, 1))."""

    cbf_params: jax.Array
    sharpness: jax.Array

    @property
    def output_fields(self) -> tuple[OutputField, ...]:
        return (OutputField("pair_shares", per="edge", shape=(), unit="", low=0.0, high=1.0,
                            description="s_ij of agent i's row for neighbour j, by priority"),)

    def __call__(self, key, state, sensed=None, tables=None):
        del key, sensed, tables  # the priorities are drawn at reset, known to both robots
        if state.priorities is None:
            raise InputError.for_field("draw_priorities", "PriorityShareCBF needs the "
                                       "robots' priorities: set ControllerConfig("
                                       "draw_priorities=True)")
        prio = state.priorities
        logits = self.sharpness * (prio[:, None] - prio[None, :])
        n = prio.shape[0]
        return CBFParams.from_array(jnp.broadcast_to(self.cbf_params, (n, 4)),
                                    {"pair_shares": shares_from_logits(logits)})


# Lower and upper bounds of (zeta_a, zeta_o, eta_a, eta_o) for RandomCBF (DESIGN 1).
RANDOM_CBF_LOW = (ZETA_RANGE[0], ZETA_RANGE[0], ETA_RANGE[0], ETA_RANGE[0])
RANDOM_CBF_HIGH = (ZETA_RANGE[1], ZETA_RANGE[1], ETA_RANGE[1], ETA_RANGE[1])
RANDOM_CBF_PERIOD = 10  # steps between redraws (the paper's "every 10 time steps")


@struct.dataclass
class RandomCBF:
    """The random-CBF baseline: parameters redrawn every `period` steps (paper, Fig. 5).

    At step t every agent i gets its own (zeta_a, zeta_o, eta_a, eta_o), each component
    drawn independently and uniformly on its *linear* range, zeta in [0.1, 10) and eta in
    [1, 2) (the paper says "uniformly within their ranges"; a linear, not log, uniform
    puts about 90% of the zeta draws above 1), from
    ``jax.random.fold_in(self.key, state.t // period)``. The draw therefore depends only on
    the episode's key and the period index: parameters are constant for `period` steps and
    the same for a given key, whatever happens in the episode. The per-step key passed by
    :func:`rollout` is ignored.

    Fields: key, a PRNG key array [2] (one per episode, see :func:`random_policy_keys`);
    period (static int >= 1).
    """

    key: jax.Array
    period: int = struct.field(pytree_node=False, default=RANDOM_CBF_PERIOD)

    def __call__(self, key, state, sensed=None, tables=None):
        del key, sensed, tables  # drawn from its own key and the step only
        n = state.positions.shape[0]
        draw_key = jax.random.fold_in(self.key, state.t // self.period)
        low = jnp.asarray(RANDOM_CBF_LOW, jnp.float32)
        high = jnp.asarray(RANDOM_CBF_HIGH, jnp.float32)
        return jax.random.uniform(draw_key, (n, 4), jnp.float32, minval=low, maxval=high)


def check_period(period) -> int:
    """RandomCBF's period: an int >= 1."""
    if isinstance(period, bool) or not isinstance(period, int | np.integer) or period < 1:
        raise InputError.for_field("period", f"must be an int >= 1, got {period!r}")
    return int(period)


def fixed_cbf_params(zeta: float, eta: float, zeta_a: float | None = None,
                     zeta_o: float | None = None, eta_a: float | None = None,
                     eta_o: float | None = None) -> np.ndarray:
    """(zeta_a, zeta_o, eta_a, eta_o) [4] float32 of a fixed CBF: zeta and eta for both
    row kinds, each overridable; validated (zeta > 0, eta >= 1, finite), an error naming
    the field."""
    values = {"zeta": check_number("zeta", zeta, 0.0, inclusive=False),
              "eta": check_number("eta", eta, 1.0)}
    out = []
    for name, value in (("zeta_a", zeta_a), ("zeta_o", zeta_o), ("eta_a", eta_a),
                        ("eta_o", eta_o)):
        kind = name.split("_")[0]
        if value is None:
            out.append(values[kind])
        elif kind == "zeta":
            out.append(check_number(name, value, 0.0, inclusive=False))
        else:
            out.append(check_number(name, value, 1.0))
    return np.asarray(out, np.float32)
