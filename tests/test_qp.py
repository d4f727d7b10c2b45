"""The QP interface and the reference solver (jaxopt BoxOSQP) against independent truth.

Truth comes from Clarabel in float64 (jcbf.bench.clarabel_qp), from the KKT conditions,
and from finite differences. The exact solver has its own file (test_qp_exact.py).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import USER_CODEGEN
from hypothesis import given, settings
from hypothesis import strategies as st

from jcbf.bench import clarabel_qp, instances
from jcbf.config import SolverConfig
from jcbf.model import cbf, qp
from jcbf.model.qp import kkt

OSQP = SolverConfig(name="osqp")
NUM_AUDIT = 400  # instances; the rates below were measured on exactly these (seed 7)
_solve_one = jax.jit(lambda q, a, b, m: qp.solve_inequality_form(q, a, b, m, OSQP))
# One program for every hand-built problem of the same shape (a new lambda per test would
# trace and compile it again); its traces are counted for the compile-once test.
_SOLVE_TRACES = []


def _counted_solve(problem):
    _SOLVE_TRACES.append(1)
    return qp.solve(problem, OSQP)


_solve_problem = jax.jit(_counted_solve)


@pytest.fixture(scope="module")
def batched_osqp():
    return jax.jit(jax.vmap(lambda q, a, b, m: qp.solve_inequality_form(q, a, b, m, OSQP)))


@pytest.fixture(scope="module")
def audit(batched_osqp):
    probs = instances.random_problems(np.random.default_rng(7), NUM_AUDIT)
    args = tuple(jnp.asarray(probs[k]) for k in ("q", "a", "b", "mask"))
    # The audit measures the solver users run: XLA's default LLVM level (3) and CPU emitters,
    # not the suite's level 0 and legacy emitters (conftest). The rates move with the ADMM
    # iterates' last bits: on the 2-core CPU, 15 feasible instances end unconverged at
    # level 3 and 19 at level 0.
    solve = batched_osqp.lower(*args).compile(
        compiler_options={"xla_backend_optimization_level": 3, **USER_CODEGEN})
    x, lam, status = jax.device_get(solve(*args))
    rows = []
    for i in range(NUM_AUDIT):
        args = [probs[k][i].astype(np.float64) for k in ("q", "a", "b", "mask")]
        margin = clarabel_qp.feasibility_margin(args[1], args[2], args[3])
        x_ref, _ = clarabel_qp.reference_solve(*args) if margin > 0 else (None, False)
        rows.append((args, margin, x_ref))
    return probs, x, lam, status, rows


def test_solutions_agree_with_clarabel(audit):
    probs, x, _, status, rows = audit
    compared = 0
    for i, (_, margin, x_ref) in enumerate(rows):
        if margin > 1e-6 and status[i] == qp.SOLVED:
            np.testing.assert_allclose(x[i][:2], x_ref[:2], atol=1e-4, err_msg=f"instance {i}")
            compared += 1
    assert compared >= 300


def test_kkt_conditions_hold_on_solved_instances(audit):
    """Polished solutions meet KKT to f32 round-off; the few ADMM iterates returned
    unpolished (their active set did not polish) meet it to ADMM's tolerance."""
    probs, x, lam, status, rows = audit
    checked = strict = 0
    for i, (args, _, _) in enumerate(rows):
        if status[i] != qp.SOLVED:
            continue
        q, a, b, mask = args
        a_n, b_n, scale = (np.asarray(v, np.float64) for v in kkt.normalize_rows(a, b))
        lam_n = lam[i] / scale
        slack = np.where(mask, b_n - a_n @ x[i], 0.0)
        stationarity = np.abs(q * x[i] + a_n.T @ (lam_n * mask)).max()
        complementarity = np.abs(lam_n * slack).max()
        size = max(1.0, np.abs(q * x[i]).max())
        assert slack.min() >= -2e-3, f"instance {i}: primal violation {slack.min()}"
        assert lam_n.min() >= -1e-6
        assert stationarity <= 5e-2 * size, i
        assert complementarity <= 5e-2 * max(1.0, lam_n.max()), i
        strict += (slack.min() >= -1e-5 and stationarity <= 1e-4 * size
                   and complementarity <= 1e-4 * max(1.0, lam_n.max()))
        checked += 1
    assert checked >= 300
    assert strict >= 0.95 * checked, (strict, checked)


