"""Why collisions happen although every QP was feasible: a post-hoc analysis of rollouts.

The CBF rows (DESIGN 1) are continuous-time conditions applied once per step of
``dt``, and agent i's row for neighbour j assumes j keeps its last velocity ``v_j``. Each
can let two disks overlap. For every *new* overlap (clear at t, overlapping at t + 1)
during a step where both agents' QPs were solved, this module names the cause:

* ``round_off`` -- shallower than DEPTH_TOLERANCE: float32 positions on a boundary the
  QP holds (h = 0, sliding along it), not a modelling failure;
* ``prediction`` -- the pair's continuous-time condition failed with the velocities
  actually applied: ``2 (p_i - p_j)^T (u_i - u_j) < -max(alpha_i(h), alpha_j(h))``.
  Agent i's row guarantees ``2 d^T u_i >= 2 d^T v_j - alpha_i(h)`` (velocity model), so
  this can only happen because j did not keep ``v_j`` (and i did not keep ``v_i``);
* ``discretisation`` -- the condition held, yet the step of length dt overshot:
  ``h(t + 1) = h + dt hdot + dt^2 |u_i - u_j|^2 < 0``;
* for obstacles (static) ``round_off``, ``discretisation``, or ``solver`` when the row
  itself was violated beyond the tolerance.

Overlaps that persist are counted separately (``overlap_steps``): once ``h < 0`` the
class-K term is 0 and no row pushes the disks apart.

Everything here is NumPy on DESIGN-4 rollout records (float64), independent of the
JAX code that produced them.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping

import numpy as np

# Row violations below this (m^2/s) are solver round-off, not a cause.
ROW_TOLERANCE = 1e-4
# Overlaps shallower than this (m) are float32 round-off of positions on a boundary that
# the QP holds exactly (h = 0, sliding along it); they are counted apart ("shallow").
DEPTH_TOLERANCE = 1e-4


def _alpha(h, zeta, eta):
    return np.where(h > 0, zeta * np.maximum(h, 0.0) ** eta, 0.0)


def collision_causes(record: Mapping[str, np.ndarray], sigma: float | None = None) -> dict:
    """Counts of overlaps and their causes in one rollout record (DESIGN 4).

    Returns a dict of ints: agent_steps, overlap_steps (pair-steps overlapping, agents and
    obstacles), new_agent, new_agent_feasible (new overlaps during steps whose QPs were
    solved), split into round_off (shallower than DEPTH_TOLERANCE), prediction and
    discretisation; the same for obstacles (new_obstacle, new_obstacle_feasible,
    obstacle_round_off, obstacle_discretisation, obstacle_solver); and floats (m):
    max_depth_agent, max_depth_obstacle (deepest new overlap with solved QPs, 0 if none),
    min_clearance (over every step, persisting overlaps included).
    """
    pos = np.asarray(record["positions"], np.float64)  # [T+1, N, 2]
    u = np.asarray(record["controls"], np.float64)  # [T, N, 2]
    feasible = np.asarray(record["feasible"], bool)  # [T, N]
    theta = np.asarray(record["cbf_params"], np.float64)  # [T, N, 4]
    obstacles = np.asarray(record["obstacles"], np.float64).reshape(-1, 2)
    radii = np.asarray(record["agent_radii"], np.float64)
    obstacle_radii = np.asarray(record["obstacle_radii"], np.float64)
    sigma = float(record["sigma"]) if sigma is None else sigma
    t_len, n = u.shape[:2]

    # Agent pairs.
    iu, ju = np.triu_indices(n, k=1)
    offset = pos[:, iu] - pos[:, ju]  # [T+1, P, 2]
    h = np.sum(offset**2, -1) - (radii[iu] + radii[ju]) ** 2  # [T+1, P]
    new = (h[:-1] >= 0) & (h[1:] < 0)
    both_feasible = feasible[:, iu] & feasible[:, ju]
    d = offset[:-1]
    h_dot = 2 * np.sum(d * (u[:, iu] - u[:, ju]), -1)
    alpha = np.maximum(_alpha(h[:-1], theta[:, iu, 0], theta[:, iu, 2]),
                       _alpha(h[:-1], theta[:, ju, 0], theta[:, ju, 2]))
    in_range = np.sqrt(np.sum(d**2, -1)) <= sigma
    condition_held = h_dot >= -alpha - ROW_TOLERANCE
    counted = new & both_feasible & in_range

    # Obstacles.
    off_o = pos[:, :, None, :] - obstacles[None, None]  # [T+1, N, M, 2]
    h_o = np.sum(off_o**2, -1) - (radii[:, None] + obstacle_radii[None]) ** 2
    new_o = (h_o[:-1] >= 0) & (h_o[1:] < 0)
    row_o = 2 * np.sum(off_o[:-1] * u[:, :, None, :], -1)
    alpha_o = _alpha(h_o[:-1], theta[:, :, 1, None], theta[:, :, 3, None])
    row_held = row_o >= -alpha_o - ROW_TOLERANCE
    counted_o = new_o & feasible[:, :, None]

    clearance = [np.sqrt(np.sum(offset**2, -1)) - (radii[iu] + radii[ju])]
    clearance.append(np.sqrt(np.sum(off_o**2, -1)) - (radii[:, None] + obstacle_radii[None]))
    min_clearance = min(float(c.min()) if c.size else np.inf for c in clearance)
    deep = counted & (-clearance[0][1:] > DEPTH_TOLERANCE)
    deep_o = counted_o & (-clearance[1][1:] > DEPTH_TOLERANCE)
    max_depth = lambda events, c: float(-c[1:][events].min()) if events.any() else 0.0
    return {
        "agent_steps": int(t_len * n),
        "overlap_steps": int(np.sum(h[1:] < 0) + np.sum(h_o[1:] < 0)),
        "new_agent": int(new.sum()),
        "new_agent_feasible": int(counted.sum()),
        "round_off": int(np.sum(counted & ~deep)),
        "prediction": int(np.sum(deep & ~condition_held)),
        "discretisation": int(np.sum(deep & condition_held)),
        "new_obstacle": int(new_o.sum()),
        "new_obstacle_feasible": int(counted_o.sum()),
        "obstacle_round_off": int(np.sum(counted_o & ~deep_o)),
        "obstacle_discretisation": int(np.sum(deep_o & row_held)),
        "obstacle_solver": int(np.sum(deep_o & ~row_held)),
        "max_depth_agent": max_depth(counted, clearance[0]),
        "max_depth_obstacle": max_depth(counted_o, clearance[1]),
        "min_clearance": min_clearance,
    }


def total_causes(per_episode: Iterable[Mapping[str, float]]) -> dict:
    """Sums over episodes (max / min for the depths / min_clearance), the episode count and
    episodes_with_collision (episodes with a new overlap beyond round-off, QPs solved)."""
    rows = list(per_episode)
    out = {k: sum(r[k] for r in rows) for k in rows[0]
           if k != "min_clearance" and not k.startswith("max_")}
    for k in rows[0]:
        if k.startswith("max_"):
            out[k] = max(r[k] for r in rows)
    out["min_clearance"] = min(r["min_clearance"] for r in rows)
    out["episodes"] = len(rows)
    out["episodes_with_collision"] = sum(
        1 for r in rows if r["prediction"] + r["discretisation"] + r["obstacle_discretisation"]
        + r["obstacle_solver"] > 0)
    return out
