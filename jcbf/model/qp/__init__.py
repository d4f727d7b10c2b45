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

This package only re-exports; the code lives in its modules, which import downward only
(no import cycle; ``tests/test_import_cycles.py`` checks it):

* :mod:`~jcbf.model.qp.problem`: the status codes, :class:`CLFCBFQP`, :class:`QPSolution`
  and :func:`inequality_form` (imports nothing else of the package);
* :mod:`~jcbf.model.qp.kkt`: the active-set KKT algebra (polishing, gradients);
* :mod:`~jcbf.model.qp.exact`, :mod:`~jcbf.model.qp.osqp`: the two solvers of the
  inequality form (import ``problem`` and ``kkt``; ``osqp``, hence jaxopt, is imported on
  first use of that solver);
* :mod:`~jcbf.model.qp.dispatch`: :func:`solve` and :func:`solve_inequality_form`, which
  pick the solver named by :class:`jcbf.config.SolverConfig`.

Import from the package (``from jcbf.model import qp``; ``qp.solve``, ``qp.SOLVED``);
modules inside it import from :mod:`jcbf.model.qp.problem`, never from the package.
"""

from __future__ import annotations

from jcbf.model.qp import dispatch, exact, kkt, problem
from jcbf.model.qp.dispatch import solve, solve_inequality_form
from jcbf.model.qp.problem import (
    CLFCBFQP,
    INFEASIBLE,
    NUM_BOX_ROWS,
    SOLVED,
    STATUS_NAMES,
    UNCONVERGED,
    QPSolution,
    inequality_form,
)

__all__ = [
    "CLFCBFQP",
    "INFEASIBLE",
    "NUM_BOX_ROWS",
    "SOLVED",
    "STATUS_NAMES",
    "UNCONVERGED",
    "QPSolution",
    "dispatch",
    "exact",
    "inequality_form",
    "kkt",
    "problem",
    "solve",
    "solve_inequality_form",
]
