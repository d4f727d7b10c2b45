"""Tests of the exact QP solver (jcbf.model.qp.exact) against Clarabel, OSQP, KKT and finite
differences, and of its benchmark (python -m jcbf.bench qp).

The agreement numbers are printed (run with ``pytest -s``) as well as asserted.
"""

from __future__ import annotations

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from jcbf.bench.clarabel_qp import feasibility_margin, reference_solve
from jcbf.bench.instances import KINDS, random_problems
from jcbf.cli import bench
from jcbf.config import SolverConfig
from jcbf.model import cbf, qp
from jcbf.model.qp import exact

EXACT = SolverConfig(name="exact")
OSQP_TIGHT = SolverConfig(name="osqp", tol=1e-5, maxiter=20000)
U_TOL = 1e-3  # m/s, float32
BAND = 1e-6  # instances this close to the feasibility boundary have no firm verdict
NUM_AGREEMENT = 10_000
NUM_OSQP = 200  # OSQP at tol 1e-5 runs ~40 QPs/s under vmap here


def _problem(q, a, b, mask) -> qp.CLFCBFQP:
    """The CLFCBFQP whose inequality form is (q, a, b, mask) (rows as in inequality_form)."""
    k = a.shape[-2] - 1 - qp.NUM_BOX_ROWS
    return qp.CLFCBFQP(clf_a=a[0, :2], clf_b=b[0], cbf_g=a[1:1 + k, :2], cbf_h=b[1:1 + k],
                       cbf_mask=mask[1:1 + k], u_max=b[-1], xi=q[2] / 2)


def _exact_batch_py(q, a, b, mask):
    """Exact solve of a batch in inequality form: (x [B, 3], lam [B, R], status [B])."""
    return jax.vmap(lambda *p: exact.solve_inequality_form(*p, EXACT))(q, a, b, mask)


_exact_batch = jax.jit(_exact_batch_py)


_solve_exact = jax.jit(lambda prob: qp.solve(prob, EXACT))


def _solve_batch(problems: dict, solver: SolverConfig):
    """u [B, 2] and status [B] from jcbf.model.qp.solve on CLFCBFQPs rebuilt from the arrays."""
    f = jax.jit(jax.vmap(lambda q, a, b, m: qp.solve(_problem(q, a, b, m), solver)))
    sol = f(problems["q"], problems["a"], problems["b"], problems["mask"])
    return np.asarray(sol.u), np.asarray(sol.status)


@pytest.fixture(scope="module")
def agreement_sample():
    """10,000 instances with exact solutions and Clarabel references (float64)."""
    problems = random_problems(np.random.default_rng(20240601), NUM_AGREEMENT)
    x, lam, status = map(np.asarray, _exact_batch(problems["q"], problems["a"],
                                                  problems["b"], problems["mask"]))
    ref_x, margin = [], []
    for i in range(NUM_AGREEMENT):
        args = (problems["q"][i], problems["a"][i], problems["b"][i], problems["mask"][i])
        ref_x.append(reference_solve(*args)[0])
        margin.append(feasibility_margin(*args[1:]))
    return dict(problems=problems, x=x, lam=lam, status=status, ref_x=ref_x,
                margin=np.asarray(margin))


def test_sample_covers_every_kind(agreement_sample):
    kinds, counts = np.unique(agreement_sample["problems"]["kind"], return_counts=True)
    assert set(kinds) == set(KINDS)
    assert counts.min() >= 100
    margin = agreement_sample["margin"]
    assert np.sum(margin < -BAND) >= 500  # enough firmly infeasible instances


def test_feasibility_verdict_matches_clarabel(agreement_sample):
    margin, status = agreement_sample["margin"], agreement_sample["status"]
    assert set(np.unique(status)) <= {qp.SOLVED, qp.INFEASIBLE}  # never UNCONVERGED
    firm = np.abs(margin) >= BAND
    truth = margin > 0
    mismatch = firm & ((status == qp.SOLVED) != truth)
    print(f"\nverdicts: {firm.sum()} firm instances, {np.sum(~firm)} within {BAND} of the "
          f"boundary (excluded), {mismatch.sum()} mismatches, "
          f"{np.sum(firm & ~truth)} infeasible")
    assert mismatch.sum() == 0, np.flatnonzero(mismatch)[:10]
    # Boundary instances are feasible point sets (margin ~ 0): they must not be refused
    # when the margin is not negative.
    assert np.all(status[(margin >= 0) & ~firm] == qp.SOLVED)


