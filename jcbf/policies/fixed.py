"""The paper's two baselines as policies ``(key, state) -> cbf_params [N, 4]``: fixed CBFs
and random CBFs redrawn every 10 steps (paper, Sec. V and Fig. 5)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from jcbf.common.errors import InputError
from jcbf.common.validate import check_number
from jcbf.config import ETA_RANGE, ZETA_RANGE


@struct.dataclass
class FixedCBF:
    """The fixed-CBF policy: constant (zeta_a, zeta_o, eta_a, eta_o) [4] for every agent
    and step. A pytree, so a jitted rollout compiles once for all parameter values."""

    cbf_params: jax.Array

    def __call__(self, key, state, sensed=None, tables=None):
        del key, sensed, tables  # a fixed CBF reads nothing of what the agents sense
        return jnp.broadcast_to(self.cbf_params, (state.positions.shape[0], 4))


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
