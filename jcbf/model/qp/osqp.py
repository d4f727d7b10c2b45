"""The reference QP solver: jaxopt's BoxOSQP (ADMM), made honest about failure.

Measured behaviour of BoxOSQP on this problem (jax 0.10.2, jaxopt 0.8.5; see README):

* raw rows are badly scaled (their norms grow with inter-agent distance and inactive
  right-hand sides reach hundreds), which makes ADMM crawl; rows are normalised to unit
  length and redundant right-hand sides are clipped (neither changes the feasible set),
  and the slack variable and the objective are rescaled to O(1);
* its infeasibility check is off by default under jit; it is turned on here
  (`SolverConfig.check_infeasibility`), and a primal-infeasibility certificate is only
  trusted if the returned iterate really violates the CBF rows or the box;
* a dual-infeasibility flag cannot be right for this strictly convex QP, and an iteration
  cap is not an answer: both become ``UNCONVERGED``, never a solution;
* every iterate is polished (the equality-constrained KKT system on its active set) and
  the polished point is returned as SOLVED when it satisfies the KKT conditions, which
  certifies optimality independently of ADMM's own stopping test;
* jaxopt's built-in implicit gradient is wrong on this problem (README), so gradients
  come from :mod:`jcbf.model.qp.kkt` instead and the solve itself is never differentiated.
"""

from __future__ import annotations

import jax.numpy as jnp
from jaxopt import BoxOSQP

from jcbf.config import SolverConfig
from jcbf.model.qp import kkt
from jcbf.model.qp.problem import INFEASIBLE, SOLVED, UNCONVERGED

# A normalised CBF row satisfies |g . u| <= ||u||_2 <= sqrt(2) u_max inside the box, so a
# right-hand side above this multiple of u_max is redundant and is clipped to it; one far
# below -sqrt(2) u_max is infeasible and is clipped to keep ADMM's numbers O(1).
_RHS_CLIP = 2.0
# Multipliers below this (on unit rows) are treated as zero when reading the active set.
_ACTIVE_DUAL_TOL = 1e-5
# KKT acceptance of a polished point, on unit-norm rows (f32 round-off is ~1e-6 here).
_KKT_PRIMAL_TOL = 1e-5
_KKT_DUAL_TOL = 1e-6
# Largest u-stationarity residual (in units of tol) of an unpolished iterate called solved.
_UNPOLISHED_STATIONARITY = 10.0