def test_u_matches_clarabel(agreement_sample):
    x, status, ref_x = agreement_sample["x"], agreement_sample["status"], agreement_sample["ref_x"]
    kinds = agreement_sample["problems"]["kind"]
    du = np.full(len(ref_x), np.nan)
    for i, xr in enumerate(ref_x):
        if xr is not None and status[i] == qp.SOLVED:
            du[i] = np.max(np.abs(x[i, :2] - xr[:2]))
    compared = np.isfinite(du)
    worst = {k: np.nanmax(du[kinds == k], initial=0.0) for k in KINDS}
    print(f"\n|u_exact - u_clarabel|: {compared.sum()} instances, max {np.nanmax(du):.2e}, "
          f"> 1e-5: {np.sum(du > 1e-5)}; worst per kind "
          + ", ".join(f"{k} {v:.1e}" for k, v in worst.items()))
    assert compared.sum() >= 0.8 * len(ref_x)
    assert np.nanmax(du) <= U_TOL


def test_solution_is_feasible_and_multipliers_nonnegative(agreement_sample):
    p = agreement_sample["problems"]
    x, lam, status = agreement_sample["x"], agreement_sample["lam"], agreement_sample["status"]
    solved = status == qp.SOLVED
    a = np.where(p["mask"][..., None], p["a"], 0.0).astype(np.float64)
    b = np.where(p["mask"], p["b"], 1.0).astype(np.float64)
    norm = np.linalg.norm(a, axis=-1)
    resid = (np.einsum("brk,bk->br", a, x.astype(np.float64)) - b) / np.where(norm > 0, norm, 1)
    assert np.max(resid[solved]) <= 2e-6
    assert np.all(lam >= 0)
    assert np.all(lam[~solved] == 0) and np.all(x[~solved] == 0)


@pytest.mark.slow  # the second solver: make test keeps the Clarabel agreement and KKT checks
def test_u_matches_osqp():
    """Wherever OSQP at a tight tolerance reports solved; a few hundred instances."""
    problems = random_problems(np.random.default_rng(7), NUM_OSQP)
    u_exact, s_exact = _solve_batch(problems, EXACT)
    u_osqp, s_osqp = _solve_batch(problems, OSQP_TIGHT)
    both = (s_osqp == qp.SOLVED) & (s_exact == qp.SOLVED)
    du = np.max(np.abs(u_exact - u_osqp), axis=1)
    print(f"\n|u_exact - u_osqp|: {both.sum()} of {NUM_OSQP} solved by both "
          f"(osqp statuses {np.bincount(s_osqp, minlength=3)}), max {du[both].max():.2e}")
    assert both.sum() >= 0.75 * NUM_OSQP
    assert du[both].max() <= U_TOL
    # OSQP's SOLVED is a feasibility certificate too: exact must agree.
    assert np.all(s_exact[s_osqp == qp.SOLVED] == qp.SOLVED)


# --- KKT conditions on random states --------------------------------------------------

def _zero_tiny_rows(a):
    """u-parts whose float32 squared norm underflows read as zero (see jcbf.bench.clarabel_qp)."""
    with np.errstate(under="ignore"):
        norm_sq = np.sum(a[..., :2].astype(np.float32) ** 2, axis=-1)
    zero_u = (norm_sq < np.finfo(np.float32).tiny)[..., None] & (np.arange(a.shape[-1]) < 2)
    return np.where(zero_u, 0.0, a)


