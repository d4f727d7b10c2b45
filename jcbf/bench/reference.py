"""The research-code baseline of the benchmarks: a plain NumPy/Python loop, one QP per agent.

This is how a multi-agent CLF-CBF controller is usually written in research code: step the
episode in Python, and for every agent at every step build its CLF-CBF QP (DESIGN 1) with
NumPy and hand it to a conventional QP package: ``backend="cvxpy"`` builds a cvxpy
problem per agent and step and solves it (the most common way; cvxpy picks its default QP
solver, OSQP), ``backend="clarabel"`` calls the Clarabel interior-point solver directly
(float64, no modelling layer: a much faster, less common loop). It follows the semantics
of :mod:`jcbf.model.graph`, :func:`jcbf.model.cbf.agent_qp`,
:func:`jcbf.model.qp.inequality_form`, :mod:`jcbf.model.controller` and
:func:`jcbf.model.env.step` exactly, but shares no code with them, so that
``python -m jcbf.bench`` can check that it computes the same controls as the JAX
environment before it divides one speed by the other.

Per agent i and step: neighbours within sigma (agents: centre distance; obstacles: surface
distance), the QP in x = (u_x, u_y, delta)::

    min ||u||^2 + xi delta^2
    s.t. 2 (p_i - d_i) . u - delta <= -eps ||p_i - d_i||^2
         -2 (p_i - p_j) . u <= -2 (p_i - p_j) . v_j + zeta_a max(h_ij, 0)^eta_a  (neighbours j)
         -2 (p_i - o_l) . u <= zeta_o max(h_il, 0)^eta_o                         (neighbours l)
         |u_x|, |u_y| <= u_max

u = 0 for agents that reached their goal or whose QP is infeasible; then
``p <- p + dt u``, ``v <- u``, ``reached |= ||p - d|| <= goal_tol``.
"""

from __future__ import annotations

import numpy as np

from jcbf.bench.clarabel_qp import require_clarabel, settings


def agent_qp_matrices(i, positions, velocities, goals, agent_radii, obstacles,
                      obstacle_radii, cbf_params, *, sigma, eps, u_max, xi):
    """Agent i's QP as (P diag [3], A [R, 3], b [R]) with only the rows that apply."""
    p_i = positions[i]
    zeta_a, zeta_o, eta_a, eta_o = cbf_params
    rows, rhs = [], []
    to_goal = p_i - goals[i]
    rows.append([2.0 * to_goal[0], 2.0 * to_goal[1], -1.0])
    rhs.append(-eps * float(to_goal @ to_goal))
    for j in range(len(positions)):
        if j == i:
            continue
        off = p_i - positions[j]
        if np.sqrt(off @ off) > sigma:
            continue
        h = off @ off - (agent_radii[i] + agent_radii[j]) ** 2
        alpha = zeta_a * max(h, 0.0) ** eta_a if h > 0 else 0.0
        rows.append([-2.0 * off[0], -2.0 * off[1], 0.0])
        rhs.append(-2.0 * float(off @ velocities[j]) + alpha)
    for m in range(len(obstacles)):
        off = p_i - obstacles[m]
        if np.sqrt(off @ off) - obstacle_radii[m] > sigma:
            continue
        h = off @ off - (agent_radii[i] + obstacle_radii[m]) ** 2
        alpha = zeta_o * max(h, 0.0) ** eta_o if h > 0 else 0.0
        rows.append([-2.0 * off[0], -2.0 * off[1], 0.0])
        rhs.append(alpha)
    rows += [[1.0, 0.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, -1.0, 0.0]]
    rhs += [u_max] * 4
    return np.array([2.0, 2.0, 2.0 * xi]), np.array(rows), np.array(rhs)


def solve_qp(q, a, b):
    """Clarabel on ``min 0.5 x^T diag(q) x s.t. a x <= b``: (u [2], solved)."""
    clarabel, sp = require_clarabel("the reference loop")
    solver = clarabel.DefaultSolver(sp.csc_matrix(np.diag(q)), np.zeros(3), sp.csc_matrix(a),
                                    b, [clarabel.NonnegativeConeT(a.shape[0])],
                                    settings(clarabel))
    sol = solver.solve()
    status = str(sol.status)
    if status not in ("Solved", "AlmostSolved"):
        return np.zeros(2), False
    return np.asarray(sol.x[:2]), True


def solve_qp_cvxpy(q, a, b):
    """The same QP as a cvxpy problem, built and solved afresh: (u [2], solved)."""
    import cvxpy as cp

    x = cp.Variable(3)
    problem = cp.Problem(cp.Minimize(0.5 * cp.sum(cp.multiply(q, cp.square(x)))),
                         [a @ x <= b])
    problem.solve()
    if problem.status not in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE):
        return np.zeros(2), False
    return np.asarray(x.value[:2]), True


BACKENDS = {"cvxpy": solve_qp_cvxpy, "clarabel": solve_qp}


def controls(positions, velocities, goals, reached, agent_radii, obstacles, obstacle_radii,
             cbf_params, *, sigma, eps, u_max, xi, backend="clarabel"):
    """Every agent's control at one state: (u [N, 2], solved [N] bool); u = 0 for agents
    that reached their goal (solved) or whose QP is infeasible (not solved)."""
    n = len(positions)
    theta = np.broadcast_to(np.asarray(cbf_params, np.float64), (n, 4))
    u = np.zeros((n, 2))
    solved = np.ones(n, bool)
    for i in range(n):
        if reached[i]:
            continue
        q, a, b = agent_qp_matrices(i, positions, velocities, goals, agent_radii, obstacles,
                                    obstacle_radii, theta[i], sigma=sigma, eps=eps,
                                    u_max=u_max, xi=xi)
        u[i], solved[i] = BACKENDS[backend](q, a, b)
    return u, solved


def run_episode(positions, goals, obstacles, agent_radii, obstacle_radii, cbf_params,
                num_steps, *, dt, u_max, sigma, xi, eps, goal_tol, max_steps=None,
                backend="clarabel"):
    """Step one episode for `num_steps` steps (or until done) from rest at `positions`.

    All arrays are for the real agents/obstacles only (no padding); cbf_params [4] or
    [N, 4]. Returns (controls [T, N, 2], solved [T, N] bool, positions [T + 1, N, 2]).
    Steps after the episode ends (all reached, or max_steps) are frozen with u = 0.
    """
    p = np.array(positions, np.float64)
    goals = np.asarray(goals, np.float64)
    obstacles = np.asarray(obstacles, np.float64).reshape(-1, 2)
    agent_radii = np.asarray(agent_radii, np.float64)
    obstacle_radii = np.asarray(obstacle_radii, np.float64)
    n = len(p)
    v = np.zeros_like(p)
    reached = np.linalg.norm(p - goals, axis=1) <= goal_tol
    done = bool(np.all(reached))
    all_u = np.zeros((num_steps, n, 2))
    solved = np.ones((num_steps, n), bool)
    trace = [p.copy()]
    for t in range(num_steps):
        if not done:
            u, solved[t] = controls(p, v, goals, reached, agent_radii, obstacles,
                                    obstacle_radii, cbf_params, sigma=sigma, eps=eps,
                                    u_max=u_max, xi=xi, backend=backend)
            p = p + dt * u
            v = u
            reached = reached | (np.linalg.norm(p - goals, axis=1) <= goal_tol)
            done = bool(np.all(reached)) or (max_steps is not None and t + 1 >= max_steps)
            all_u[t] = u
        trace.append(p.copy())
    return all_u, solved, np.stack(trace)