def test_false_flag_and_miss_rates_are_bounded_at_measured(audit):
    """Measured on these 400 instances (2-core CPU, XLA's default level): 0 false flags,
    15 unconverged feasible, 4 misses (all unconverged, none 'solved'). The unconverged
    count follows the iterates' rounding (19 with LLVM's passes off, on the same CPU), so
    its bound is 5% of the instances; the others leave room for a wobble of one or two."""
    _, _, _, status, rows = audit
    feasible = np.array([m > 1e-6 for _, m, _ in rows])
    infeasible = np.array([m < -1e-6 for _, m, _ in rows])
    margin = np.array([m for _, m, _ in rows])
    assert np.sum(feasible & (status == qp.INFEASIBLE)) == 0  # false flags
    assert np.sum(feasible & (status == qp.UNCONVERGED)) <= 20
    missed = infeasible & (status != qp.INFEASIBLE)
    assert np.sum(missed) <= 6
    assert np.sum(missed & (status == qp.SOLVED)) <= 1
    assert np.all(margin[missed & (status == qp.SOLVED)] > -1e-3)  # within OSQP's tol
    assert np.sum(infeasible & (status == qp.INFEASIBLE)) >= 29


def _strip(u_max=0.5, width=0.1):
    """Two CBF rows u_x >= 0.3 and u_x <= 0.3 - width: an empty strip, provably infeasible."""
    return qp.CLFCBFQP(
        clf_a=jnp.array([1.0, -0.5]), clf_b=jnp.array(-2.0),
        cbf_g=jnp.array([[-1.0, 0.0], [1.0, 0.0], [0.0, 0.0]]),
        cbf_h=jnp.array([-0.3, 0.3 - width, 0.0]), cbf_mask=jnp.array([True, True, False]),
        u_max=jnp.asarray(u_max), xi=jnp.asarray(10.0))


@pytest.mark.parametrize("width", [0.05, 0.2, 1.0])
def test_constructed_infeasible_instances_are_flagged(width):
    sol = _solve_problem(_strip(width=width))
    assert int(sol.status) == qp.INFEASIBLE
    np.testing.assert_array_equal(np.asarray(sol.u), 0.0)


def test_row_beyond_the_box_is_infeasible():
    prob = _strip().replace(cbf_h=jnp.array([-0.6, 1.0, 0.0]))  # u_x >= 0.6 > u_max
    assert int(_solve_problem(prob).status) == qp.INFEASIBLE


def _one_row_problem(zeta, h=0.578):
    """u_x <= zeta * h / 2 with the goal far along +x: du_x/dzeta = h / 2 exactly."""
    return qp.CLFCBFQP(
        clf_a=jnp.array([-2.0, 0.0]), clf_b=jnp.array(-4.0),
        cbf_g=jnp.array([[1.0, 0.0]]), cbf_h=jnp.stack([zeta * h / 2]),
        cbf_mask=jnp.array([True]), u_max=jnp.asarray(0.5), xi=jnp.asarray(10.0))


def test_gradient_of_one_active_row_is_exact():
    f = lambda z: qp.solve(_one_row_problem(z), OSQP).u[0]
    value, grad = jax.jit(jax.value_and_grad(f))(1.0)  # one program for both
    assert float(value) == pytest.approx(0.289, abs=1e-5)
    assert float(grad) == pytest.approx(0.289, abs=1e-4)


def _agent_u(theta, p_i, neighbour, obstacle):
    """u of agent i with one neighbour agent and one obstacle, all inside sigma."""
    positions = jnp.stack([p_i, neighbour])
    prob = cbf.agent_qp(
        p_i, jnp.array([0.0, -3.0]), 0.15, positions, jnp.array([[0.0, 0.0], [0.1, 0.2]]),
        jnp.array([0.15, 0.15]), jnp.array([False, True]), obstacle[None],
        jnp.array([0.5]), jnp.array([True]), theta, eps=1.0, u_max=0.5, xi=10.0)
    return qp.solve(prob, OSQP).u


# One program gives the objective and its gradient; the finite differences use its value.
_objective_and_grad = jax.jit(jax.value_and_grad(
    lambda th, p, nb, ob: jnp.dot(jnp.array([0.7, -0.4]), _agent_u(th, p, nb, ob)),
    argnums=(0, 1)))