def _kkt_residuals(q, a, b, mask, x, lam):
    """Primal violation, stationarity and complementarity (float64, unit rows)."""
    a, b = np.asarray(a), np.asarray(b)
    a = _zero_tiny_rows(a)
    q, a, b, x, lam = (np.asarray(v, np.float64) for v in (q, a, b, x, lam))
    a = np.where(mask[:, None], a, 0.0)
    b = np.where(mask, b, 1.0)
    norm = np.linalg.norm(a, axis=1)
    unit = np.where(norm > 0, norm, 1.0)
    slack = (a @ x - b) / unit
    grad = q * x
    force = a.T @ lam
    scale = np.abs(grad).sum() + (np.abs(a) * lam[:, None]).sum() + 1e-6
    stationarity = np.max(np.abs(grad + force)) / scale
    complementarity = np.max(np.abs(lam * unit * slack)) / scale
    return np.max(slack), stationarity, complementarity


@st.composite
def local_states(draw):
    """A random local view of one agent: 4 agents (itself included) and 8 obstacles."""
    f = lambda lo, hi, shape: draw(hnp.arrays(np.float64, shape, elements=st.floats(lo, hi)))
    p = f(-3.0, 3.0, (2,))
    goal = p + f(-6.0, 6.0, (2,))
    positions = p + f(-2.2, 2.2, (4, 2))
    velocities = f(-0.5, 0.5, (4, 2))
    obstacles = p + f(-3.0, 3.0, (8, 2))
    params = np.concatenate([f(0.1, 10.0, (2,)), f(1.0, 2.0, (2,))])
    return tuple(v.astype(np.float32) for v in (p, goal, positions, velocities, obstacles,
                                                 params))


def _agent_problem(p, goal, positions, velocities, obstacles, params):
    positions = positions.at[0].set(p)
    agent_nbr = (jnp.linalg.norm(positions - p, axis=1) <= 2.0).at[0].set(False)
    obstacle_radii = jnp.full((obstacles.shape[0],), 0.5)
    obstacle_nbr = jnp.linalg.norm(obstacles - p, axis=1) - obstacle_radii <= 2.0
    return cbf.agent_qp(p, goal, 0.15, positions, velocities, jnp.full((4,), 0.15),
                        agent_nbr, obstacles, obstacle_radii, obstacle_nbr, params,
                        eps=1.0, u_max=0.5, xi=10.0)


@jax.jit
def _agent_exact(p, goal, positions, velocities, obstacles, params):
    prob = _agent_problem(p, goal, positions, velocities, obstacles, params)
    q, a, b, mask = qp.inequality_form(prob)
    x, lam, status = exact.solve_inequality_form(q, a, b, mask, EXACT)
    return q, a, b, mask, x, lam, status


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(local_states())
def test_kkt_conditions(state):
    q, a, b, mask, x, lam, status = map(np.asarray, _agent_exact(*map(jnp.asarray, state)))
    margin = feasibility_margin(a, b, mask)
    if abs(margin) < BAND:
        return
    assert (status == qp.SOLVED) == (margin > 0)
    if status != qp.SOLVED:
        return
    viol, stationarity, complementarity = _kkt_residuals(q, a, b, mask, x, lam)
    assert viol <= 2e-6
    assert np.all(lam >= 0)
    assert stationarity <= 1e-5
    assert complementarity <= 1e-5


# --- gradients ----------------------------------------------------------------------

def test_gradient_one_active_constraint_analytic():
    """Obstacle dead ahead at distance 1: u_x <= zeta_o h^eta_o / 2 is active, so with
    eta_o = 1 du_x/dzeta_o = h / 2, du_x/deta_o = zeta_o h ln(h) / 2, and the agent
    parameters (no neighbours) have no effect."""
    p = jnp.zeros(2)
    obstacle = jnp.array([[1.0, 0.0]])
    h = 1.0 - (0.15 + 0.5) ** 2

    def u_x(params):
        prob = cbf.agent_qp(p, jnp.array([5.0, 0.0]), 0.15, jnp.zeros((1, 2)),
                            jnp.zeros((1, 2)), jnp.full((1,), 0.15), jnp.array([False]),
                            obstacle, jnp.array([0.5]), jnp.array([True]), params,
                            eps=1.0, u_max=0.5, xi=10.0)
        sol = qp.solve(prob, EXACT)
        return sol.u[0], sol

    params = jnp.array([1.0, 0.5, 1.0, 1.0])
    (value, sol), grad = jax.jit(jax.value_and_grad(u_x, has_aux=True))(params)
    assert int(sol.status) == qp.SOLVED
    np.testing.assert_allclose(value, 0.5 * h / 2, rtol=1e-6)
    np.testing.assert_allclose(sol.u[1], 0.0, atol=1e-7)
    np.testing.assert_allclose(grad, [0.0, h / 2, 0.0, 0.5 * h * np.log(h) / 2],
                               rtol=1e-5, atol=1e-7)


