"""Active-set KKT algebra shared by every QP solver: polishing and exact gradients.

All functions work on the inequality form of :func:`jcbf.model.qp.inequality_form`::

    min 0.5 x^T diag(q) x   s.t.   A x <= b  (rows where mask)

At the optimum x* with multipliers lam >= 0 and active set S (rows with A_k x* = b_k):
``diag(q) x* + A_S^T lam_S = 0`` and ``A_S x* = b_S``. Differentiating these two equations
gives the tangent of (x*, lam) for tangents (dq, dA, db), valid wherever the active set is
locally stable. This is the one place where the QP's derivative is defined; solvers only
supply the forward solution (:func:`with_kkt_jvp`).

Rows are normalised to unit length before any linear algebra, so that the conditioning
does not depend on how far apart agents are (row norms scale with distance).
"""

from __future__ import annotations

import functools
from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np

# Dual regularisation: keeps the KKT matrix non-singular when more active rows than
# variables meet at a point (a box corner touched by a CBF row). Rows are unit length,
# so this is a relative size.
DUAL_RIDGE = 1e-7


def normalize_rows(a: jax.Array, b: jax.Array):
    """Scale each row of ``A x <= b`` to unit norm; zero rows stay zero (scale 1).

    Returns (a_n [R, n], b_n [R], scale [R]) with a_n = a * scale[:, None].
    """
    norm_sq = jnp.sum(a * a, axis=-1)
    nonzero = norm_sq > 0
    # Double where: the gradient of sqrt at 0 is infinite even in the untaken branch.
    scale = jnp.where(nonzero, jax.lax.rsqrt(jnp.where(nonzero, norm_sq, 1.0)), 1.0)
    return a * scale[:, None], b * scale, scale


# Iterative-refinement steps after the regularised solve: each removes the ridge's bias
# once more (as in OSQP's polishing), so the result is exact to f32 round-off.
REFINE_STEPS = 2


def spd_solve(s: jax.Array, r: jax.Array) -> jax.Array:
    """Solve s z = r for a small symmetric positive-definite s [n, n] (Cholesky).

    Written with jnp ops only (a static, unrolled loop over n) rather than LAPACK custom
    calls: on the CPU backend of jax 0.10.2 a LAPACK call inside these vmapped solves was
    seen to hang the runtime intermittently under load (README, "Known issues").
    """
    n = s.shape[-1]
    idx = jnp.arange(n)
    chol = jnp.zeros_like(s)
    work = s
    for j in range(n):
        pivot = jnp.sqrt(jnp.maximum(work[j, j], jnp.finfo(s.dtype).tiny))
        col = jnp.where(idx >= j, work[:, j] / pivot, 0.0)
        chol = chol.at[:, j].set(col)
        work = work - jnp.outer(col, col)
    y = jnp.zeros_like(r)
    for i in range(n):  # forward substitution: chol y = r
        y = y.at[i].set((r[i] - chol[i] @ y) / chol[i, i])
    z = jnp.zeros_like(r)
    for i in reversed(range(n)):  # back substitution: chol^T z = y
        z = z.at[i].set((y[i] - chol[:, i] @ z) / chol[i, i])
    return z


def _solve_kkt(q: jax.Array, a: jax.Array, active: jax.Array, f: jax.Array, g: jax.Array):
    """Solve ``diag(q) x + A_S^T lam_S = f``, ``A_S x = g_S``, ``lam_i = g_i`` off S.

    Eliminates x (diag(q) is diagonal and positive) and solves the Schur complement
    ``A_S diag(q)^-1 A_S^T lam_S = A_S diag(q)^-1 f - g_S``. A ridge of DUAL_RIDGE on the
    active block keeps it non-singular when more active rows than variables meet at one
    point; iterative-refinement steps then remove the ridge's bias. Returns (x, lam).
    """
    m = active.astype(a.dtype)
    a_q = a / q[None, :]  # A diag(q)^-1
    schur = (a_q @ a.T) * m[:, None] * m[None, :] + jnp.diag(DUAL_RIDGE * m + (1.0 - m))

    def regularised_solve(f_, g_):
        lam_ = spd_solve(schur, m * (a_q @ f_ - g_) + (1.0 - m) * g_)
        return (f_ - a.T @ (lam_ * m)) / q, lam_

    x, lam = regularised_solve(f, g)
    for _ in range(REFINE_STEPS):  # on the residuals of the exact, unregularised system
        res_f = f - q * x - a.T @ (lam * m)
        res_g = m * (g - a @ x) + (1.0 - m) * (g - lam)
        dx, dlam = regularised_solve(res_f, res_g)
        x, lam = x + dx, lam + dlam
    return x, lam


def polish(q: jax.Array, a: jax.Array, b: jax.Array, active: jax.Array):
    """Solve the equality-constrained QP on the rows `active` (rows unit-normalised).

    Returns (x [n], lam [R]); lam is zero off the active set. The result is the optimum
    of the full QP iff it is primal feasible and lam >= 0 (checked by the caller).
    """
    x, lam = _solve_kkt(q, a, active, jnp.zeros_like(q), jnp.where(active, b, 0.0))
    return x, jnp.where(active, lam, 0.0)


def kkt_tangent(q, a, b, x, lam, active, dq, da, db):
    """Tangent (dx, dlam) of the solution for tangents (dq, da, db) of the data.

    Shapes: q, dq [n]; a, da [R, n]; b, db [R]; x [n]; lam, active [R].
    Rows are normalised internally; lam and dlam are for the rows as given.
    """
    (a_n, b_n, scale), (da_n, db_n, dscale) = jax.jvp(normalize_rows, (a, b), (da, db))
    lam_n = lam / scale
    m = active.astype(a.dtype)
    rhs_top = -(dq * x) - da_n.T @ (lam_n * m)
    rhs_bottom = m * (db_n - da_n @ x)
    dx, dlam_n = _solve_kkt(q, a_n, active, rhs_top, rhs_bottom)
    dlam_n = jnp.where(active, dlam_n, 0.0)
    # lam = lam_n * scale, so dlam = dlam_n * scale + lam_n * dscale.
    dlam = dlam_n * scale + lam_n * dscale
    return dx, dlam


def with_kkt_jvp(forward: Callable) -> Callable:
    """Give a forward QP solver exact active-set gradients.

    `forward(q, a, b, mask, config) -> (x, lam, status, active)` must return the optimum
    x [n], multipliers lam [R] (for the rows as given), an int status (0 = solved) and the
    boolean active set [R]; `config` is a hashable, static solver configuration. The
    returned function `(q, a, b, mask, config) -> (x, lam, status)` has a custom JVP from
    :func:`kkt_tangent`; its tangent is zero where the status is not solved (the
    controller then applies u = 0, a constant).
    """

    @functools.partial(jax.custom_jvp, nondiff_argnums=(4,))
    def solve(q, a, b, mask, config):
        x, lam, status, _ = forward(q, a, b, mask, config)
        return x, lam, status

    @solve.defjvp
    def solve_jvp(config, primals, tangents):
        q, a, b, mask = primals
        dq, da, db, _ = tangents
        x, lam, status, active = forward(q, a, b, mask, config)
        solved = status == 0
        active = active & mask & solved
        dx, dlam = kkt_tangent(q, a, b, x, lam, active, dq, da, db)
        dx = jnp.where(solved, dx, 0.0)
        dlam = jnp.where(solved, dlam, 0.0)
        status_tangent = np.zeros(np.shape(status), dtype=jax.dtypes.float0)
        return (x, lam, status), (dx, dlam, status_tangent)

    return solve
