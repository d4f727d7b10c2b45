"""Fixed CBF (zeta, eta) = (1, 1) on every named scenario: which ones does it solve?

    python experiments/fixed_cbf.py [--seeds 5] [--solver exact|osqp] [--out results/fixed_cbf]
        [--docs docs]

Runs all seeds of a scenario in one compiled call (jcbf.rollout.fixed_cbf_rollouts),
writes ``OUT/summary.json`` and ``OUT/summary.md`` (mean and std of every metric), the
seed-0 rollout of each scenario as ``OUT/<name>.npz``, and, with ``--docs``, the
README's pictures: ``DOCS/scenarios/<name>.png`` (layout) and
``DOCS/rollouts/<name>_fixed.png`` (the seed-0 trajectories).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from jcbf import plot, rollout
from jcbf.config import ControllerConfig, SolverConfig
from jcbf.model import env
from jcbf.rollout import metrics, records
from jcbf.scenarios import NAMED_SCENARIOS, get_scenario

COLUMNS = ("episode_success", "success", "spl", "pct_speed", "infeasible_rate",
           "unconverged_rate", "collisions", "min_clearance", "steps_to_goal")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--solver", choices=("osqp", "exact"), default="exact")
    parser.add_argument("--zeta", type=float, default=1.0)
    parser.add_argument("--eta", type=float, default=1.0)
    parser.add_argument("--out", default="results/fixed_cbf")
    parser.add_argument("--docs", default=None)
    args = parser.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    config = ControllerConfig(solver=SolverConfig(name=args.solver))
    theta = jnp.asarray([[args.zeta, args.zeta, args.eta, args.eta]], jnp.float32)
    keys = jax.random.split(jax.random.PRNGKey(0), args.seeds)
    summary = {}
    for name in NAMED_SCENARIOS:
        scenario = get_scenario(name)
        params = env.make_env_params(scenario, config)
        start = time.perf_counter()
        traj, m = rollout.compiled_fixed_cbf_rollouts(keys, params, theta,
                                                      num_steps=scenario.max_steps)
        traj, m = jax.block_until_ready((traj, m))
        seconds = time.perf_counter() - start
        summary[name] = {"wall_s_incl_compile": round(seconds, 2),
                         **metrics.summarize({k: np.asarray(v)[0] for k, v in m.items()})}
        first = jax.tree.map(lambda x: x[0, 0], traj)
        record = rollout.to_record(first, params)
        records.save_rollout(out / f"{name}.npz", record)
        if args.docs:
            docs = Path(args.docs)
            plot.plot_scenario(scenario, docs / "scenarios" / f"{name}.png")
            plot.plot_rollout(record, docs / "rollouts" / f"{name}_fixed.png",
                              title=f"{name}: fixed CBF ({args.zeta:g}, {args.eta:g}), seed 0")
        print(name, {k: round(summary[name][k]["mean"], 3) for k in COLUMNS}, flush=True)
    meta = {"solver": args.solver, "zeta": args.zeta, "eta": args.eta, "seeds": args.seeds,
            "scenarios": summary}
    (out / "summary.json").write_text(json.dumps(meta, indent=2))
    lines = ["| scenario | " + " | ".join(COLUMNS) + " |",
             "|---|" + "---|" * len(COLUMNS)]
    for name, row in summary.items():
        cells = [f"{row[c]['mean']:.3g} ± {row[c]['std']:.2g}" for c in COLUMNS]
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    (out / "summary.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
