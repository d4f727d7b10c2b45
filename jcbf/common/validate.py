"""Checks of single values, shared by configs and library entry points.

Each raises :class:`~jcbf.common.errors.InputError` naming the field (see
:mod:`jcbf.common.errors` for how the CLI turns fields into flags) and returns the value
in its canonical type.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from jcbf.common.errors import InputError

# jax.random.PRNGKey folds larger seeds onto smaller ones, so seeds live in [0, 2**32).
SEED_LIMIT = 2**32


def _is_int(value: Any) -> bool:
    return not isinstance(value, bool) and isinstance(value, int | np.integer)


def check_int(field: str, value: Any, minimum: int) -> int:
    """An integer >= minimum."""
    if not _is_int(value) or value < minimum:
        raise InputError.for_field(field, f"must be an integer >= {minimum}, got {value!r}")
    return int(value)


def check_seed(field: str, value: Any) -> int:
    """An integer seed in [0, 2**32)."""
    if not _is_int(value) or not 0 <= value < SEED_LIMIT:
        raise InputError.for_field(field, f"must be an integer in [0, 2**32), got {value!r}")
    return int(value)


def seed_range(first: Any, count: Any, first_field: str = "first_seed",
               count_field: str = "num_seeds") -> list[int]:
    """The seeds first, ..., first + count - 1, all in [0, 2**32)."""
    count = check_int(count_field, count, 1)
    first = check_seed(first_field, first)
    if first + count > SEED_LIMIT:
        raise InputError.for_field(
            first_field, f"+ {count_field} - 1 must be < 2**32, got {first + count - 1}")
    return list(range(first, first + count))


def check_number(field: str, value: Any, minimum: float | None = None,
                 inclusive: bool = True) -> float:
    """A finite number, optionally >= (inclusive) or > minimum."""
    try:
        number = float(value)
    except (TypeError, ValueError):
        number = math.nan
    ok = math.isfinite(number) and (
        minimum is None or (number >= minimum if inclusive else number > minimum))
    if not ok:
        bound = "" if minimum is None else (f" >= {minimum:g}" if inclusive else
                                            f" > {minimum:g}")
        raise InputError.for_field(field, f"must be a finite number{bound}, got {value}")
    return number
