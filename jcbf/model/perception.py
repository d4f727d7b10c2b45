"""What each robot senses: the true state seen through a perception model
(:class:`jcbf.config.PerceptionConfig`: noise, delay, dropped messages, margin).

The controller and the policy take an optional :class:`Sensed` view; without one they
read the true state (perfect, instant sensing, the paper's assumption). Every array of a
view has a leading *observer* axis: ``positions[i, j]`` is where agent i believes agent j
is. An agent always knows its own state exactly (``positions[i, i] = p_i``).

The delay needs the last ``delay + 1`` true states: :class:`History` is a ring of them,
carried by the rollout's scan (:func:`init_history`, :func:`push_history`), filled with
the initial state at reset so that early steps see the start, not garbage.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from jcbf.config import PerceptionConfig


@struct.dataclass
class Sensed:
    """Every observer's view. positions, velocities [N, N, 2] (observer, agent; m, m/s);
    obstacles [N, M, 2] (m); velocity_known [N, N] bool (False: the message was dropped);
    margin [] (m, added to the observer's own radius in its CBF rows); reciprocal_fallback
    [] bool (dropped rows use the reciprocal model instead of v_j = 0)."""

    positions: jax.Array
    velocities: jax.Array
    obstacles: jax.Array
    velocity_known: jax.Array
    margin: jax.Array
    reciprocal_fallback: jax.Array


@struct.dataclass
class History:
    """The last D+1 true states, newest first: positions, velocities [D+1, N, 2]."""

    positions: jax.Array
    velocities: jax.Array


def init_history(positions: jax.Array, velocities: jax.Array, delay: int) -> History:
    """A history of `delay` + 1 copies of the initial state."""
    tile = lambda x: jnp.broadcast_to(x, (delay + 1, *x.shape))
    return History(positions=tile(positions), velocities=tile(velocities))


def push_history(history: History, positions: jax.Array, velocities: jax.Array) -> History:
    """The history after one step: the new state first, the oldest dropped."""
    shift = lambda old, new: jnp.concatenate([new[None], old[:-1]], axis=0)
    return History(positions=shift(history.positions, positions),
                   velocities=shift(history.velocities, velocities))


def perfect(positions: jax.Array, velocities: jax.Array, obstacles: jax.Array) -> Sensed:
    """The true state as every observer's view (what the controller reads without one)."""
    n, m = positions.shape[0], obstacles.shape[0]
    return Sensed(positions=jnp.broadcast_to(positions, (n, n, 2)),
                  velocities=jnp.broadcast_to(velocities, (n, n, 2)),
                  obstacles=jnp.broadcast_to(obstacles, (n, m, 2)),
                  velocity_known=jnp.ones((n, n), bool),
                  margin=jnp.zeros((), positions.dtype),
                  reciprocal_fallback=jnp.zeros((), bool))


def perceive(key: jax.Array, history: History, obstacles: jax.Array,
             config: PerceptionConfig) -> Sensed:
    """Every observer's view of the newest state of `history` through `config`.

    Neighbours are seen ``config.delay`` steps late, with independent Gaussian noise per
    (observer, agent) and (observer, obstacle) and step; each neighbour's velocity is
    lost with probability ``config.drop``. Own position and velocity are exact. A
    config with every level 0 returns exactly :func:`perfect` of the current state.
    """
    current_p, current_v = history.positions[0], history.velocities[0]
    old_p, old_v = history.positions[config.delay], history.velocities[config.delay]
    n, m = current_p.shape[0], obstacles.shape[0]
    k_p, k_v, k_o, k_drop = jax.random.split(key, 4)
    dtype = current_p.dtype
    positions = jnp.broadcast_to(old_p, (n, n, 2))
    velocities = jnp.broadcast_to(old_v, (n, n, 2))
    seen_obstacles = jnp.broadcast_to(obstacles, (n, m, 2))
    # Python-level branches: a level of 0 adds no operation at all, so it is bit-exact.
    if config.position_noise > 0:
        positions = positions + config.position_noise * jax.random.normal(k_p, (n, n, 2), dtype)
        seen_obstacles = seen_obstacles + config.position_noise * jax.random.normal(
            k_o, (n, m, 2), dtype)
    if config.velocity_noise > 0:
        velocities = velocities + config.velocity_noise * jax.random.normal(
            k_v, (n, n, 2), dtype)
    if config.drop > 0:
        known = ~jax.random.bernoulli(k_drop, config.drop, (n, n))
    else:
        known = jnp.ones((n, n), bool)
    own = jnp.eye(n, dtype=bool)
    positions = jnp.where(own[..., None], current_p[None], positions)
    velocities = jnp.where(own[..., None], current_v[None], velocities)
    known = known | own
    velocities = jnp.where(known[..., None], velocities, 0.0)
    return Sensed(positions=positions, velocities=velocities, obstacles=seen_obstacles,
                  velocity_known=known, margin=jnp.asarray(config.margin, dtype),
                  reciprocal_fallback=jnp.asarray(config.drop_fallback == "reciprocal"))
