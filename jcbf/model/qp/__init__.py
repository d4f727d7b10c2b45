"""The per-agent CLF-CBF QP (DESIGN section 1) behind one small interface.

One agent's problem, in the variables ``x = (u_x, u_y, delta)``::

    minimise    ||u||^2 + xi * delta^2
    subject to  clf_a . u - delta <= clf_b           (CLF with slack)
                cbf_g[k] . u <= cbf_h[k]             (CBF rows where cbf_mask[k])
                -u_max <= u_x, u_y <= u_max          (box)

:class:`CLFCBFQP` holds one problem; :func:`solve` returns a :class:`QPSolution`. Both are
written for one agent; batch them with ``jax.vmap``. Every solver works on the same
inequality form (:func:`inequality_form`: ``A x <= b`` with a row mask) and returns primal
and dual solutions, so that gradients come from one place, the active-set KKT system in
:mod:`jcbf.model.qp.kkt`, whatever the solver.

Status codes: ``SOLVED`` (``u`` is the optimum), ``INFEASIBLE`` (the CBF rows and the box
have no common point), ``UNCONVERGED`` (the iterative solver stopped without an answer;
its iterate is *not* a solution).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from jcbf.config import SolverConfig

SOLVED = 0
INFEASIBLE = 1
UNCONVERGED = 2
STATUS_NAMES = ("solved", "infeasible", "unconverged")

NUM_BOX_ROWS = 4


@struct.dataclass
class CLFCBFQP:
    """One agent's QP. Shapes: clf_a [2], clf_b [], cbf_g [K, 2], cbf_h [K], cbf_mask [K]."""

    clf_a: jax.Array
    clf_b: jax.Array
    cbf_g: jax.Array
    cbf_h: jax.Array
    cbf_mask: jax.Array
    u_max: jax.Array
    xi: jax.Array

    @property
    def num_cbf_rows(self) -> int:
        return self.cbf_g.shape[-2]


@struct.dataclass
class QPSolution:
    """Solution of one QP: u [2] (m/s), delta [], status [] int32, multipliers [R].

    ``u`` and ``delta`` are zero unless ``status == SOLVED``. ``multipliers`` are the
    Lagrange multipliers of the rows of :func:`inequality_form` (CLF, CBF..., box).
    """

    u: jax.Array
    delta: jax.Array
    status: jax.Array
    multipliers: jax.Array

    @property
    def feasible(self) -> jax.Array:
        return self.status == SOLVED


def inequality_form(qp: CLFCBFQP):
    """The QP as ``min 0.5 x^T diag(q) x  s.t.  A x <= b`` on the rows where ``mask``.

    Returns q [3], A [R, 3], b [R], mask [R] bool with R = 1 + K + 4, rows ordered CLF,
    CBF rows, box (+u_x, -u_x, +u_y, -u_y). Masked-out rows are zeroed (A = 0, b = 1), so
    they are satisfied by every x and carry no gradient.
    """
    dtype = qp.cbf_g.dtype
    k = qp.num_cbf_rows
    q = jnp.stack([2.0, 2.0, 2.0 * qp.xi]).astype(dtype)
    clf_row = jnp.concatenate([qp.clf_a, -jnp.ones((1,), dtype)])
    cbf_rows = jnp.concatenate([qp.cbf_g, jnp.zeros((k, 1), dtype)], axis=1)
    box_rows = jnp.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0]], dtype)
    a = jnp.concatenate([clf_row[None], cbf_rows, box_rows], axis=0)
    b = jnp.concatenate([qp.clf_b[None], qp.cbf_h, jnp.broadcast_to(qp.u_max, (NUM_BOX_ROWS,))])
    mask = jnp.concatenate(
        [jnp.ones((1,), bool), qp.cbf_mask, jnp.ones((NUM_BOX_ROWS,), bool)]
    )
    a = jnp.where(mask[:, None], a, 0.0)
    b = jnp.where(mask, b, 1.0)
    return q, a, b.astype(dtype), mask


def solve_inequality_form(q, a, b, mask, solver: SolverConfig):
    """Dispatch the inequality form to the named solver: (x [3], lam [R], status).

    Masked-out rows are zeroed here, once for every solver, so that whatever they hold
    cannot reach a solver's iterations (decentralisation depends on it).
    """
    a = jnp.where(mask[:, None], a, 0.0)
    b = jnp.where(mask, b, 1.0)
    if solver.name == "osqp":
        from jcbf.model.qp import osqp as backend
    elif solver.name == "exact":
        from jcbf.model.qp import exact as backend
    else:  # SolverConfig validates names; this guards hand-built configs.
        raise ValueError(f"unknown solver {solver.name!r}")
    return backend.solve_inequality_form(q, a, b, mask, solver)


def solve(qp: CLFCBFQP, solver: SolverConfig = SolverConfig()) -> QPSolution:
    """Solve one QP with the named solver; differentiable in every field of `qp`."""
    q, a, b, mask = inequality_form(qp)
    x, lam, status = solve_inequality_form(q, a, b, mask, solver)
    solved = status == SOLVED
    x = jnp.where(solved, x, 0.0)
    return QPSolution(u=x[:2], delta=x[2], status=status, multipliers=lam)
