"""What each robot senses: the true state seen through a perception model
(:class:`jcbf.config.PerceptionConfig`: noise, delay, dropped messages, margin).

The controller and the policy take an optional :class:`Sensed` view; without one they
read the true state (perfect, instant sensing, the paper's assumption). Every array of a
view has a leading *observer* axis: ``positions[i, j]`` is where agent i believes agent j
is. An agent always knows its own state exactly (``positions[i, i] = p_i``).

A perception level is :class:`PerceptionParams`, arrays built from the typed
:class:`~jcbf.config.PerceptionConfig` (:func:`perception_params`), so that many levels
play in one compiled program (:func:`stack_levels`). The delay needs the last ``delay +
1`` true states: :class:`History` is a ring of them,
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


@struct.dataclass
class PerceptionParams:
    """A :class:`jcbf.config.PerceptionConfig` as arrays, so that one compiled program
    plays every level (vmap over a stack of them, :func:`stack_levels`).

    position_noise, velocity_noise [] (m, m/s); delay [] int32 (steps, < history);
    drop [] (probability); margin [] (m); reciprocal_fallback [] bool; history (static):
    the number of past states kept, at least delay + 1.
    """

    position_noise: jax.Array
    velocity_noise: jax.Array
    delay: jax.Array
    drop: jax.Array
    margin: jax.Array
    reciprocal_fallback: jax.Array
    history: int = struct.field(pytree_node=False, default=1)


def perception_params(config: PerceptionConfig, history: int | None = None
                      ) -> PerceptionParams:
    """`config` as arrays, keeping `history` past states (default delay + 1; ValueError
    naming ``delay`` when it does not fit)."""
    history = config.delay + 1 if history is None else int(history)
    if config.delay >= history:
        raise ValueError(f"delay ({config.delay}) must be below the history length "
                         f"({history})")
    f32 = lambda x: jnp.asarray(x, jnp.float32)
    return PerceptionParams(
        position_noise=f32(config.position_noise), velocity_noise=f32(config.velocity_noise),
        delay=jnp.asarray(config.delay, jnp.int32), drop=f32(config.drop),
        margin=f32(config.margin),
        reciprocal_fallback=jnp.asarray(config.drop_fallback == "reciprocal"),
        history=history)


def stack_levels(configs) -> PerceptionParams:
    """Several configs as one PerceptionParams with a leading [L] axis (one history long
    enough for the largest delay)."""
    configs = list(configs)
    if not configs:
        raise ValueError("give at least one perception config")
    history = max(c.delay for c in configs) + 1
    levels = [perception_params(c, history) for c in configs]
    return jax.tree.map(lambda *xs: jnp.stack(xs), *levels)


def perceive(key: jax.Array, history: History, obstacles: jax.Array,
             level: PerceptionParams) -> Sensed:
    """Every observer's view of the newest state of `history` at perception `level`.

    Neighbours are seen ``level.delay`` steps late, with independent Gaussian noise per
    (observer, agent) and (observer, obstacle) and step; each neighbour's velocity is
    lost with probability ``level.drop``. Own position and velocity are exact. At level
    0 every value equals the true state's exactly (noise 0 adds +0.0, nothing drops), so
    the episodes are bit-for-bit those without perception.
    """
    current_p, current_v = history.positions[0], history.velocities[0]
    old_p, old_v = history.positions[level.delay], history.velocities[level.delay]
    n, m = current_p.shape[0], obstacles.shape[0]
    k_p, k_v, k_o, k_drop = jax.random.split(key, 4)
    dtype = current_p.dtype
    positions = old_p[None] + level.position_noise * jax.random.normal(k_p, (n, n, 2), dtype)
    velocities = old_v[None] + level.velocity_noise * jax.random.normal(k_v, (n, n, 2), dtype)
    seen_obstacles = obstacles[None] + level.position_noise * jax.random.normal(
        k_o, (n, m, 2), dtype)
    own = jnp.eye(n, dtype=bool)
    known = ~jax.random.bernoulli(k_drop, level.drop, (n, n)) | own
    positions = jnp.where(own[..., None], current_p[None], positions)
    velocities = jnp.where(own[..., None], current_v[None], velocities)
    velocities = jnp.where(known[..., None], velocities, 0.0)
    return Sensed(positions=positions, velocities=velocities, obstacles=seen_obstacles,
                  velocity_known=known, margin=level.margin.astype(dtype),
                  reciprocal_fallback=level.reciprocal_fallback)
