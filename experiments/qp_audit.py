"""Audit a QP solver against an independent one (Clarabel, float64) on random instances.

    python experiments/qp_audit.py [--solver osqp|exact] [--num 2000] [--seed 0] [--json P]

Prints, for each kind of instance (:data:`jcbf.bench.instances.KINDS`), how the solver's status
compares with the reference verdict, the false-flag rate (INFEASIBLE on a feasible
instance), the miss rate (a "solution" of an infeasible instance), the unconverged rate,
and the largest |u - u_ref| on instances both solve. The README quotes its output.
"""

from __future__ import annotations

import argparse
import collections
import json
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from jcbf.bench.clarabel_qp import feasibility_margin, reference_solve
from jcbf.bench.instances import random_problems
from jcbf.config import SolverConfig
from jcbf.model.qp import INFEASIBLE, SOLVED, UNCONVERGED, solve_inequality_form

# Instances whose CBF+box feasibility margin is within this of zero are ambiguous in f32.
BOUNDARY = 1e-6


def audit(solver: str, num: int, seed: int, tol: float = 1e-3) -> dict:
    probs = random_problems(np.random.default_rng(seed), num)
    config = SolverConfig(name=solver, tol=tol)
    batched = jax.jit(jax.vmap(lambda q, a, b, m: solve_inequality_form(q, a, b, m, config)))
    x, _, status = jax.device_get(batched(*(jnp.asarray(probs[k]) for k in "q a b mask".split())))
    counts = collections.Counter()
    by_kind = collections.defaultdict(collections.Counter)
    max_du = 0.0
    worst_miss_margin = 0.0  # most negative feasibility margin the solver "solved"
    for i in range(num):
        args = [probs[k][i].astype(np.float64) for k in ("q", "a", "b", "mask")]
        margin = feasibility_margin(args[1], args[2], args[3])
        if abs(margin) < BOUNDARY:
            counts["boundary (excluded)"] += 1
            continue
        feasible = margin > 0
        s = int(status[i])
        key = {
            (True, SOLVED): "feasible, solved",
            (True, INFEASIBLE): "feasible, flagged infeasible (false flag)",
            (True, UNCONVERGED): "feasible, unconverged",
            (False, SOLVED): "infeasible, 'solved' (miss)",
            (False, INFEASIBLE): "infeasible, flagged infeasible",
            (False, UNCONVERGED): "infeasible, unconverged (miss)",
        }[(feasible, s)]
        counts[key] += 1
        by_kind[str(probs["kind"][i])][key] += 1
        if not feasible and s == SOLVED:
            worst_miss_margin = min(worst_miss_margin, margin)
        if feasible and s == SOLVED:
            x_ref, _ = reference_solve(*args)
            max_du = max(max_du, float(np.max(np.abs(x[i][:2] - x_ref[:2]))))
    n_feasible = sum(v for k, v in counts.items() if k.startswith("feasible"))
    n_infeasible = sum(v for k, v in counts.items() if k.startswith("infeasible"))
    rates = {
        "false_flag_rate": counts["feasible, flagged infeasible (false flag)"] / max(n_feasible, 1),
        "unconverged_rate_feasible": counts["feasible, unconverged"] / max(n_feasible, 1),
        "miss_rate": (counts["infeasible, 'solved' (miss)"]
                      + counts["infeasible, unconverged (miss)"]) / max(n_infeasible, 1),
        "max_abs_du_solved": max_du,
        "worst_solved_miss_margin": worst_miss_margin,
    }
    return {"solver": solver, "tol": tol, "num": num, "seed": seed, "counts": dict(counts),
            "by_kind": {k: dict(v) for k, v in by_kind.items()}, "rates": rates,
            "feasible": n_feasible, "infeasible": n_infeasible}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--solver", choices=("osqp", "exact"), default="osqp")
    parser.add_argument("--num", type=int, default=2000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--tol", type=float, default=1e-3)
    parser.add_argument("--json", default=None)
    args = parser.parse_args()
    result = audit(args.solver, args.num, args.seed, args.tol)
    print(f"{args.solver} (tol {args.tol}) on {args.num} instances, seed {args.seed}:")
    for key, value in sorted(result["counts"].items()):
        print(f"  {key:45s} {value}")
    for key, value in result["rates"].items():
        print(f"  {key:45s} {value:.4g}")
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
