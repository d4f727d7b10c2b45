"""The grid of the paper's fixed-CBF search: zeta geometric, eta linear, zeta-major rows.

The grid (:func:`parameter_grid`): zeta geometric (``np.geomspace``) over ``zeta_range``,
eta linear (``np.linspace``) over ``eta_range``, ``zeta_a = zeta_o = zeta`` and ``eta_a =
eta_o = eta``; rows in zeta-major order, row ``iz * num_eta + ie`` = (zetas[iz], etas[ie]).
The default 10 x 10 grid over [0.1, 10] x [1, 2] is the paper's 100 combinations. An axis
of size 1 needs ``LO == HI`` (its single value), and ``LO == HI`` needs size 1, so a grid
never holds duplicate or silently dropped values.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from jcbf.common.errors import InputError
from jcbf.common.validate import check_int
from jcbf.config import ETA_RANGE, ZETA_RANGE

DEFAULT_GRID = (10, 10)  # the paper's 100 combinations
GRID_ORDER = "zeta-major: row iz * num_eta + ie"


def _check_range(field: str, axis: str, value: Sequence[float], size: int, minimum: float,
                 inclusive: bool, size_field: str) -> tuple[float, float]:
    """(lo, hi) validated: finite, lo above the minimum, lo <= hi, lo == hi iff size 1."""
    bound = f">= {minimum:g}" if inclusive else f"> {minimum:g}"
    allowed = f"two finite numbers LO <= HI with LO {bound}"
    try:
        lo, hi = (float(v) for v in value)
    except (TypeError, ValueError):
        raise InputError.for_field(field, f"must be {allowed}, got {value!r}") from None
    ok = math.isfinite(lo) and math.isfinite(hi) and (lo >= minimum if inclusive else
                                                      lo > minimum)
    if not ok or lo > hi:
        raise InputError.for_field(field, f"must be {allowed}, got {lo:g} {hi:g}")
    if size == 1 and lo != hi:
        raise InputError.for_field(field, f"must have LO == HI for a grid of 1 {axis} value "
                                   f"({size_field} 1), got {lo:g} {hi:g}")
    if size > 1 and lo == hi:
        raise InputError.for_field(field, f"with LO == HI ({lo:g}) needs a grid of 1 {axis} "
                                   f"value ({size_field} 1), got {size}")
    return lo, hi


def grid_axes(zeta_range: Sequence[float] = ZETA_RANGE, eta_range: Sequence[float] = ETA_RANGE,
              num_zeta: int = DEFAULT_GRID[0], num_eta: int = DEFAULT_GRID[1]
              ) -> tuple[np.ndarray, np.ndarray]:
    """The grid's axis values: zetas [num_zeta] geometric over zeta_range, etas [num_eta]
    linear over eta_range (float64, increasing). Bad input raises InputError naming the
    field (num_zeta, num_eta, zeta_range, eta_range) and the allowed values."""
    num_zeta = check_int("num_zeta", num_zeta, 1)
    num_eta = check_int("num_eta", num_eta, 1)
    z_lo, z_hi = _check_range("zeta_range", "zeta", zeta_range, num_zeta, 0.0, False,
                              "num_zeta")
    e_lo, e_hi = _check_range("eta_range", "eta", eta_range, num_eta, 1.0, True, "num_eta")
    return np.geomspace(z_lo, z_hi, num_zeta), np.linspace(e_lo, e_hi, num_eta)


def parameter_grid(zeta_range: Sequence[float] = ZETA_RANGE,
                   eta_range: Sequence[float] = ETA_RANGE, num_zeta: int = DEFAULT_GRID[0],
                   num_eta: int = DEFAULT_GRID[1]) -> np.ndarray:
    """CBF parameter sets [P, 4] = (zeta_a, zeta_o, eta_a, eta_o), P = num_zeta * num_eta.

    zeta_a = zeta_o = zetas[iz] (geometric), eta_a = eta_o = etas[ie] (linear), see
    :func:`grid_axes`; zeta-major: row ``iz * num_eta + ie``, so ``values.reshape(num_zeta,
    num_eta)`` of any per-row quantity is indexed [iz, ie]. float64; the defaults give the
    paper's 100 combinations over [0.1, 10] x [1, 2].
    """
    zetas, etas = grid_axes(zeta_range, eta_range, num_zeta, num_eta)
    z, e = np.meshgrid(zetas, etas, indexing="ij")
    z, e = z.reshape(-1), e.reshape(-1)
    return np.stack([z, z, e, e], axis=-1)
