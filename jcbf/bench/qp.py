"""The ``qp`` bench: the batched QP solvers side by side on realistic per-agent problems.

The problems are :func:`jcbf.bench.instances.realistic_problems` (random local states of
4 agents and 8 obstacles, K = 12 CBF rows, float32, rows built by
:func:`jcbf.model.cbf.agent_qp`). For each batch size and solver (``exact``; ``osqp`` at
the smaller batches only, it is slow under vmap) it reports QPs/s (best of repeats after a
warm-up, :mod:`jcbf.bench.timing`), CPU/wall time, compile time, XLA's flops per QP
(:mod:`jcbf.bench.costs`), the status counts, and osqp's largest control difference from
the exact solver on the problems both solved.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from typing import Any

import jax
import numpy as np

from jcbf.bench.costs import flops_per_item
from jcbf.bench.instances import NUM_AGENTS, NUM_OBSTACLES, realistic_problems
from jcbf.bench.timing import (
    aot,
    check_repeats_and_seed,
    check_sizes,
    progress,
    time_compiled,
)
from jcbf.common.validate import check_int, check_number
from jcbf.config import SolverConfig
from jcbf.model import qp
from jcbf.model.qp import exact

QP_BATCHES = (1, 1024, 4096, 65536)
OSQP_BATCHES = (1, 1024, 4096)


def batched_solver(solver: SolverConfig) -> Callable:
    """``qp.solve`` vmapped over a batch of problems."""
    return jax.vmap(lambda problem: qp.solve(problem, solver))


def _flops_per_qp(solver: SolverConfig, problems, compiled) -> float | None:
    """XLA's flops per QP. Cost analysis counts a loop body once, so for a batch that the
    exact solver runs in chunks (a loop over CHUNK problems at a time) this compiles the
    single-chunk program instead; osqp's figure is one pass of its ADMM loop either way."""
    batch = int(problems.cbf_h.shape[0])
    if solver.name == "exact" and batch > exact.CHUNK:
        one_chunk = jax.tree_util.tree_map(lambda x: x[:exact.CHUNK], problems)
        compiled, _ = aot(batched_solver(solver), (one_chunk,))
        batch = exact.CHUNK
    return flops_per_item(compiled, batch)


def time_solver(solver: SolverConfig, problems, repeats: int) -> dict[str, Any]:
    """Compile, warm up and time one batched solve. Returns the result dict (no names)."""
    batch = int(problems.cbf_h.shape[0])
    compiled, compile_s = aot(batched_solver(solver), (problems,))
    timing, solution = time_compiled(compiled, (problems,), repeats)
    best, best_cpu = timing["seconds_per_call"], timing["cpu_seconds_per_call"]
    status = np.asarray(solution.status)
    return {
        "qps_per_s": batch / best,
        "seconds_per_call": best,
        # This process's CPU seconds per call: with c cores free it can reach c x the
        # wall time; much less means the solver ran single-threaded or was crowded out.
        "cpu_seconds_per_call": best_cpu,
        "compile_s": compile_s,
        "flops_per_qp": _flops_per_qp(solver, problems, compiled),
        "status_counts": {name: int(np.sum(status == code))
                          for code, name in enumerate(qp.STATUS_NAMES)},
        "u": np.asarray(solution.u),
        "status": status,
    }


def check_qp_inputs(batches: Iterable[int], osqp_batches: Iterable[int], osqp_tol: float,
                    osqp_maxiter: int, repeats: int, seed: int
                    ) -> tuple[tuple[int, ...], tuple[int, ...]]:
    """Validate :func:`bench_qp`'s arguments (InputError naming the field); returns
    (batches, the osqp batches among them)."""
    batches = check_sizes("batches", batches)
    osqp_batches = tuple(b for b in check_sizes("osqp_batches", osqp_batches, allow_empty=True)
                         if b in batches)
    check_repeats_and_seed(repeats, seed)
    check_number("osqp_tol", osqp_tol, 0.0, inclusive=False)
    check_int("osqp_maxiter", osqp_maxiter, 1)
    return batches, osqp_batches


def bench_qp(batches, osqp_batches, osqp_tol: float, osqp_maxiter: int, repeats: int,
             seed: int) -> dict[str, Any]:
    """The qp benchmark's report (without machine info): every solver at every batch in
    `batches`, except osqp outside `osqp_batches` (listed as skipped)."""
    batches, osqp_batches = check_qp_inputs(batches, osqp_batches, osqp_tol, osqp_maxiter,
                                            repeats, seed)
    solvers = {
        "exact": SolverConfig(name="exact"),
        "osqp": SolverConfig(name="osqp", tol=osqp_tol, maxiter=osqp_maxiter),
    }
    all_problems = realistic_problems(jax.random.PRNGKey(seed), max(batches))
    results, skipped, exact_u = [], [], {}
    for batch in batches:
        problems = jax.tree_util.tree_map(lambda x, b=batch: x[:b], all_problems)
        for name, solver in solvers.items():
            if name == "osqp" and batch not in osqp_batches:
                skipped.append({"solver": name, "batch": batch,
                                "reason": "not in osqp_batches (too slow under vmap)"})
                continue
            progress(f"qp: timing {name} at batch {batch} ...")
            r = time_solver(solver, problems, repeats)
            u, status = r.pop("u"), r.pop("status")
            entry = {"solver": name, "batch": batch, **r}
            if name == "exact":
                exact_u[batch] = (u, status)
            else:
                # Sanity check that both solved the same problems to the same answer.
                u_ex, s_ex = exact_u[batch]
                both = (status == qp.SOLVED) & (s_ex == qp.SOLVED)
                entry["max_abs_du_vs_exact"] = (float(np.max(np.abs(u - u_ex)[both]))
                                                if both.any() else None)
            results.append(entry)

    rate = {(r["solver"], r["batch"]): r["qps_per_s"] for r in results}
    ratios = {str(b): rate[("exact", b)] / rate[("osqp", b)]
              for b in batches if ("osqp", b) in rate and ("exact", b) in rate}
    return {
        "benchmark": "qp",
        "instances": {"num_agents": NUM_AGENTS, "num_obstacles": NUM_OBSTACLES,
                      "cbf_rows": NUM_AGENTS + NUM_OBSTACLES, "dtype": "float32",
                      "seed": seed},
        "osqp_config": {"tol": osqp_tol, "maxiter": osqp_maxiter},
        "results": results,
        "ratios": {"exact_vs_osqp": ratios},
        "skipped": skipped,
    }
