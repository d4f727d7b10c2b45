"""Generalised advantage estimation (Schulman et al., 2016), shared by PPO's advantages and
APG's critic targets: a pure function of the rollout's arrays."""

from __future__ import annotations

import jax
import jax.numpy as jnp


def compute_gae(rewards: jax.Array, values: jax.Array, terminals: jax.Array,
                last_values: jax.Array, gamma: float, gae_lambda: float):
    """Generalised advantage estimates, scanning backwards over time (axis 0).

    rewards, values, terminals: [T, ...]; last_values: [...] (value of the state after
    the last step). ``terminals[t]`` = the return ends after step t: no bootstrap from
    ``values[t + 1]`` (which then belongs to a new episode).
    Returns (advantages, returns), both [T, ...], returns = advantages + values.
    """
    not_end = 1.0 - terminals.astype(values.dtype)

    def backwards(carry, x):
        next_advantage, next_value = carry
        reward, value, cont = x
        delta = reward + gamma * next_value * cont - value
        advantage = delta + gamma * gae_lambda * cont * next_advantage
        return (advantage, value), advantage

    init = (jnp.zeros_like(last_values), last_values)
    _, advantages = jax.lax.scan(backwards, init, (rewards, values, not_end), reverse=True)
    return advantages, advantages + values