def _forward(q, a, b, mask, config: SolverConfig):
    """BoxOSQP on the rescaled problem. Returns (x, lam, status, active) as kkt expects."""
    a_n, b_n, scale = kkt.normalize_rows(a, b)
    u_max = b[-1]  # the last row is the box row -u_y <= u_max
    clip = _RHS_CLIP * u_max
    # Rows without the slack (CBF and box rows; box right-hand sides are below the clip).
    no_slack = (a_n[:, 2] == 0) & mask
    b_n = jnp.where(no_slack, jnp.clip(b_n, -5 * clip, clip), b_n)

    # The slack can be two orders of magnitude larger than u (delta ~ eps V), and the dual
    # residual scales with xi * delta: with an absolute tolerance in f32, ADMM then stalls.
    # Solve for delta' = delta / s_delta with the objective divided by its dual scale.
    clf_a_norm = jnp.sqrt(jnp.sum(a[0, :2] ** 2))
    delta_bound = clf_a_norm * jnp.sqrt(2.0) * u_max + jnp.abs(b[0])
    s_delta = jnp.maximum(1.0, delta_bound)
    obj_scale = jnp.maximum(1.0, q[2] * s_delta)
    var_scale = jnp.stack([1.0, 1.0, s_delta]).astype(a.dtype)
    a_s, b_s, scale_s = kkt.normalize_rows(a_n * var_scale, b_n)
    q_s = q * var_scale**2 / obj_scale
    upper = jnp.where(mask, b_s, jnp.inf)
    lower = jnp.full_like(upper, -jnp.inf)

    osqp = BoxOSQP(
        tol=config.tol,
        maxiter=config.maxiter,
        check_primal_dual_infeasability=config.check_infeasibility,
        # Never differentiated (kkt.with_kkt_jvp supplies the tangent), so use a real
        # while_loop: jaxopt's "auto" would unroll a maxiter-long scan instead.
        implicit_diff=False,
        unroll=False,
        # jaxopt's default CG. Its "lu" option puts a LAPACK call inside the ADMM loop,
        # which hung the CPU runtime intermittently (README, "Known issues").
        eq_qp_solve="cg",
    )
    sol, state = osqp.run(
        params_obj=(jnp.diag(q_s), jnp.zeros_like(q_s)), params_eq=a_s,
        params_ineq=(lower, upper),
    )
    x = sol.primal[0] * var_scale
    # Multipliers of the unit rows a_n: undo the row rescaling and the objective scaling.
    y = sol.dual_eq * scale_s * obj_scale

    viol = jnp.max(jnp.where(no_slack, a_n @ x - b_n, -jnp.inf))
    certified_infeasible = (state.status == BoxOSQP.PRIMAL_INFEASIBLE) & (viol > config.tol)
    status = jnp.where(
        state.status == BoxOSQP.SOLVED,
        SOLVED,
        jnp.where(certified_infeasible, INFEASIBLE, UNCONVERGED),
    ).astype(jnp.int32)

    # Polish: re-solve exactly on an active set read off the iterate's multipliers and
    # slacks (three readings, strictest first). If the polished point meets the KKT
    # conditions (primal feasible, multipliers >= 0; stationarity and complementarity hold
    # by construction) it is the optimum, whether or not ADMM reached its tolerance: that
    # certifies many solves ADMM stalls on in f32.
    slack = b_n - a_n @ x
    candidates = (
        mask & (y > _ACTIVE_DUAL_TOL),
        mask & (y > _ACTIVE_DUAL_TOL) & (slack < 10 * config.tol),
        mask & (slack < config.tol),
    )
    kkt_ok, x_pol, mu_pol, active = False, x, jnp.zeros_like(y), candidates[0]

    def polish_unit_rows(cand):
        return kkt.polish(q, a_n, b_n, cand)

    def polish_rescaled(cand):
        # With delta in its own units the CLF row's u-part can be nearly a combination of
        # box rows (an agent far from its goal) and the system above too ill-conditioned
        # for f32; in the rescaled variables it is not, though it is less exact elsewhere.
        x_s, mu_s = kkt.polish(q_s, a_s, b_s, cand)
        return x_s * var_scale, mu_s * scale_s * obj_scale

    # Keep the first (space, candidate) pair whose polished point passes the KKT test:
    # unit rows before rescaled, strictest active set first.
    for polish in (polish_rescaled, polish_unit_rows):
        for cand in reversed(candidates):
            x_c, mu_c = polish(cand)
            # Tolerances relative to the terms' size: delta (and the multipliers) reach
            # the thousands far from the goal, and f32 round-off scales with them.
            primal_tol = _KKT_PRIMAL_TOL * (1.0 + jnp.abs(a_n) @ jnp.abs(x_c))
            dual_tol = _KKT_DUAL_TOL * (1.0 + jnp.max(jnp.abs(mu_c)))
            ok = (jnp.all(jnp.where(mask, a_n @ x_c - b_n, 0.0) <= primal_tol)
                  & jnp.all(mu_c >= -dual_tol) & jnp.all(jnp.isfinite(x_c)))
            x_pol = jnp.where(ok, x_c, x_pol)
            mu_pol = jnp.where(ok, mu_c, mu_pol)
            active = jnp.where(ok, cand, active)
            kkt_ok = ok | kkt_ok
    use_polished = kkt_ok & (status != INFEASIBLE)
    # An unpolished iterate that ADMM calls solved is kept only if it is near-stationary in
    # u itself: the rescaled objective weighs u lightly, and ADMM's own test (on the
    # rescaled problem) then passed iterates off by 0.2 m/s (README).
    mu_admm = jnp.maximum(y, 0.0) * mask
    stationarity_u = jnp.max(jnp.abs((q * x + a_n.T @ mu_admm)[:2]))
    near_stationary = ((stationarity_u <= _UNPOLISHED_STATIONARITY * config.tol)
                       & (jnp.max(jnp.where(mask, a_n @ x - b_n, 0.0)) <= config.tol))
    status = jnp.where((status == SOLVED) & ~use_polished & ~near_stationary, UNCONVERGED,
                       status)
    status = jnp.where(use_polished, SOLVED, status).astype(jnp.int32)
    x = jnp.where(use_polished, x_pol, x)
    mu = jnp.where(use_polished, jnp.maximum(mu_pol, 0.0), mu_admm)
    active = jnp.where(use_polished, active & (mu_pol > 0), active)
    lam = mu * scale  # multipliers of the rows as given
    return x, lam, status, active


_solve = kkt.with_kkt_jvp(_forward)


def solve_inequality_form(q, a, b, mask, config: SolverConfig):
    """Solve ``min 0.5 x^T diag(q) x s.t. A x <= b`` (rows where mask) with BoxOSQP.

    Shapes: q [3], a [R, 3], b [R], mask [R]. Returns (x [3], lam [R], status int32).
    The last four rows must be the box rows of :func:`jcbf.model.qp.inequality_form`.
    """
    return _solve(q, a, b, mask, config)
