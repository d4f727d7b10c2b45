"""The exact solver for the 3-variable CLF-CBF QP: a finite, branch-free enumeration.

The problem (inequality form of :func:`jcbf.model.qp.inequality_form`, x = (u, delta))::

    min 0.5 (q_x u_x^2 + q_y u_y^2 + q_d delta^2)
    s.t. w0 . u + c delta <= b0      (CLF row, c < 0)
         n_k . u <= b_k              (CBF and box rows: the polygon P; no delta)

**Reduction to 2-D.** Only the CLF row involves delta, so for a fixed u the best delta is
``max(0, s(u))`` with ``s(u) = w . u - beta`` (w = w0 / -c, beta = b0 / -c), and the QP is
the 2-D problem ``min f(u) = 0.5 u^T Q u + 0.5 q_d max(0, s(u))^2`` over P. f is strictly
convex and C^1; it is the quadratic f1 = 0.5 u^T Q u where s <= 0 and
f2 = f1 + 0.5 q_d s^2 where s >= 0. The CLF row never makes the QP infeasible.

**Candidates.** The optimum u* is either the unconstrained minimiser of f (when it lies in
P) or lies on the boundary of P, i.e. on the line of some row i, where it is the minimiser
of f over the segment ``line_i ∩ P``. On a line u = p_i + t d_i f is a 1-D convex function,
so its minimiser over the segment [lo_i, hi_i] is its unconstrained minimiser t*_i clipped
to the segment, and t*_i is closed-form (t* of the f1 piece if s(t*) <= 0 there, else that of
the f2 piece). That gives 1 + (K + 4) candidate points, each a feasible point of the QP when
its segment is non-empty, and the one that is optimal among them; the segments cost one
pass over all (line, row) pairs: O(R^2) work, fixed shapes, no linear solves.

**Selection.** A candidate also yields its multipliers in closed form (its active set is
its line, plus the row that clips its segment, plus the CLF row when s > 0). A feasible
candidate with non-negative multipliers satisfies the KKT conditions, so it *is* the
optimum: the solver picks it by that local certificate rather than by comparing objective
values, which in float32 cannot separate candidates when the CLF term dominates (f ~ 1e4
near a goal 7 m away, while the ||u||^2 part that fixes u along an edge is O(0.1)).
Objective values only break ties among certified candidates (degenerate vertices) and
pick the best feasible one if rounding certified none.

**Batches.** Under vmap (nested or not) the problems run as one flat batch, in chunks of
CHUNK through ``lax.map``, so that intermediates stay in cache; see :func:`_core` for how
the code is shaped for XLA's CPU compiler.

**Infeasibility.** P is the box intersected with half-planes, hence bounded. If it is not
empty, it is a compact convex polygon (possibly a segment or a point), and its boundary,
which is non-empty, lies on the lines of its rows, so some segment line_i ∩ P is non-empty
and its candidate is feasible. Conversely every feasible candidate is a point of P. So the
verdict "INFEASIBLE iff no candidate is feasible" is exact, up to the feasibility
tolerance (a few float32 ulps of u_max). The solver never returns UNCONVERGED.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from jcbf.config import SolverConfig
from jcbf.model.qp import kkt
from jcbf.model.qp.problem import INFEASIBLE, NUM_BOX_ROWS, SOLVED

# Tolerances in units of the dtype's machine epsilon, so that float64 calls get tight ones.
# A candidate is feasible if it violates no unit-normalised row by more than
# FEAS_ULPS * eps * rho (rho = radius of the box); for float32 and u_max = 0.5 that is
# ~7e-7 m/s, below the 1e-6 band the tests leave around the feasibility boundary.
FEAS_ULPS = 8.0
# Rows whose unit normals have |cross| below this are treated as parallel: the
# intersection of two such lines moves by ~eps / |cross| under rounding, so it is noise.
PARALLEL_ULPS = 8.0
# A multiplier counts as non-negative down to this many ulps of the terms it is made of.
DUAL_ULPS = 64.0
# Problems per chunk under vmap: [CHUNK, lines] intermediates stay in cache.
CHUNK = 4096
# Redundant right-hand sides are clipped to this multiple of rho (|n . u| <= rho on the
# box), which keeps every number O(u_max) without changing the feasible set.
RHS_CLIP = 2.0


def _cross(ax, ay, bx, by):
    return ax * by - ay * bx


def _core(q, a, b, mask):
    """Exact solve of one QP (vmap it; see :func:`_forward` for how batches run).

    Shapes: q [3] (> 0), a [R, 3], b [R], mask [R] bool, rows ordered as in
    :func:`jcbf.model.qp.inequality_form`: row 0 the CLF row (negative delta coefficient), then
    the CBF rows, then the 4 box rows (positive bounds); rows after the first must have a
    zero delta coefficient. Returns x [3], lam [R] (multipliers of the rows as given,
    >= 0), status int32 (SOLVED or INFEASIBLE), active [R] bool (the rows whose KKT
    system defines x: the candidate's line, the row clipping it, the CLF row if delta > 0).

    The code is shaped for XLA's CPU fuser, which decides alone what is stored and what
    is recomputed (each point below was measured, 2-4x each, at batch 65536):

    * every walk over the rows is an unrolled chain of cheap elementwise operations: a
      division inside a chain is stored once per row instead of fused, and a reduction
      (jnp.max, argmin, sum over the lines) goes to a slow library call;
    * a cheap chain feeding several consumers is copied into each and run again, so a
      walk's result is divided by a run-time 1.0 (``one``, ``one_lines``): XLA never
      duplicates a division, and it cannot fold that one. It may rewrite x / (c / c) as
      (x * c) / c, within an ulp of x, so indices are rounded after such a store;
    * gathers (``v[best]``) become one-hot walks.
    """
    dtype = a.dtype
    eps = jnp.finfo(dtype).eps
    num_lines = a.shape[0] - 1
    q_x, q_y, q_d = q[0], q[1], q[2]
    # Exactly 1.0, but not to the compiler (see the docstring): from the CLF row, which
    # depends on the agent's state (q, and often the box, are compile-time constants).
    not_folded = 1.0 + jnp.where(jnp.isfinite(b[0]), jnp.abs(b[0]), 0.0)
    one = not_folded / not_folded

    # --- the polygon P: CBF and box rows, unit normals -------------------------------
    mask_p = mask[1:]
    a_x = jnp.where(mask_p, a[1:, 0], 0.0)
    a_y = jnp.where(mask_p, a[1:, 1], 0.0)
    b_p = jnp.where(mask_p, b[1:], 1.0)  # a masked row reads 0 . u <= 1
    norm_sq = a_x * a_x + a_y * a_y
    # A row whose squared norm underflows is a zero row (|a| < ~1e-19 in float32), as
    # in kkt.normalize_rows, so that the gradient sees the same rows.
    is_line = norm_sq > 0
    norm = jnp.where(is_line, jnp.sqrt(jnp.where(is_line, norm_sq, 1.0)), 1.0)
    box_b = jnp.abs(b[-NUM_BOX_ROWS:])
    rho = jnp.sqrt(jnp.maximum(box_b[0], box_b[1]) ** 2 + jnp.maximum(box_b[2], box_b[3]) ** 2)
    n_x, n_y = a_x / norm, a_y / norm
    # Exactly 1.0 per line, to store per-line results with (dividing them by the scalar
    # `one` would be a broadcast, which XLA turns into a multiplication).
    one_lines = norm / norm
    store = lambda x: x / one_lines
    # Zero rows keep the sign of b: 0 <= b is decided by it alone.
    clip = RHS_CLIP * jnp.where(rho > 0, rho, 1.0) * norm
    b_n = jnp.clip(b_p, -clip, clip) / norm
    feas_tol = FEAS_ULPS * eps * rho
    par_tol = PARALLEL_ULPS * eps

    # --- the CLF row as s(u) = w . u - beta --------------------------------------------
    c = a[0, 2]
    clf_on = mask[0] & (c < 0)
    inv_c = jnp.where(clf_on, -1.0 / jnp.where(clf_on, c, -1.0), 0.0)  # 1 / -c
    w_x, w_y = a[0, 0] * inv_c, a[0, 1] * inv_c
    beta = jnp.where(clf_on, b[0] * inv_c, 1.0)  # without a CLF row, s = -1: delta = 0

    # --- segments line_i ∩ P: u = p_i + t d_i, p_i = b_i n_i, d_i = (-n_y, n_x) --------
    # For row j on line i: n_j . u <= b_j  <=>  t cross_ij <= b_j - b_i dot_ij = r_ij,
    # an upper bound on t where cross_ij > 0, a lower one where cross_ij < 0. Bounds are
    # kept as fractions num / den, den > 0, and compared by cross-multiplying.
    hi_num, hi_den = jnp.ones_like(n_x), jnp.zeros_like(n_x)  # +inf
    lo_num, lo_den = -jnp.ones_like(n_x), jnp.zeros_like(n_x)  # -inf
    for j in range(num_lines):
        cross_j = _cross(n_x, n_y, n_x[j], n_y[j])
        r_j = b_n[j] - b_n * (n_x * n_x[j] + n_y * n_y[j])
        tighter = (cross_j > par_tol) & (r_j * hi_den < hi_num * cross_j)
        hi_num = jnp.where(tighter, r_j, hi_num)
        hi_den = jnp.where(tighter, cross_j, hi_den)
        tighter = (cross_j < -par_tol) & (r_j * lo_den < lo_num * cross_j)
        lo_num = jnp.where(tighter, -r_j, lo_num)
        lo_den = jnp.where(tighter, -cross_j, lo_den)
    hi = hi_num / hi_den
    lo = lo_num / lo_den

    # --- the 1-D minimiser of f on each line, clipped to its segment ------------------
    p_x, p_y = b_n * n_x, b_n * n_y
    d_x, d_y = -n_y, n_x
    alpha = jnp.where(is_line, q_x * d_x * d_x + q_y * d_y * d_y, 1.0)
    gamma = q_x * d_x * p_x + q_y * d_y * p_y  # f1(t) = f1(p) + gamma t + alpha t^2 / 2
    s0 = w_x * p_x + w_y * p_y - beta
    s1 = w_x * d_x + w_y * d_y
    t1 = -gamma / alpha
    t2 = -(gamma + q_d * s0 * s1) / (alpha + q_d * s1 * s1)
    t_star = jnp.where(s0 + s1 * t1 <= 0, t1, t2)
    clip_hi = t_star > hi
    clipped = clip_hi | (t_star < lo)
    t = jnp.minimum(jnp.maximum(t_star, lo), hi)
    t = store(jnp.where(jnp.isfinite(t), t, 0.0))  # not finite: a zero row's unused line
    line_u_x, line_u_y = p_x + t * d_x, p_y + t * d_y

    # Residuals of each line's point on every row, and the row that clipped its segment:
    # one on the clipped side (sign of n_j . d_i) through the end point. Its normal is
    # what the multipliers need.
    line_viol = jnp.full(n_x.shape, -jnp.inf, dtype)
    j_end = -jnp.ones_like(n_x)  # float: a row index is exact
    for j in range(num_lines):
        res_j = n_x[j] * line_u_x + n_y[j] * line_u_y - b_n[j]
        line_viol = jnp.maximum(line_viol, res_j)
        along_j = n_x[j] * d_x + n_y[j] * d_y  # cross_ij
        side = jnp.where(clip_hi, along_j, -along_j) > par_tol
        j_end = jnp.where(clipped & side & (jnp.abs(res_j) <= feas_tol), j, j_end)
    line_viol, j_end = store(line_viol), jnp.round(store(j_end))
    line_feas = is_line & (line_viol <= feas_tol)
    nj_x, nj_y = jnp.zeros_like(n_x), jnp.zeros_like(n_x)
    for j in range(num_lines):
        nj_x = jnp.where(j_end == j, n_x[j], nj_x)
        nj_y = jnp.where(j_end == j, n_y[j], nj_y)
    nj_x, nj_y = store(nj_x), store(nj_y)

    # --- the unconstrained minimiser of f ---------------------------------------------
    # If s(0) = -beta <= 0 it is u = 0 (f1's minimiser); otherwise f2's, by
    # Sherman-Morrison: (Q + q_d w w^T) u = q_d beta w.
    clf_at_zero = beta < 0
    m = w_x * w_x / q_x + w_y * w_y / q_y
    k = jnp.where(clf_at_zero, q_d * beta / (1.0 + q_d * m), 0.0)
    free_u_x, free_u_y = k * w_x / q_x, k * w_y / q_y
    free_viol = jnp.full_like(free_u_x, -jnp.inf)
    for j in range(num_lines):
        free_viol = jnp.maximum(free_viol, n_x[j] * free_u_x + n_y[j] * free_u_y - b_n[j])
    free_feas = free_viol <= feas_tol

    # --- multipliers of each line candidate, on unit rows ------------------------------
    # Stationarity in u: g + lam_i n_i + lam_j n_j = 0 with g = Q u + q_d max(0, s) w the
    # gradient of f. Along d_i this gives lam_j = -g.d_i / cross_ij (>= 0 by 1-D
    # convexity: the clip is on the side where f decreases), then lam_i across it.
    s_line = w_x * line_u_x + w_y * line_u_y - beta
    g_x = q_x * line_u_x + q_d * jnp.maximum(s_line, 0.0) * w_x
    g_y = q_y * line_u_y + q_d * jnp.maximum(s_line, 0.0) * w_y
    g_n = g_x * n_x + g_y * n_y
    g_d = g_x * d_x + g_y * d_y
    cross_end = _cross(n_x, n_y, nj_x, nj_y)
    dot_end = n_x * nj_x + n_y * nj_y
    # A clipped segment whose clipping row was not found (rounding) gets no certificate.
    has_end = j_end >= 0
    lam_j = jnp.where(has_end, -g_d / jnp.where(has_end, cross_end, 1.0), 0.0)
    lam_i = -g_n - lam_j * dot_end
    # The rounding error of lam_i, from the sizes of the terms that make it up (the CLF
    # part of g can be 1e3 times the rest, so |g| itself would be far too loose).
    s_size = jnp.abs(w_x * line_u_x) + jnp.abs(w_y * line_u_y) + jnp.abs(beta)
    clf_on_line = q_d * jnp.where(s_line > 0, s_size, 0.0)
    g_n_size = (jnp.abs(q_x * line_u_x * n_x) + jnp.abs(q_y * line_u_y * n_y)
                + clf_on_line * (jnp.abs(w_x * n_x) + jnp.abs(w_y * n_y)))
    g_d_size = (jnp.abs(q_x * line_u_x * d_x) + jnp.abs(q_y * line_u_y * d_y)
                + clf_on_line * (jnp.abs(w_x * d_x) + jnp.abs(w_y * d_y)))
    cot_end = jnp.where(has_end, dot_end / jnp.where(has_end, cross_end, 1.0), 0.0)
    dual_tol = DUAL_ULPS * eps * (g_n_size + g_d_size * jnp.abs(cot_end))
    line_cert = (lam_i >= -dual_tol) & (has_end | ~clipped)

    # --- choose ------------------------------------------------------------------------
    # Rank 0: feasible and certified (KKT holds, so it is the optimum); 1: feasible;
    # 2: infeasible. Lowest rank wins, then the lowest objective f(u) - f(u_free) (the
    # unconstrained candidate scores 0), written so that the large CLF term cancels.
    e_x, e_y = line_u_x - free_u_x, line_u_y - free_u_y
    w_e = w_x * e_x + w_y * e_y
    obj_clf = 0.5 * (q_x * e_x * e_x + q_y * e_y * e_y + q_d * w_e * w_e
                     - q_d * jnp.minimum(s_line, 0.0) ** 2)
    obj_free = 0.5 * (q_x * line_u_x * line_u_x + q_y * line_u_y * line_u_y
                      + q_d * jnp.maximum(s_line, 0.0) ** 2)
    line_obj = jnp.where(clf_at_zero, obj_clf, obj_free)
    line_rank = jnp.where(line_feas, jnp.where(line_cert, 0.0, 1.0), 2.0)
    best_rank = jnp.where(free_feas, 0.0, 2.0)
    best_obj = jnp.zeros_like(best_rank)
    best = jnp.full_like(best_rank, num_lines)  # index num_lines: the free candidate
    for k in range(num_lines):
        better = (line_rank[k] < best_rank) | (
            (line_rank[k] == best_rank) & (line_obj[k] < best_obj))
        best_rank = jnp.where(better, line_rank[k], best_rank)
        best_obj = jnp.where(better, line_obj[k], best_obj)
        best = jnp.where(better, k, best)
    best = jnp.round(best / one)  # stored: read by every pick below

    # One-hot picks: a gather per batch element is slow on CPU.
    def pick(line_values, free_value):
        out = free_value
        for k in range(num_lines):
            out = jnp.where(best == k, line_values[k], out)
        return out

    # Picks are stored as well: otherwise each consumer of the outputs (the caller's
    # where, slices, stacks) recomputes them, reading the [n, lines] arrays by column.
    feasible = pick(line_feas.astype(dtype), free_feas.astype(dtype)) / one > 0.5
    u_x, u_y = pick(line_u_x, free_u_x) / one, pick(line_u_y, free_u_y) / one
    s_best = w_x * u_x + w_y * u_y - beta
    delta = jnp.maximum(s_best, 0.0)
    x = jnp.stack([u_x, u_y, delta])

    # --- multipliers and active set of the rows as given -------------------------------
    rows = jnp.arange(num_lines, dtype=dtype)
    on_line = rows == best
    best_lam_j = pick(lam_j, jnp.zeros_like(u_x)) / one
    best_j = jnp.round(pick(j_end, -jnp.ones_like(u_x)) / one)
    is_j = rows == best_j
    lam_unit = jnp.where(on_line, lam_i, 0.0) + jnp.where(is_j, best_lam_j, 0.0)
    lam_p = jnp.maximum(lam_unit, 0.0) / norm
    clf_active = clf_on & (s_best > 0)
    lam_0 = jnp.where(clf_active, q_d * delta * inv_c, 0.0)  # from q_d delta + lam_0 c = 0
    lam = jnp.concatenate([lam_0[None], lam_p])
    active = jnp.concatenate([clf_active[None], on_line | is_j])

    status = jnp.where(feasible, SOLVED, INFEASIBLE).astype(jnp.int32)
    x = jnp.where(feasible, x, 0.0)
    lam = jnp.where(feasible, lam, 0.0)
    active = active & feasible
    return x, lam, status, active


def _solve_flat(q, a, b, mask):
    """_core over a leading batch axis, in chunks of CHUNK problems.

    One vmap over a large batch streams every [batch, lines] intermediate through main
    memory; chunks keep them in cache (measured at batch 65536 on 2 cores: 2x faster).
    """
    if q.shape[0] <= CHUNK:
        return jax.vmap(_core)(q, a, b, mask)
    return jax.lax.map(lambda args: _core(*args), (q, a, b, mask), batch_size=CHUNK)


def _broadcast_unbatched(axis_size, in_batched, args):
    return [x if batched else jnp.broadcast_to(x, (axis_size,) + x.shape)
            for x, batched in zip(args, in_batched, strict=True)]


@jax.custom_batching.custom_vmap
def _flat(q, a, b, mask):
    return _solve_flat(q, a, b, mask)


@_flat.def_vmap
def _flat_rule(axis_size, in_batched, *args):
    # Nested vmaps (environments x agents) fold into one flat batch, so that the chunks
    # are CHUNK problems whatever the nesting.
    args = _broadcast_unbatched(axis_size, in_batched, args)
    n = args[0].shape[1]
    outs = _flat(*(x.reshape((axis_size * n,) + x.shape[2:]) for x in args))
    return tuple(o.reshape((axis_size, n) + o.shape[1:]) for o in outs), (True,) * len(outs)


@jax.custom_batching.custom_vmap
def _one(q, a, b, mask):
    return _core(q, a, b, mask)


@_one.def_vmap
def _one_rule(axis_size, in_batched, *args):
    outs = _flat(*_broadcast_unbatched(axis_size, in_batched, args))
    return outs, (True,) * len(outs)


def _forward(q, a, b, mask, config: SolverConfig):
    """One QP: (x [3], lam [R], status int32, active [R]), the contract of kkt.with_kkt_jvp.

    Under vmap (nested or not) the problems are solved as one flat batch, in chunks.
    """
    del config  # nothing to tune: the method is finite
    return _one(q, a, b, mask)


_solve = kkt.with_kkt_jvp(_forward)


def solve_inequality_form(q, a, b, mask, config: SolverConfig):
    """Solve ``min 0.5 x^T diag(q) x s.t. A x <= b`` (rows where mask) exactly.

    Shapes: q [3], a [R, 3], b [R], mask [R]; rows as in :func:`jcbf.model.qp.inequality_form`
    (CLF row first, box rows last). Returns (x [3], lam [R], status int32): status is
    SOLVED or INFEASIBLE, never UNCONVERGED. Differentiable in (q, a, b) through the
    active-set KKT system (:mod:`jcbf.model.qp.kkt`). `config` is accepted for the common
    interface and ignored.
    """
    return _solve(q, a, b, mask, config)