def _fd_cases(n):
    rng = np.random.default_rng(3)
    cases = []
    while len(cases) < n:
        p = rng.uniform(-1, 1, 2)
        goal = p + rng.uniform(2, 5) * np.array([np.cos(a := rng.uniform(0, 6.3)), np.sin(a)])
        positions = p + rng.uniform(-1.5, 1.5, (4, 2))
        velocities = rng.uniform(-0.4, 0.4, (4, 2))
        obstacles = p + rng.uniform(-2.0, 2.0, (8, 2))
        params = np.concatenate([rng.uniform(0.3, 5.0, 2), rng.uniform(1.0, 2.0, 2)])
        cases.append((p, goal, positions, velocities, obstacles, params))
    return cases


def test_gradients_match_finite_differences():
    """d(w . u) / d(cbf params, own position, neighbour positions), float64, central
    differences, on cases whose active set is the same at every probe."""
    weights = np.array([1.0, -0.6])
    checked = 0
    with jax.enable_x64(True):
        def objective(params, p, positions, goal, velocities, obstacles):
            prob = _agent_problem(p, goal, positions, velocities, obstacles, params)
            sol = qp.solve(prob, EXACT)
            return jnp.dot(sol.u, weights), (sol.status, sol.multipliers > 0)

        value_and_grad = jax.jit(jax.value_and_grad(objective, argnums=(0, 1, 2), has_aux=True))
        for case in _fd_cases(20):
            p, goal, positions, velocities, obstacles, params = map(
                lambda v: jnp.asarray(v, jnp.float64), case)
            args = (params, p, positions, goal, velocities, obstacles)
            (_, (status, active)), grads = value_and_grad(*args)
            if int(status) != qp.SOLVED:
                continue
            step = 1e-6
            stable, fd = True, []
            for k in range(3):
                flat = np.asarray(args[k]).ravel()
                g_fd = np.zeros_like(flat)
                for i in range(flat.size):
                    vals = []
                    for sign in (1.0, -1.0):
                        probe = flat.copy()
                        probe[i] += sign * step
                        moved = list(args)
                        moved[k] = jnp.asarray(probe.reshape(np.shape(args[k])))
                        (v, (s_p, act_p)), _ = value_and_grad(*moved)
                        stable &= int(s_p) == qp.SOLVED and bool(jnp.all(act_p == active))
                        vals.append(float(v))
                    g_fd[i] = (vals[0] - vals[1]) / (2 * step)
                fd.append(g_fd)
            if not stable:
                continue
            for g, g_fd in zip(grads, fd, strict=True):
                np.testing.assert_allclose(np.asarray(g).ravel(), g_fd, rtol=1e-5, atol=1e-6)
            checked += 1
    print(f"\nfinite differences: {checked} of 20 cases with a stable active set checked")
    assert checked >= 10


# --- constructed cases ---------------------------------------------------------------

def _box_problem(cbf_g, cbf_h, clf_a=(1.0, 0.0), clf_b=-1.0):
    cbf_g = jnp.asarray(cbf_g, jnp.float32).reshape(-1, 2)
    return qp.CLFCBFQP(clf_a=jnp.asarray(clf_a, jnp.float32), clf_b=jnp.float32(clf_b),
                       cbf_g=cbf_g, cbf_h=jnp.asarray(cbf_h, jnp.float32),
                       cbf_mask=jnp.ones(cbf_g.shape[0], bool), u_max=jnp.float32(0.5),
                       xi=jnp.float32(10.0))


