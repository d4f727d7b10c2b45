"""The CLF-CBF QP as data: status codes, problem and solution types, the inequality form.

:class:`CLFCBFQP` holds one agent's problem, :class:`QPSolution` a solver's answer, and
:func:`inequality_form` turns the first into the ``A x <= b`` form every solver works on.

This module imports nothing from the rest of :mod:`jcbf.model.qp`, so that the solvers
(:mod:`~jcbf.model.qp.exact`, :mod:`~jcbf.model.qp.osqp`) and the dispatch between them
(:mod:`~jcbf.model.qp.dispatch`) can all import it without an import cycle. Callers use the
same names through the package, :mod:`jcbf.model.qp`.

Status codes: ``SOLVED`` (``u`` is the optimum), ``INFEASIBLE`` (the CBF rows and the box
have no common point), ``UNCONVERGED`` (the iterative solver stopped without an answer;
its iterate is *not* a solution). ``STATUS_NAMES[status]`` names them.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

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
