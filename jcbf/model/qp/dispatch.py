"""Dispatch of the CLF-CBF QP to the solver that :class:`jcbf.config.SolverConfig` names.

:func:`solve` is the package's one entry point (re-exported as :func:`jcbf.model.qp.solve`);
:func:`solve_inequality_form` is the same dispatch on the inequality form of
:func:`jcbf.model.qp.problem.inequality_form`. ``exact`` is imported at module level and
``osqp`` on first use (to defer jaxopt); both import only :mod:`jcbf.model.qp.problem` and
:mod:`jcbf.model.qp.kkt`, never the package or this module, so there is no import cycle.
"""

from __future__ import annotations

import jax.numpy as jnp

from jcbf.config import SolverConfig
from jcbf.model.qp import exact
from jcbf.model.qp.problem import CLFCBFQP, SOLVED, QPSolution, inequality_form


def solve_inequality_form(q, a, b, mask, solver: SolverConfig):
    """Dispatch the inequality form to the named solver: (x [3], lam [R], status).

    Masked-out rows are zeroed here, once for every solver, so that whatever they hold
    cannot reach a solver's iterations (decentralisation depends on it).
    """
    a = jnp.where(mask[:, None], a, 0.0)
    b = jnp.where(mask, b, 1.0)
    if solver.name == "exact":
        backend = exact
    elif solver.name == "osqp":
        # Deferred so that jaxopt (unmaintained, warns on import, ~0.7 s to import) loads
        # only for the reference solver; no cycle, osqp never imports the package or this.
        from jcbf.model.qp import osqp as backend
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
