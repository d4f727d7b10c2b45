"""Episode metrics from raw trajectories (DESIGN section 2), in pure ``jax.numpy``.

Metrics are computed from what the agents did (positions, applied controls, feasibility
and reaching flags), never from rewards, so that any rollout file can be re-scored.

:func:`episode_metrics` scores one episode and is ``jit``- and ``vmap``-able: shapes are
static, padding agents/obstacles are masked out, and the episode's real length may be a
traced integer, so a batch of untrimmed trajectories (the env freezes after ``done``) can
be scored in one call with :func:`batch_metrics`. :func:`summarize` turns a batch into
JSON-ready means and standard deviations; :func:`metrics_from_record` scores a DESIGN-4
rollout record.

Units: metres for positions, radii, path lengths and clearances; metres per second for
controls; steps for ``steps_to_goal``. Every metric is a float32 scalar (the counts
``collisions`` and ``steps_to_goal`` are exact integers stored as float32, so that a metrics
dict stacks, averages and serialises uniformly).
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import jax
import jax.numpy as jnp
import numpy as np

from jcbf.common.arrays import masked_mean, safe_norm

METRIC_KEYS: tuple[str, ...] = (
    "success",
    "episode_success",
    "spl",
    "pct_speed",
    "collisions",
    "deep_collisions",
    "min_clearance",
    "infeasible_rate",
    "steps_to_goal",
    "path_length",
)

# A collision counts as deep when the disks overlap by more than this (m): shallower
# overlaps are the integration error of a discrete step at the CBF boundary.
DEEP_COLLISION_DEPTH = 1e-3
# Episodes with at most this many pair gaps (steps x pairs) reduce them all at once.
VECTORISED_GAPS = 1 << 24

# Returned as min_clearance when there is no pair to measure (one agent, no obstacles):
# a large finite number keeps means and JSON finite where +inf would not.
NO_PAIR_CLEARANCE = 1e6


def spl_per_agent(straight: jax.Array, path: jax.Array, reached: jax.Array) -> jax.Array:
    """SPL's per-agent term ``S_i l_i / max(l_i, P_i)`` (Anderson et al. 2018; DESIGN 2).

    straight l_i, path P_i (m) and reached S_i, all [..., N]. An agent that starts at its
    goal (l_i = 0) scores S_i: its shortest path is no path.
    """
    s = reached.astype(jnp.float32)
    has_dist = straight > 0
    denom = jnp.where(has_dist, jnp.maximum(straight, path), 1.0)
    return s * jnp.where(has_dist, straight / denom, 1.0)


def episode_metrics(
    positions,
    controls,
    feasible,
    reached,
    goals,
    obstacles,
    agent_radii,
    obstacle_radii,
    u_max,
    *,
    agent_mask=None,
    obstacle_mask=None,
    num_steps=None,
    max_steps=None,
) -> dict[str, jax.Array]:
    """DESIGN-2 metrics of one episode.

    Args:
      positions: [T+1, N, 2] p_i(t), t = 0..T (m).
      controls: [T, N, 2] applied u_i(t) (m/s), zero where infeasible or reached.
      feasible: [T, N] bool, QP feasibility at step t.
      reached: [T+1, N] bool, within goal_tol at t (sticky).
      goals: [N, 2] (m).
      obstacles: [M, 2] obstacle centres (m); M may be 0.
      agent_radii: [N] (m).
      obstacle_radii: [M] (m).
      u_max: scalar per-axis control bound (m/s).
      agent_mask: [N] bool, False for padding agents (ignored everywhere). Default all True.
      obstacle_mask: [M] bool, False for padding obstacles. Default all True.
      num_steps: int scalar, possibly traced: the real length T_real <= T. Steps
        t >= T_real and positions at t > T_real are ignored. Default T.
      max_steps: int scalar, the value of ``steps_to_goal`` when not every agent reached.
        Default T.

    Returns:
      dict of float32 scalars, keys :data:`METRIC_KEYS`:
        success: fraction of real agents with reached[T_real].
        episode_success: 1.0 if every real agent reached, else 0.0.
        spl: mean_i S_i l_i / max(l_i, P_i), l_i = ||d_i - p_i(0)||, P_i the path length;
          S_i where l_i == 0.
        pct_speed: mean over agents of the mean over the valid steps with reached[t] False
          of ||u_i(t)|| / (sqrt(2) u_max); agents without such steps are left out; 0 if none.
        collisions: number of (time t in 0..T_real, pair) with agent-agent distance
          < R_i + R_j (i < j) or agent-obstacle distance < R_i + R_l.
        deep_collisions: the same count for overlaps deeper than
          :data:`DEEP_COLLISION_DEPTH` (distance < radii - 1 mm).
        min_clearance: smallest pair distance minus the sum of radii over those times;
          :data:`NO_PAIR_CLEARANCE` when there are no pairs.
        infeasible_rate: fraction of valid agent-steps, among agents not yet reached at t,
          whose QP was infeasible; 0 if none.
        steps_to_goal: first t <= T_real at which every real agent is reached, else max_steps.
        path_length: mean over real agents of P_i = sum_t ||p_i(t+1) - p_i(t)|| (m).
    """
    positions = jnp.asarray(positions, dtype=jnp.float32)
    controls = jnp.asarray(controls, dtype=jnp.float32)
    feasible = jnp.asarray(feasible, dtype=bool)
    reached = jnp.asarray(reached, dtype=bool)
    goals = jnp.asarray(goals, dtype=jnp.float32)
    obstacles = jnp.asarray(obstacles, dtype=jnp.float32).reshape(-1, 2)
    agent_radii = jnp.asarray(agent_radii, dtype=jnp.float32)
    obstacle_radii = jnp.asarray(obstacle_radii, dtype=jnp.float32).reshape(-1)
    u_max = jnp.asarray(u_max, dtype=jnp.float32)

    t_plus_1, n, _ = positions.shape
    t_max = t_plus_1 - 1
    m = obstacles.shape[0]
    agent_mask = jnp.ones((n,), bool) if agent_mask is None else jnp.asarray(agent_mask, bool)
    obstacle_mask = (
        jnp.ones((m,), bool) if obstacle_mask is None else jnp.asarray(obstacle_mask, bool)
    )
    t_real = jnp.clip(jnp.asarray(t_max if num_steps is None else num_steps, jnp.int32), 0, t_max)
    max_steps = jnp.asarray(t_max if max_steps is None else max_steps, jnp.float32)

    time_valid = jnp.arange(t_plus_1) <= t_real  # [T+1], positions
    step_valid = jnp.arange(t_max) < t_real  # [T], controls and transitions
    agent_steps = step_valid[:, None] & agent_mask[None, :]  # [T, N]

    reached_end = reached[t_real] & agent_mask  # [N]
    success = masked_mean(reached_end.astype(jnp.float32), agent_mask)
    episode_success = jnp.all(reached_end | ~agent_mask).astype(jnp.float32)

    # Path length and SPL. Reached agents stay put, so summing every valid step gives the
    # length "up to reaching" of DESIGN 2.
    step_len = safe_norm(positions[1:] - positions[:-1])  # [T, N]
    path = jnp.sum(jnp.where(agent_steps, step_len, 0.0), axis=0)  # [N]
    straight = safe_norm(goals - positions[0])  # [N]
    spl = masked_mean(spl_per_agent(straight, path, reached_end), agent_mask)
    path_length = masked_mean(path, agent_mask)

    # Speed and infeasibility over the agent-steps before reaching.
    moving = agent_steps & ~reached[:-1]  # [T, N]
    # A non-positive u_max is not a valid model, but must not turn the metric into inf/NaN.
    full_speed = jnp.where(u_max > 0, math.sqrt(2.0) * u_max, 1.0)
    speed = safe_norm(controls) / full_speed  # [T, N]
    per_agent_speed = masked_mean(speed, moving, axis=0)  # [N]
    pct_speed = masked_mean(per_agent_speed, jnp.any(moving, axis=0))
    infeasible_rate = masked_mean((~feasible).astype(jnp.float32), moving)

    # Pairwise clearances at every valid time. Above VECTORISED_GAPS gaps in all, one time
    # step at a time (lax.map), so that memory is O(N^2) rather than O(T N^2): at 1,024
    # agents and 500 steps the whole [T+1, N (N - 1) / 2] array would take gigabytes.
    # Both paths give the same counts and minimum (exact integer sums and a min).
    i_idx, j_idx = np.triu_indices(n, k=1)  # static: pairs i < j
    pair_radii = agent_radii[i_idx] + agent_radii[j_idx]  # [P]
    pair_real = agent_mask[i_idx] & agent_mask[j_idx]  # [P]
    obstacle_radii_sum = agent_radii[:, None] + obstacle_radii[None, :]  # [N, M]
    obstacle_real = agent_mask[:, None] & obstacle_mask[None, :]  # [N, M]
    big = jnp.float32(NO_PAIR_CLEARANCE)

    def gaps_at(args):
        p_t, valid_t = args  # [N, 2], []
        aa_gap = safe_norm(p_t[i_idx] - p_t[j_idx]) - pair_radii  # [P]
        aa_valid = valid_t & pair_real
        ao_gap = safe_norm(p_t[:, None, :] - obstacles[None, :, :]) - obstacle_radii_sum
        ao_valid = valid_t & obstacle_real
        count_below = lambda depth: (jnp.sum(aa_valid & (aa_gap < -depth))
                                     + jnp.sum(ao_valid & (ao_gap < -depth)))
        least = jnp.minimum(jnp.min(jnp.where(aa_valid, aa_gap, big), initial=big),
                            jnp.min(jnp.where(ao_valid, ao_gap, big), initial=big))
        return count_below(0.0), count_below(DEEP_COLLISION_DEPTH), least

    if t_plus_1 * (len(i_idx) + n * m) <= VECTORISED_GAPS:  # small: all steps at once
        below, deep_below, least = jax.vmap(gaps_at)((positions, time_valid))
    else:
        below, deep_below, least = jax.lax.map(gaps_at, (positions, time_valid))
    collisions = jnp.sum(below)
    deep_collisions = jnp.sum(deep_below)
    min_clearance = jnp.min(least, initial=big)

    # First time every real agent is in.
    all_in = jnp.all(reached | ~agent_mask[None, :], axis=1) & time_valid  # [T+1]
    steps_to_goal = jnp.where(jnp.any(all_in), jnp.argmax(all_in).astype(jnp.float32), max_steps)

    out = {
        "success": success,
        "episode_success": episode_success,
        "spl": spl,
        "pct_speed": pct_speed,
        "collisions": collisions,
        "deep_collisions": deep_collisions,
        "min_clearance": min_clearance,
        "infeasible_rate": infeasible_rate,
        "steps_to_goal": steps_to_goal,
        "path_length": path_length,
    }
    return {k: jnp.asarray(v, jnp.float32) for k, v in out.items()}


def batch_metrics(
    positions,
    controls,
    feasible,
    reached,
    goals,
    obstacles,
    agent_radii,
    obstacle_radii,
    u_max,
    *,
    agent_mask=None,
    obstacle_mask=None,
    num_steps=None,
    max_steps=None,
) -> dict[str, jax.Array]:
    """:func:`episode_metrics` mapped over a leading batch axis B.

    The trajectory arrays, ``goals`` and ``obstacles`` carry the batch axis
    ([B, T+1, N, 2], ..., [B, N, 2], [B, M, 2]). The others may be shared or batched, told
    apart by rank: radii and masks [N]/[M] or [B, N]/[B, M]; ``u_max``, ``num_steps``,
    ``max_steps`` scalars or [B]. Returns a dict of [B] float32 arrays.
    """
    # Rank of each argument when it is not batched; one more means it carries the axis.
    unbatched_rank = {
        "agent_radii": 1,
        "obstacle_radii": 1,
        "u_max": 0,
        "agent_mask": 1,
        "obstacle_mask": 1,
        "num_steps": 0,
        "max_steps": 0,
    }
    optional = {
        "agent_radii": agent_radii,
        "obstacle_radii": obstacle_radii,
        "u_max": u_max,
        "agent_mask": agent_mask,
        "obstacle_mask": obstacle_mask,
        "num_steps": num_steps,
        "max_steps": max_steps,
    }
    shared, batched = {}, {}
    for name, value in optional.items():
        if value is None:
            continue
        value = jnp.asarray(value)
        (batched if value.ndim == unbatched_rank[name] + 1 else shared)[name] = value

    def one(pos, ctl, fea, rea, goa, obs, extra):
        kw = {**shared, **extra}
        return episode_metrics(
            pos,
            ctl,
            fea,
            rea,
            goa,
            obs,
            kw.pop("agent_radii"),
            kw.pop("obstacle_radii"),
            kw.pop("u_max"),
            **kw,
        )

    return jax.vmap(one)(positions, controls, feasible, reached, goals, obstacles, batched)


def summarize(batch: Mapping[str, jax.Array | np.ndarray]) -> dict[str, dict[str, float]]:
    """Mean and (population) standard deviation over the batch of each metric.

    Args:
      batch: metric name -> [B] values, e.g. from :func:`batch_metrics`.

    Returns:
      ``{name: {"mean": float, "std": float}}``, plain Python floats (JSON-ready).
    """
    out = {}
    for name, values in batch.items():
        arr = np.asarray(values, dtype=np.float64).reshape(-1)
        if arr.size == 0:
            raise ValueError(f"metric '{name}' has no values to summarize")
        out[name] = {"mean": float(arr.mean()), "std": float(arr.std())}
    return out


# Compiling once per record shape is far cheaper than running the few dozen ops eagerly.
_episode_metrics_jit = jax.jit(episode_metrics)


def metrics_from_record(record: Mapping[str, np.ndarray]) -> dict[str, float]:
    """Metrics of a DESIGN-4 rollout record (trimmed: T is the episode's real length).

    ``max_steps`` is not stored in a record; an episode that did not finish was cut at
    max_steps, which is then its T, so the default (T) is right.
    """
    metrics = _episode_metrics_jit(
        record["positions"],
        record["controls"],
        record["feasible"],
        record["reached"],
        record["goals"],
        record["obstacles"],
        record["agent_radii"],
        record["obstacle_radii"],
        record["u_max"],
    )
    return {k: float(v) for k, v in metrics.items()}
