"""An independent float64 reference for the per-agent CLF-CBF QP: Clarabel.

Everything here is NumPy + Clarabel (an interior-point solver), independent of JAX and of
the project's solvers; the QP tests and ``experiments/qp_audit.py`` judge the solvers by
it. Problems are in the inequality form of :func:`jcbf.model.qp.inequality_form`:
``min 0.5 x^T diag(q) x  s.t.  A x <= b`` on the rows where ``mask``, x = (u_x, u_y,
delta), rows ordered [CLF, K CBF rows, 4 box rows] (:func:`jcbf.bench.instances.
random_problems` draws such instances).

* :func:`reference_solve` solves the QP;
* :func:`cbf_box_feasible` / :func:`feasibility_margin` decide whether the CBF rows and the
  box have a common point (the QP's feasibility question; the CLF row has a slack).

Clarabel and SciPy are dev dependencies (``pip install -e '.[dev]'``): they are imported
on first use (:func:`require_clarabel`), so importing this module needs neither.
"""

from __future__ import annotations

import numpy as np

# Clarabel's stopping tolerances for the reference answers (its defaults are ~1e-8).
TIGHT_TOLERANCES = {"tol_gap_abs": 1e-10, "tol_gap_rel": 1e-10, "tol_feas": 1e-10}


def require_clarabel(user: str = "the Clarabel reference"):
    """(clarabel, scipy.sparse), imported now; a clear ImportError naming `user` when
    the dev dependencies are not installed."""
    try:
        import clarabel
        import scipy.sparse as sp
    except ImportError as err:  # dev extra
        raise ImportError(f"{user} needs clarabel and scipy: "
                          "pip install -e '.[dev]'") from err
    return clarabel, sp


def settings(clarabel, **overrides):
    """Clarabel's default settings, silent, with `overrides` set."""
    s = clarabel.DefaultSettings()
    s.verbose = False
    for key, value in overrides.items():
        setattr(s, key, value)
    return s


def _active_rows(a, b, mask):
    """The rows where mask, in float64. A row whose u-part has a squared norm that
    underflows in a's own dtype (|a| < ~1e-19 in float32) has that part read as zero, as
    jcbf.model.qp.kkt.normalize_rows and the solvers have it (XLA on CPU flushes subnormals)."""
    a = np.asarray(a)
    dtype = a.dtype if np.issubdtype(a.dtype, np.floating) else np.dtype(np.float64)
    with np.errstate(under="ignore"):
        norm_sq = np.sum(a[..., :2].astype(dtype) ** 2, axis=-1)
    zero_u = (norm_sq < np.finfo(dtype).tiny)[..., None] & (np.arange(a.shape[-1]) < 2)
    a = np.where(zero_u, 0.0, a.astype(np.float64))
    mask = np.asarray(mask, bool)
    return a[mask], np.asarray(b, np.float64)[mask]


def reference_solve(q, a, b, mask) -> tuple[np.ndarray | None, bool]:
    """Solve the QP in float64 with Clarabel.

    Shapes: q [3], a [R, 3], b [R], mask [R] (any float dtype; computed in float64).
    Returns (x [3] or None, feasible). ``x`` is None when the QP is infeasible or Clarabel
    did not reach an answer; in the latter case the verdict comes from the LP of
    :func:`cbf_box_feasible`.
    """
    clarabel, sp = require_clarabel()
    q = np.asarray(q, np.float64)
    a_m, b_m = _active_rows(a, b, mask)
    # Clarabel wants the constraint as b - A x in the nonnegative cone.
    solver = clarabel.DefaultSolver(
        sp.csc_matrix(np.diag(q)), np.zeros(3), sp.csc_matrix(a_m), b_m,
        [clarabel.NonnegativeConeT(a_m.shape[0])], settings(clarabel, **TIGHT_TOLERANCES),
    )
    sol = solver.solve()
    status = sol.status
    if status in (clarabel.SolverStatus.Solved, clarabel.SolverStatus.AlmostSolved):
        return np.asarray(sol.x, np.float64), True
    if status in (clarabel.SolverStatus.PrimalInfeasible,
                  clarabel.SolverStatus.AlmostPrimalInfeasible):
        return None, False
    return None, cbf_box_feasible(a, b, mask)


def feasibility_margin(a, b, mask) -> float:
    """Largest s with ``n_k . u + s <= b_k / |a_k|`` on every CBF and box row (LP, float64).

    Rows are scaled to unit normals, so s is a distance in the units of u: s > 0 means
    the CBF rows and the box have a common point with slack s, s < 0 that they have none;
    |s| tiny means a point-like or nearly empty set, whose verdict rounding can flip. A
    zero CBF row bounds no region and enters only when violated (0 <= b fails), as
    s = b. The CLF row (row 0) is ignored. Shapes: a [R, 3], b [R], mask [R].
    """
    clarabel, sp = require_clarabel()
    a, b = _active_rows(np.asarray(a)[1:, :2], np.asarray(b)[1:], np.asarray(mask)[1:])
    norm = np.linalg.norm(a, axis=1)
    # A zero row is all or nothing (0 <= b): it bounds no region, so it enters the margin
    # only when it is violated.
    zero = norm == 0
    zero_margin = min(0.0, float(np.min(b[zero]))) if zero.any() else 0.0
    a, b, norm = a[~zero], b[~zero], norm[~zero]
    a_n = a / norm[:, None]
    b_n = b / norm
    # Variables (u_x, u_y, s): minimise -s subject to [a_n 1] (u, s) <= b_n.
    a_lp = np.concatenate([a_n, np.ones((a_n.shape[0], 1))], axis=1)
    solver = clarabel.DefaultSolver(
        sp.csc_matrix((3, 3)), np.array([0.0, 0.0, -1.0]), sp.csc_matrix(a_lp), b_n,
        [clarabel.NonnegativeConeT(a_lp.shape[0])], settings(clarabel, **TIGHT_TOLERANCES),
    )
    sol = solver.solve()
    if sol.status not in (clarabel.SolverStatus.Solved, clarabel.SolverStatus.AlmostSolved):
        raise RuntimeError(f"feasibility LP not solved: {sol.status}")
    margin = float(sol.x[2])
    return min(margin, zero_margin) if zero_margin < 0 else margin


def cbf_box_feasible(a, b, mask) -> bool:
    """True when the CBF rows and the box have a common point (the QP is feasible)."""
    return feasibility_margin(a, b, mask) >= 0.0
