"""The static-trap theorem (README, "Failure causes"), tested on the exact solver.

Claim: when every CBF row of an agent's QP is static (obstacles, and neighbours at rest,
v_j = 0), u = 0 is feasible (each row's right-hand side -alpha(h) is <= 0 for h >= 0),
and any u with (p - d)^T u >= 0 costs at least xi (eps V)^2, the cost of u = 0. So the
optimum is u* = 0 or strictly decreases V = ||p - d||^2, for *every* class-K parameter in
the box: no CBF gain can push an agent uphill, and an agent stopped by static rows stays
stopped. Hypothesis draws random static layouts, goals and gains; the QP of every agent
is solved and must satisfy the claim up to float32 tolerance.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from conftest import make_scenario
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from jcbf.config import ETA_RANGE, ZETA_RANGE
from jcbf.model import env, qp
from jcbf.model.controller import clf_cbf_controls

N, M = 4, 4  # fixed sizes: one compiled program for every example
RADIUS, OBSTACLE_RADIUS = 0.15, 0.5
PARAMS = env.make_env_params(make_scenario(
    [[3.0 * i, 0.0] for i in range(N)], [[3.0 * i, 1.0] for i in range(N)],
    [[3.0 * k, 5.0] for k in range(M)]))


@jax.jit
def controls_at_rest(positions, goals, obstacles, theta):
    state = env.EnvState(positions=positions, velocities=jnp.zeros_like(positions),
                         goals=goals, starts=positions, obstacles=obstacles,
                         reached=jnp.zeros(N, bool), t=jnp.zeros((), jnp.int32),
                         done=jnp.zeros((), bool))
    return clf_cbf_controls(state, theta, PARAMS)


@st.composite
def static_problems(draw):
    """Agents and obstacles on a jittered 3 x 3 grid (cells shuffled), so that no two
    overlap (h > 0 everywhere) and every kind of neighbourhood occurs; random goals and
    gains in the box."""
    pitch = draw(st.floats(1.1, 1.8))
    cells = draw(st.permutations(range(9)))[: N + M]
    jitter = st.floats(-0.2, 0.2)
    points = np.asarray([[pitch * (c % 3 - 1) + draw(jitter), pitch * (c // 3 - 1)
                          + draw(jitter)] for c in cells])
    goal = st.tuples(st.floats(-4.0, 4.0), st.floats(-4.0, 4.0))
    goals = np.asarray(draw(st.lists(goal, min_size=N, max_size=N)))
    zeta = st.floats(*ZETA_RANGE)
    eta = st.floats(*ETA_RANGE)
    theta = np.asarray([[draw(zeta), draw(zeta), draw(eta), draw(eta)] for _ in range(N)])
    return points[:N], goals, points[N:], theta


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(static_problems())
def test_static_rows_never_push_an_agent_uphill(problem):
    agents, goals, obstacles, theta = (jnp.asarray(x, jnp.float32) for x in problem)
    controls = controls_at_rest(agents, goals, obstacles, theta)
    status = np.asarray(controls.status)
    # u = 0 is feasible, so every QP is solved.
    assert np.all(status == qp.SOLVED), status
    u = np.asarray(controls.u, np.float64)
    to_goal = np.asarray(goals, np.float64) - np.asarray(agents, np.float64)
    rate = np.sum(to_goal * u, axis=-1)  # -dV/dt / 2: > 0 means moving towards the goal
    scale = np.linalg.norm(to_goal, axis=-1) * PARAMS.u_max
    tol = 1e-5 * (1.0 + scale)
    assert np.all(rate >= -tol), rate
    # And u* costs no more than u = 0 (feasible here), whose cost is xi (eps V)^2: so a
    # nonzero u* is strictly downhill (otherwise its slack alone would cost as much).
    eps, xi = float(PARAMS.eps), float(PARAMS.xi)
    v = np.sum(to_goal ** 2, axis=-1)
    cost = np.sum(u ** 2, axis=-1) + xi * np.maximum(0.0, eps * v - 2.0 * rate) ** 2
    zero_cost = xi * (eps * v) ** 2
    assert np.all(cost <= zero_cost * (1 + 1e-4) + 1e-6), (cost, zero_cost)
