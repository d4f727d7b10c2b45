"""The policy's distribution over CBF parameters: a sigmoid-squashed diagonal Gaussian.

``z ~ N(mean, exp(log_std))`` per component, ``s = sigmoid(z)``, then
``zeta = lo * (hi / lo) ** s`` (geometric on ZETA_RANGE) and ``eta = lo + (hi - lo) * s``
(linear on ETA_RANGE), in the order CBF_PARAM_NAMES = (zeta_a, zeta_o, eta_a, eta_o).
PPO stores z and uses :func:`log_prob_raw` for its ratios: the log-Jacobian of the
squashing depends on z only, so it cancels in ``log pi_new(theta) - log pi_old(theta)``.
:func:`log_prob` is the density of theta itself (for evaluation and tests).
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp

from jcbf.config import CBF_PARAM_NAMES, ETA_RANGE, ZETA_RANGE

_LO = (ZETA_RANGE[0], ZETA_RANGE[0], ETA_RANGE[0], ETA_RANGE[0])
_HI = (ZETA_RANGE[1], ZETA_RANGE[1], ETA_RANGE[1], ETA_RANGE[1])
_GEOMETRIC = (True, True, False, False)  # zeta geometric, eta linear
assert CBF_PARAM_NAMES == ("zeta_a", "zeta_o", "eta_a", "eta_o")
# s is clipped into (TINY, 1 - TINY) when inverting (float32 keeps 1 - 1e-6 < 1).
TINY = 1e-6


def _ranges(dtype):
    lo, hi = jnp.asarray(_LO, dtype), jnp.asarray(_HI, dtype)
    geo = jnp.asarray(_GEOMETRIC)
    # log(hi/lo) for geometric components, (hi - lo) for linear ones.
    scale = jnp.where(geo, jnp.log(hi / lo), hi - lo)
    return lo, hi, geo, scale


def _float(x) -> jax.Array:
    x = jnp.asarray(x)
    return x if jnp.issubdtype(x.dtype, jnp.floating) else x.astype(jnp.float32)


def to_cbf_params(z: jax.Array) -> jax.Array:
    """z [..., 4] (pre-squash) -> theta [..., 4] in [0.1, 10]^2 x [1, 2]^2 (closed ranges,
    reached exactly for saturated z)."""
    z = _float(z)
    lo, hi, geo, scale = _ranges(z.dtype)
    s = jax.nn.sigmoid(z)
    theta = jnp.where(geo, lo * jnp.exp(s * scale), lo + scale * s)
    return jnp.clip(theta, lo, hi)  # exp rounding must not step outside the range


def from_cbf_params(theta: jax.Array) -> jax.Array:
    """Inverse of :func:`to_cbf_params`: theta [..., 4] -> z [..., 4]; s is clipped into
    (TINY, 1 - TINY), so the range ends map to finite z (about +-13.8)."""
    theta = _float(theta)
    lo, _, geo, scale = _ranges(theta.dtype)
    safe = jnp.where(geo, jnp.maximum(theta, lo), theta)
    s = jnp.where(geo, jnp.log(safe / lo), theta - lo) / scale
    s = jnp.clip(s, TINY, 1.0 - TINY)
    return jnp.log(s) - jnp.log1p(-s)


def sample(key: jax.Array, mean: jax.Array, log_std: jax.Array) -> jax.Array:
    """z ~ N(mean, exp(log_std)), same shape as mean [..., 4]."""
    return mean + jnp.exp(log_std) * jax.random.normal(key, mean.shape, mean.dtype)


def log_prob_raw(z: jax.Array, mean: jax.Array, log_std: jax.Array) -> jax.Array:
    """Gaussian log density of z [..., 4], summed over the 4 components -> [...].

    PPO stores z and takes ratios of this: the squashing Jacobian depends on z only and
    cancels in the ratio pi_new / pi_old.
    """
    u = (z - mean) * jnp.exp(-log_std)
    return jnp.sum(-0.5 * u * u - log_std - 0.5 * math.log(2 * math.pi), axis=-1)


def _log_det_components(z: jax.Array) -> jax.Array:
    """log |d theta_k / d z_k| per component [..., 4]."""
    z = _float(z)
    lo, _, geo, scale = _ranges(z.dtype)
    log_sigmoid_grad = -jax.nn.softplus(-z) - jax.nn.softplus(z)  # log s (1 - s)
    s = jax.nn.sigmoid(z)
    # geometric: d theta / d s = theta log(hi/lo), log theta = log lo + s log(hi/lo).
    log_dtheta_ds = jnp.where(geo, jnp.log(lo) + s * scale, 0.0) + jnp.log(scale)
    return log_dtheta_ds + log_sigmoid_grad


def log_det_jacobian(z: jax.Array) -> jax.Array:
    """log |det d theta / d z| of :func:`to_cbf_params` at z [..., 4] -> [...] (the map is
    elementwise, so this is the sum of the 4 log-derivatives; stable for any z)."""
    return jnp.sum(_log_det_components(z), axis=-1)


def component_log_prob(theta: jax.Array, mean: jax.Array, log_std: jax.Array) -> jax.Array:
    """Per-component log densities of theta [..., 4] -> [..., 4] (they factorise)."""
    z = from_cbf_params(theta)
    u = (z - mean) * jnp.exp(-log_std)
    raw = -0.5 * u * u - log_std - 0.5 * math.log(2 * math.pi)
    return raw - _log_det_components(z)


def log_prob(theta: jax.Array, mean: jax.Array, log_std: jax.Array) -> jax.Array:
    """Log density of theta [..., 4] itself -> [...]: log_prob_raw(z) - log_det_jacobian(z)
    with z = from_cbf_params(theta)."""
    z = from_cbf_params(theta)
    return log_prob_raw(z, mean, log_std) - log_det_jacobian(z)


def kl_divergence(mean_p: jax.Array, log_std_p: jax.Array, mean_q: jax.Array,
                  log_std_q: jax.Array) -> jax.Array:
    """KL(p || q) of two diagonal Gaussians over z, summed over the components:
    [..., A] -> [...] (nats).

    ``sum_k log(s_q / s_p) + (s_p^2 + (m_p - m_q)^2) / (2 s_q^2) - 1/2``. The squash
    z -> theta is one bijection for both, and KL is invariant under a bijection, so this is
    also the KL of the two distributions over the CBF parameters.
    """
    var_ratio = jnp.exp(2.0 * (log_std_p - log_std_q))
    gap = (mean_p - mean_q) * jnp.exp(-log_std_q)
    return jnp.sum(log_std_q - log_std_p + 0.5 * (var_ratio + gap * gap) - 0.5, axis=-1)


def entropy(log_std: jax.Array) -> jax.Array:
    """Entropy of the Gaussian over z, summed over the 4 components: [..., 4] -> [...].

    The entropy of the squashed distribution over theta has no closed form; the Gaussian
    entropy in z space is the standard surrogate for the entropy bonus.
    """
    return jnp.sum(log_std + 0.5 * (1.0 + math.log(2 * math.pi)), axis=-1)