@pytest.mark.parametrize("g, h", [
    ([[1.0, 0.0], [-1.0, 0.0]], [-0.1, -0.1]),  # empty strip
    ([[2.0, 2.0], [0.0, 0.0]], [-2.1, 0.0]),  # beyond the box corner (and a zero row)
    ([[0.0, 0.0], [1.0, 0.0]], [-1e-3, 0.0]),  # a violated zero row
    ([[1.0, 1.0], [-1.0, 0.2], [0.3, -1.0]], [-0.2, -0.2, -0.2]),  # empty triangle
    ([[-0.6, 0.0], [0.6, 0.0]], [-0.3, -0.3]),  # sandwich: two colliding neighbours
])
def test_constructed_infeasible(g, h):
    sol = _solve_exact(_box_problem(g, h))
    assert int(sol.status) == qp.INFEASIBLE
    assert np.all(np.asarray(sol.u) == 0) and np.all(np.asarray(sol.multipliers) == 0)


@pytest.mark.parametrize("g, h, u", [
    ([[0.0, 0.0]], [0.0], None),  # zero row, satisfied
    ([[1.0, 0.0], [1.0, 0.0], [2.0, 0.0]], [0.1, 0.1, 0.2], (0.1, 0.0)),  # duplicates
    ([[1.0, 0.0], [-1.0, 0.0]], [0.1, -0.1], (0.1, 0.0)),  # a strip of width 0
    ([[1.0, 1.0]], [1.0], None),  # touches the box only at its corner
])
def test_degenerate_rows(g, h, u):
    prob = _box_problem(g, h, clf_a=(-4.0, 0.0), clf_b=-4.0)  # goal 2 m away along +x
    sol = _solve_exact(prob)
    q, a, b, mask = qp.inequality_form(prob)
    x_ref, feasible = reference_solve(q, a, b, mask)
    assert feasible and int(sol.status) == qp.SOLVED
    if x_ref is not None:
        np.testing.assert_allclose(sol.u, x_ref[:2], atol=1e-5)
    if u is not None:
        np.testing.assert_allclose(sol.u, u, atol=1e-6)


def test_at_goal_without_constraints_stays_put():
    prob = _box_problem([[0.0, 0.0]], [1.0], clf_a=(0.0, 0.0), clf_b=0.0)  # V = 0
    sol = _solve_exact(prob)
    assert int(sol.status) == qp.SOLVED
    assert np.all(np.asarray(sol.u) == 0) and float(sol.delta) == 0.0


def test_masked_rows_are_ignored():
    g = jnp.array([[1.0, 0.0], [5.0, -3.0]])
    h = jnp.array([0.2, -100.0])  # the second row alone would make the QP infeasible
    prob = _box_problem(g, h, clf_a=(-4.0, 0.0), clf_b=-4.0).replace(
        cbf_mask=jnp.array([True, False]))
    q, a, b, mask = qp.inequality_form(prob)
    a = a.at[2].set(jnp.array([3.0, 1.0, 7.0]))  # junk in the masked row, delta column too
    b = b.at[2].set(-50.0)
    x, lam, status = jax.jit(exact.solve_inequality_form, static_argnums=4)(q, a, b, mask, EXACT)
    assert int(status) == qp.SOLVED
    np.testing.assert_allclose(x[:2], [0.2, 0.0], atol=1e-6)
    assert float(lam[2]) == 0.0


def test_jit_compiles_once_and_nested_vmap():
    traces = []

    @jax.jit
    def solve_all(q, a, b, mask):
        traces.append(1)
        return _exact_batch_py(q, a, b, mask)

    for seed in range(3):
        problems = random_problems(np.random.default_rng(seed), 64)
        flat = solve_all(problems["q"], problems["a"], problems["b"], problems["mask"])
    assert len(traces) == 1
    # vmap over environments x agents gives the same answers as one flat vmap.
    nested = jax.jit(jax.vmap(jax.vmap(
        lambda *p: exact.solve_inequality_form(*p, EXACT))))(
        *(problems[k].reshape((8, 8) + problems[k].shape[1:]) for k in ("q", "a", "b", "mask")))
    for f, n in zip(flat, nested, strict=True):
        np.testing.assert_allclose(np.asarray(n).reshape(np.shape(f)), np.asarray(f),
                                   rtol=1e-6, atol=1e-6)