@pytest.mark.parametrize("case", range(3))
def test_gradients_match_finite_differences(case):
    rng = np.random.default_rng(case)
    p_i = jnp.array([0.0, 0.0])
    neighbour = jnp.asarray(rng.uniform(-0.9, 0.9, 2) + [0.0, -1.0], jnp.float32)
    obstacle = jnp.asarray([rng.uniform(-0.4, 0.4), -1.2], jnp.float32)
    theta = jnp.asarray([rng.uniform(0.3, 2.0), rng.uniform(0.3, 2.0), 1.2, 1.3], jnp.float32)
    f = lambda th, p: float(_objective_and_grad(th, p, neighbour, obstacle)[0])
    g_theta, g_p = _objective_and_grad(theta, p_i, neighbour, obstacle)[1]
    step = 1e-3
    for vec, grad, name in ((theta, g_theta, "theta"), (p_i, g_p, "p_i")):
        for k in range(vec.shape[0]):
            e = jnp.zeros_like(vec).at[k].set(step)
            args_plus = (vec + e, p_i) if name == "theta" else (theta, vec + e)
            args_minus = (vec - e, p_i) if name == "theta" else (theta, vec - e)
            fd = (f(*args_plus) - f(*args_minus)) / (2 * step)
            # Away from a change of active set, both sides of the difference see one
            # piece of the piecewise-smooth solution map.
            assert float(grad[k]) == pytest.approx(fd, abs=3e-3, rel=3e-2), (name, k)


@settings(max_examples=15, deadline=None)
@given(st.integers(0, 2**31 - 1))
def test_masked_rows_are_ignored(seed):
    """Garbage in masked-out rows never changes the solution (decentralisation relies on
    it), and the solution carries no multiplier on them."""
    probs = instances.random_problems(np.random.default_rng(seed), 1, degenerate=0.0)
    q, a, b, mask = (jnp.asarray(probs[k][0]) for k in ("q", "a", "b", "mask"))
    rng = np.random.default_rng(seed + 1)
    junk_a = jnp.where(mask[:, None], a, jnp.asarray(rng.normal(0, 10, a.shape), a.dtype))
    junk_b = jnp.where(mask, b, jnp.asarray(rng.normal(0, 10, b.shape), b.dtype))
    x1, lam1, s1 = _solve_one(q, a, b, mask)
    x2, lam2, s2 = _solve_one(q, junk_a, junk_b, mask)
    assert int(s1) == int(s2)
    np.testing.assert_array_equal(np.asarray(x1), np.asarray(x2))
    assert np.all(np.asarray(lam2)[~np.asarray(mask)] == 0)


def test_osqp_solve_compiles_once():
    """Problems of one shape with other numbers reuse the one trace (other tests of this
    module may have made it first)."""
    for width in (0.05, 0.3, 2.0):
        _solve_problem(_strip(width=width)).u.block_until_ready()
    assert len(_SOLVE_TRACES) == 1


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 2**31 - 1), st.sampled_from(instances.KINDS))
def test_kkt_conditions_on_random_instances(seed, kind):
    """Whenever BoxOSQP reports SOLVED, (x, lam) satisfy the KKT conditions of the QP."""
    rng = np.random.default_rng(seed)
    degenerate = 0.0 if kind in ("realistic", "crowded") else 1.0
    probs = instances.random_problems(rng, 1, degenerate=degenerate)
    q, a, b, mask = (probs[k][0] for k in ("q", "a", "b", "mask"))
    x, lam, status = jax.device_get(_solve_one(q, a, b, mask))
    if int(status) != qp.SOLVED:
        return
    a = np.where(mask[:, None], a, 0.0).astype(np.float64)
    b = np.where(mask, b, 1.0).astype(np.float64)
    norms = np.maximum(np.linalg.norm(a, axis=1), 1e-12)
    slack = (b - a @ x) / norms  # distance to each row's boundary (unit rows)
    # ADMM's tolerance bounds an unpolished iterate; polished ones are far tighter.
    assert slack[mask].min() >= -2e-3
    assert lam.min() >= -1e-5 * max(1.0, lam.max())
    stationarity = q * x + a.T @ lam
    assert np.abs(stationarity).max() <= 5e-2 * max(1.0, np.abs(q * x).max())
    assert np.all(np.abs(lam / norms * slack) <= 5e-2 * max(1.0, (lam / norms).max()))
