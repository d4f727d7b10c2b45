"""Tests of jcbf.model.cbf: barrier values, the class-K function, and the QP rows.

The rows are checked against the paper's inequalities (DESIGN 1) written out here in
NumPy: a control satisfies a row in the solver's ``g . u <= h`` form iff it satisfies the
corresponding CBF / CLF inequality.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from jcbf.model import qp
from jcbf.model.cbf import agent_qp, barrier, class_k


def test_barrier_hand_values():
    assert math.isclose(float(barrier(jnp.zeros(2), jnp.array([3.0, 4.0]), 0.15, 0.5)),
                        25.0 - 0.65**2, rel_tol=1e-6)
    # Touching disks: h = 0; overlapping: h < 0.
    assert abs(float(barrier(jnp.zeros(2), jnp.array([0.3, 0.0]), 0.15, 0.15))) < 1e-7
    assert float(barrier(jnp.zeros(2), jnp.array([0.1, 0.0]), 0.15, 0.15)) < 0
    # Broadcast over the leading axis of p_j with per-item radii.
    h = barrier(jnp.array([1.0, 1.0]), jnp.array([[1.0, 3.0], [4.0, 5.0]]), 0.15,
                jnp.array([0.15, 0.5]))
    np.testing.assert_allclose(h, [4.0 - 0.09, 25.0 - 0.4225], rtol=1e-6)


def test_class_k_values():
    np.testing.assert_allclose(class_k(jnp.array(2.0), 3.0, 1.5), 3.0 * 2.0**1.5, rtol=1e-6)
    np.testing.assert_allclose(class_k(jnp.array(0.5), 0.1, 1.0), 0.05, rtol=1e-6)
    np.testing.assert_allclose(class_k(jnp.array(0.5), 10.0, 2.0), 2.5, rtol=1e-6)
    assert float(class_k(jnp.array(0.0), 2.0, 1.3)) == 0.0
    assert float(class_k(jnp.array(-0.7), 2.0, 1.3)) == 0.0


def test_class_k_gradients_finite_at_and_below_zero():
    grad = jax.grad(lambda h, z, e: class_k(h, z, e), argnums=(0, 1, 2))
    for h in (0.0, -0.3, -1e-8):
        for eta in (1.0, 1.5, 2.0):
            g = [float(x) for x in grad(jnp.float32(h), jnp.float32(2.0), jnp.float32(eta))]
            assert all(math.isfinite(x) for x in g), (h, eta, g)
            assert g == [0.0, 0.0, 0.0]
    # Above zero: d/dh = zeta eta h^(eta-1), d/dzeta = h^eta, d/deta = zeta h^eta ln h.
    h, z, e = 0.7, 2.0, 1.4
    g = grad(jnp.float32(h), jnp.float32(z), jnp.float32(e))
    np.testing.assert_allclose(
        [float(x) for x in g],
        [z * e * h ** (e - 1), h**e, z * h**e * math.log(h)], rtol=1e-5)


# ---------------------------------------------------------------------------------------
# Rows versus the paper's inequalities
# ---------------------------------------------------------------------------------------

N, M = 3, 2
EPS, U_MAX, XI = 1.0, 0.5, 10.0

build = jax.jit(lambda *args: agent_qp(*args, eps=EPS, u_max=U_MAX, xi=XI))

coord = st.floats(-3.0, 3.0, allow_nan=False, width=32)
point = st.tuples(coord, coord)
vel = st.tuples(st.floats(-0.5, 0.5, width=32), st.floats(-0.5, 0.5, width=32))


@settings(max_examples=60, deadline=None)
@given(
    p_i=point, goal=point,
    others=st.lists(point, min_size=N, max_size=N),
    vels=st.lists(vel, min_size=N, max_size=N),
    obstacles=st.lists(point, min_size=M, max_size=M),
    nbr_a=st.lists(st.booleans(), min_size=N, max_size=N),
    nbr_o=st.lists(st.booleans(), min_size=M, max_size=M),
    theta=st.tuples(st.floats(0.1, 10.0), st.floats(0.1, 10.0), st.floats(1.0, 2.0),
                    st.floats(1.0, 2.0)),
    u=st.tuples(st.floats(-1.0, 1.0), st.floats(-1.0, 1.0)),
    delta=st.floats(-50.0, 50.0),
)
def test_rows_equal_paper_inequalities(p_i, goal, others, vels, obstacles, nbr_a, nbr_o,
                                       theta, u, delta):
    r_i, r_a, r_o = 0.15, np.array([0.15, 0.2, 0.1]), np.array([0.5, 0.3])
    f = lambda x: jnp.asarray(np.asarray(x, np.float32))
    prob = build(f(p_i), f(goal), f(r_i), f(others), f(vels), f(r_a), jnp.array(nbr_a),
                 f(obstacles), f(r_o), jnp.array(nbr_o), f(theta))
    za, zo, ea, eo = theta
    p, d, u_ = (np.asarray(x, np.float64) for x in (p_i, goal, u))
    x = np.array([u[0], u[1], delta])
    qv, a, b, mask = (np.asarray(v, np.float64) for v in qp.inequality_form(prob))
    mask = mask.astype(bool)

    def check(row, lhs, rhs, scale):
        # Row k of A x <= b holds iff lhs >= rhs (or lhs <= rhs for the CLF), away from
        # the float32 rounding band at equality.
        margin = lhs - rhs
        assume(abs(margin) > 1e-4 * scale)
        assert (a[row] @ x <= b[row]) == (margin >= 0)

    # CLF: 2 (p - d)^T u + eps V <= delta, i.e. delta - (2 (p-d)^T u + eps V) >= 0.
    v = np.sum((p - d) ** 2)
    check(0, delta, 2 * (p - d) @ u_ + EPS * v, 1 + abs(delta) + v)
    # Agent rows: 2 (p - p_j)^T u >= 2 (p - p_j)^T v_j - zeta_a max(h, 0)^eta_a.
    for j in range(N):
        pj, vj = np.asarray(others[j], float), np.asarray(vels[j], float)
        h = np.sum((p - pj) ** 2) - (r_i + r_a[j]) ** 2
        lhs = 2 * (p - pj) @ u_
        rhs = 2 * (p - pj) @ vj - za * max(h, 0.0) ** ea
        assert mask[1 + j] == nbr_a[j]
        if nbr_a[j]:
            check(1 + j, lhs, rhs, 1 + abs(lhs) + abs(rhs))
        else:
            np.testing.assert_array_equal(a[1 + j], 0.0)  # inactive: satisfied by all x
            assert b[1 + j] > 0
    # Obstacle rows: 2 (p - o_l)^T u >= - zeta_o max(h, 0)^eta_o.
    for k in range(M):
        o = np.asarray(obstacles[k], float)
        h = np.sum((p - o) ** 2) - (r_i + r_o[k]) ** 2
        lhs, rhs = 2 * (p - o) @ u_, -zo * max(h, 0.0) ** eo
        assert mask[1 + N + k] == nbr_o[k]
        if nbr_o[k]:
            check(1 + N + k, lhs, rhs, 1 + abs(lhs) + abs(rhs))
        else:
            np.testing.assert_array_equal(a[1 + N + k], 0.0)
    # Box rows and the objective.
    box = a[1 + N + M:] @ x <= b[1 + N + M:]
    assert box.tolist() == [u[0] <= U_MAX, -u[0] <= U_MAX, u[1] <= U_MAX, -u[1] <= U_MAX]
    assert mask[1 + N + M:].all() and mask[0]
    np.testing.assert_allclose(0.5 * x @ (qv * x), u_ @ u_ + XI * delta**2, rtol=1e-5)


def test_rows_hand_case():
    # Agent at the origin, neighbour at (1, 0) moving at it with v = (-0.5, 0), zeta = 2,
    # eta = 1: 2 (-1) u_x >= 2 (-1)(-0.5) - 2 (1 - 0.09), i.e. u_x <= 0.41.
    prob = agent_qp(
        jnp.zeros(2), jnp.array([3.0, 0.0]), 0.15, jnp.array([[1.0, 0.0]]),
        jnp.array([[-0.5, 0.0]]), jnp.array([0.15]), jnp.array([True]),
        jnp.array([[0.0, -1.0]]), jnp.array([0.5]), jnp.array([True]),
        jnp.array([2.0, 3.0, 1.0, 2.0]), eps=EPS, u_max=U_MAX, xi=XI)
    np.testing.assert_allclose(prob.cbf_g[0], [2.0, 0.0])
    np.testing.assert_allclose(prob.cbf_h[0], 0.82, rtol=1e-6)  # 2 u_x <= 0.82
    # Obstacle at (0, -1), R = 0.5: h = 1 - 0.4225; 2 u_y >= -3 h^2 -> -2 u_y <= 3 h^2.
    np.testing.assert_allclose(prob.cbf_g[1], [0.0, -2.0])
    np.testing.assert_allclose(prob.cbf_h[1], 3.0 * 0.5775**2, rtol=1e-5)
    # CLF: 2 (p - d) = (-6, 0), -eps V = -9.
    np.testing.assert_allclose(prob.clf_a, [-6.0, 0.0])
    np.testing.assert_allclose(prob.clf_b, -9.0)


def test_reciprocal_rows_drop_the_velocity_and_halve_the_barrier_term():
    # The hand case above under the reciprocal model: 2 (-1) u_x >= -(2 (1 - 0.09)) / 2,
    # i.e. 2 u_x <= 0.91 whatever the neighbour's velocity; the obstacle row is unchanged.
    args = (jnp.zeros(2), jnp.array([3.0, 0.0]), 0.15, jnp.array([[1.0, 0.0]]),
            jnp.array([[-0.5, 0.0]]), jnp.array([0.15]), jnp.array([True]),
            jnp.array([[0.0, -1.0]]), jnp.array([0.5]), jnp.array([True]),
            jnp.array([2.0, 3.0, 1.0, 2.0]))
    prob = agent_qp(*args, eps=EPS, u_max=U_MAX, xi=XI, velocity_weight=0.0,
                    barrier_share=0.5)
    np.testing.assert_allclose(prob.cbf_g[0], [2.0, 0.0])
    np.testing.assert_allclose(prob.cbf_h[0], 0.91, rtol=1e-6)
    np.testing.assert_allclose(prob.cbf_h[1], 3.0 * 0.5775**2, rtol=1e-5)
