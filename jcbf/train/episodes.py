"""Episode bookkeeping shared by every trainer (PPO, APG): the running sums of each
environment's current episode, the per-step episode record, auto-reset of finished
environments and the summary logged per update, so that their logs mean the same."""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from jcbf.model import env
from jcbf.rollout.metrics import spl_per_agent


@struct.dataclass
class EpisodeStats:
    """Running sums of the current episode of each environment (leading axis E).

    team_return [] (raw team reward), path_length [N] (m, up to reaching); whole [] bool:
    the episode started at step 0 (False for the first, staggered episode of each
    environment, which the trainers' initial runners cut short; the logs leave those out).
    """

    team_return: jax.Array
    path_length: jax.Array
    whole: jax.Array


def zero_stats(num_envs: int, num_agents: int, whole: bool = True) -> EpisodeStats:
    return EpisodeStats(team_return=jnp.zeros((num_envs,)),
                        path_length=jnp.zeros((num_envs, num_agents)),
                        whole=jnp.full((num_envs,), whole))


def track_episodes(stats: EpisodeStats, state, next_state, reward, done, info,
                   env_params: env.EnvParams):
    """The running episode sums after one step of E environments, and the step's episode
    record for :func:`episode_summary` (leading axis E everywhere). Shared by every
    trainer (PPO and APG), so that their logs mean the same."""
    agent_mask = env_params.agent_mask
    active = ~state.reached & agent_mask
    team_truncated = done & ~jnp.all(next_state.reached, axis=-1)
    speed = jnp.linalg.norm(info["controls"], axis=-1)
    stats = EpisodeStats(
        team_return=stats.team_return + jnp.sum(reward, axis=-1),
        path_length=stats.path_length + jnp.where(active, speed * env_params.dt, 0.0),
        whole=stats.whole)
    start_dist = jnp.linalg.norm(next_state.goals - next_state.starts, axis=-1)
    spl_agent = spl_per_agent(start_dist, stats.path_length, next_state.reached)
    num_real = jnp.maximum(jnp.sum(agent_mask), 1)
    episode = {
        "done": done,
        # The summaries count whole episodes only, not the staggered first ones.
        "counted": done & stats.whole,
        "truncated": team_truncated,
        "return": stats.team_return,
        "success": jnp.sum(next_state.reached & agent_mask, axis=-1) / num_real,
        "episode_success": jnp.all(next_state.reached, axis=-1),
        "spl": jnp.sum(jnp.where(agent_mask, spl_agent, 0.0), axis=-1) / num_real,
        "length": next_state.t,
        "infeasible": jnp.sum(active & ~info["feasible"], axis=-1),
        "collided": jnp.sum(active & info["collided"], axis=-1),
        "active": jnp.sum(active, axis=-1),
        "reward": jnp.sum(reward, axis=-1),
    }
    return stats, episode


def restart_done(key: jax.Array, next_state, stats: EpisodeStats, done, env_params):
    """Environments whose episode ended restart from a fresh layout (and fresh sums)."""
    fresh = jax.vmap(env.reset, in_axes=(0, None))(jax.random.split(key, done.shape[0]),
                                                   env_params)
    restart = lambda new, old: jnp.where(
        done.reshape(done.shape + (1,) * (old.ndim - 1)), new, old)
    next_state = jax.tree.map(restart, fresh, next_state)
    stats = jax.tree.map(restart, zero_stats(*stats.path_length.shape, whole=True), stats)
    return next_state, stats


def episode_summary(episodes: dict) -> dict:
    """Means over the whole episodes that ended during the rollout (NaN when none did;
    an environment's first episode, cut short by the staggered start, is left out)."""
    done = episodes["counted"]
    count = jnp.sum(done)
    mean_done = lambda x: jnp.where(count > 0, jnp.sum(jnp.where(done, x, 0.0)) / count,
                                    jnp.nan)
    return {
        "episodes": count,
        "episode_return": mean_done(episodes["return"]),
        "success": mean_done(episodes["success"]),
        "episode_success": mean_done(episodes["episode_success"].astype(jnp.float32)),
        "spl": mean_done(episodes["spl"]),
        "episode_length": mean_done(episodes["length"].astype(jnp.float32)),
        "truncated": mean_done(episodes["truncated"].astype(jnp.float32)),
        "infeasible_rate": jnp.sum(episodes["infeasible"])
        / jnp.maximum(jnp.sum(episodes["active"]), 1),
        "collision_rate": jnp.sum(episodes["collided"])
        / jnp.maximum(jnp.sum(episodes["active"]), 1),
        "reward_per_step": jnp.mean(episodes["reward"]),
    }