def test_gradients_under_nested_vmap():
    """grad inside vmap(vmap(...)) (environments x agents): the one-active-constraint case
    of the analytic test, with the obstacle distance d and the parameters varied, so
    that u_x = zeta_o h^eta_o / (2 d) and its derivatives are known in closed form."""
    rng = np.random.default_rng(17)
    d = rng.uniform(0.8, 1.5, 8)
    zeta_o = rng.uniform(0.1, 0.6, 8)
    eta_o = rng.uniform(1.0, 2.0, 8)
    h = d**2 - (0.15 + 0.5) ** 2

    def u_x(params, distance):
        prob = cbf.agent_qp(jnp.zeros(2), jnp.array([5.0, 0.0]), 0.15, jnp.zeros((1, 2)),
                            jnp.zeros((1, 2)), jnp.full((1,), 0.15), jnp.array([False]),
                            jnp.array([[distance, 0.0]]), jnp.array([0.5]), jnp.array([True]),
                            params, eps=1.0, u_max=0.5, xi=10.0)
        return qp.solve(prob, EXACT).u[0]

    params = np.stack([np.ones(8), zeta_o, np.ones(8), eta_o], axis=1).astype(np.float32)
    grads = jax.jit(jax.vmap(jax.vmap(jax.grad(u_x))))(params.reshape(2, 4, 4),
                                                        d.astype(np.float32).reshape(2, 4))
    bound = zeta_o * h**eta_o / (2 * d)
    assert bound.max() < 0.45  # the CBF row, not the box, is active
    expected = np.stack([np.zeros(8), h**eta_o / (2 * d), np.zeros(8),
                         zeta_o * h**eta_o * np.log(h) / (2 * d)], axis=1)
    np.testing.assert_allclose(np.asarray(grads).reshape(8, 4), expected, rtol=1e-4, atol=1e-6)


def test_float64_agrees_tightly():
    """In float64 the same method is exact to ~1e-8 (the tolerances scale with eps)."""
    problems = random_problems(np.random.default_rng(11), 1000, dtype=np.float64)
    with jax.enable_x64(True):
        x, _, status = map(np.asarray, jax.jit(jax.vmap(
            lambda *p: exact.solve_inequality_form(*p, EXACT)))(
            *(jnp.asarray(problems[k]) for k in ("q", "a", "b", "mask"))))
    assert x.dtype == np.float64
    worst = 0.0
    for i in range(1000):
        args = (problems["q"][i], problems["a"][i], problems["b"][i], problems["mask"][i])
        margin = feasibility_margin(*args[1:])
        if abs(margin) < BAND:
            continue
        assert (status[i] == qp.SOLVED) == (margin > 0)
        xr, _ = reference_solve(*args)
        if xr is not None and status[i] == qp.SOLVED:
            worst = max(worst, float(np.max(np.abs(x[i, :2] - xr[:2]))))
    assert worst <= 1e-5  # Clarabel's own accuracy on degenerate instances is ~1e-6


def test_bench_qp_cli(tmp_path, capsys):
    """`python -m jcbf.bench qp` runs and writes its JSON (exact only: osqp's batch is
    not among the timed ones, so it is listed as skipped)."""
    out = tmp_path / "qp.json"
    code = bench.main(["qp", "--batches", "1,8", "--osqp-batches", "2", "--repeats", "1",
                       "--json", str(out)])
    assert code == 0
    report = json.loads(out.read_text())
    assert [(r["solver"], r["batch"]) for r in report["results"]] == [("exact", 1), ("exact", 8)]
    for r in report["results"]:
        assert r["qps_per_s"] > 0 and r["compile_s"] > 0 and r["flops_per_qp"] > 0
    assert {(s["solver"], s["batch"]) for s in report["skipped"]} == {("osqp", 1), ("osqp", 8)}
    assert set(report["ratios"]["exact_vs_osqp"]) == set()
    assert report["machine"]["cpu_count"] >= 1 and report["machine"]["jax_backend"]
    assert "exact" in capsys.readouterr().out
    assert bench.main(["qp", "--batches", "0"]) == 2  # an input error, one line, exit 2
