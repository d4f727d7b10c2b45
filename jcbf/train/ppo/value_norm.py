"""Running return statistics for PPO's critic (``PPOConfig.value_norm``): the critic
predicts standardised returns ``(R - mean) / std``; every value used by GAE or the
bootstrap is de-standardised with the statistics the rollout was collected under.

The statistics are debiased exponential moving averages of the returns' mean and second
moment over updates (as in the running value normalisation of MAPPO, Yu et al. 2022):
after an update with batch moments (m, s), ``mu <- d mu + (1 - d) m`` and ``nu <- d nu +
(1 - d) s``, with the debiasing weight ``w <- d w + (1 - d)``; the mean is ``mu / w`` and
the variance ``nu / w - (mu / w)^2``. Pure functions of a dict of arrays (kept in
``RunnerState.algo_state`` and so in the checkpoint).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from jcbf.common.arrays import masked_mean

# Per-update decay of the moving averages: a memory of about 100 updates.
DECAY = 0.99
# Floor of the standard deviation (returns are scaled by reward_scale, O(1)).
MIN_STD = 1e-2
KEYS = ("return_mean", "return_second", "return_weight")


def init() -> dict:
    """Empty statistics (weight 0: the first update's moments are used as they are)."""
    zero = jnp.zeros((), jnp.float32)
    return {"return_mean": zero, "return_second": zero, "return_weight": zero}


def moments(stats: dict) -> tuple[jax.Array, jax.Array]:
    """(mean, std) of the statistics; (0, 1) before the first update."""
    weight = stats["return_weight"]
    seen = weight > 0
    w = jnp.where(seen, weight, 1.0)
    mean = jnp.where(seen, stats["return_mean"] / w, 0.0)
    var = jnp.where(seen, stats["return_second"] / w - mean ** 2, 1.0)
    return mean, jnp.maximum(jnp.sqrt(jnp.maximum(var, 0.0)), MIN_STD)


def update(stats: dict, returns: jax.Array, mask: jax.Array) -> dict:
    """The statistics after one update's returns (any shape; mask of the same shape
    selects the entries that count)."""
    m = masked_mean(returns, mask)
    s = masked_mean(returns ** 2, mask)
    return {"return_mean": DECAY * stats["return_mean"] + (1 - DECAY) * m,
            "return_second": DECAY * stats["return_second"] + (1 - DECAY) * s,
            "return_weight": DECAY * stats["return_weight"] + (1 - DECAY)}


def denormalize(stats: dict, values: jax.Array) -> jax.Array:
    mean, std = moments(stats)
    return mean + std * values


def normalize(stats: dict, values: jax.Array) -> jax.Array:
    mean, std = moments(stats)
    return (values - mean) / std
