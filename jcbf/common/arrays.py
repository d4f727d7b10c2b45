"""Two numerical helpers used across stages (model, metrics, training)."""

from __future__ import annotations

import jax
import jax.numpy as jnp


def safe_norm(x: jax.Array, axis: int = -1) -> jax.Array:
    """Euclidean norm over `axis`, exactly 0 at 0 with a zero (finite) gradient.

    ``sqrt(sum(x**2))`` has an infinite derivative at 0, which a stationary agent hits at
    every step; adding a small constant instead would bias path lengths by a few 1e-6 per
    step. The double ``where`` keeps both the value and the gradient exact.
    """
    sq = jnp.sum(x * x, axis=axis)
    nonzero = sq > 0
    return jnp.where(nonzero, jnp.sqrt(jnp.where(nonzero, sq, 1.0)), 0.0)


def masked_mean(values: jax.Array, mask: jax.Array, axis=None) -> jax.Array:
    """Mean of `values` where `mask` (over `axis`, default all), 0 where the mask is
    empty (no 0/0). Masked-out entries never enter the sum, even if they are NaN."""
    count = jnp.sum(mask, axis=axis)
    total = jnp.sum(jnp.where(mask, values, 0.0), axis=axis)
    return jnp.where(count > 0, total / jnp.maximum(count, 1), 0.0)
