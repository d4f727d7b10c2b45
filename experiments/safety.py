"""Safety report: collisions while every QP was feasible, their cause, and a remedy.

    python experiments/safety.py [--scenario generalization] [--seeds 100] [--zeta 1]
        [--eta 1] [--out results/safety]

Runs fixed-CBF episodes (zeta = 1, eta = 1 by default) on seeds 0..S-1 under both
neighbour models -- DESIGN's ``velocity`` model (agent i predicts v_j) and the
``reciprocal`` half-responsibility model -- in one compiled call each, classifies every
new overlap with jcbf.rollout.safety.collision_causes, and writes OUT/safety.json and
OUT/summary.md (counts and causes, and the navigation metrics each model costs).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from jcbf import policies, rollout
from jcbf.cli.common import cli_main
from jcbf.common.errors import InputError
from jcbf.common.files import atomic_write, check_writable
from jcbf.config import NEIGHBOUR_MODELS, ControllerConfig, dump_config
from jcbf.model import env
from jcbf.rollout import metrics, safety
from jcbf.scenarios import get_scenario

CAUSE_COLUMNS = ("new_agent_feasible", "round_off", "prediction", "discretisation",
                 "max_depth_agent", "new_obstacle_feasible", "obstacle_round_off",
                 "obstacle_discretisation", "obstacle_solver", "max_depth_obstacle",
                 "episodes_with_collision", "min_clearance")
METRIC_COLUMNS = ("episode_success", "spl", "pct_speed", "infeasible_rate", "steps_to_goal")


def run_model(scenario, model: str, theta: np.ndarray, seeds: range) -> dict:
    config = ControllerConfig(neighbour_model=model)
    params = env.make_env_params(scenario, config)
    start = time.perf_counter()
    traj, m = rollout.compiled_fixed_cbf_rollouts(
        rollout.episode_keys(seeds), params, jnp.asarray(theta[None], jnp.float32),
        num_steps=scenario.max_steps)
    traj, m = jax.device_get(jax.block_until_ready((traj, m)))
    seconds = time.perf_counter() - start
    per_episode = []
    for s in range(len(seeds)):
        record = rollout.to_record(jax.tree.map(lambda x, s=s: x[0, s], traj), params)
        per_episode.append(safety.collision_causes(record))
    return {"causes": safety.total_causes(per_episode),
            "metrics": metrics.summarize({k: np.asarray(v)[0] for k, v in m.items()}),
            "wall_s_incl_compile": round(seconds, 2), "config": json.loads(dump_config(config))}


def summary_table(results: dict) -> str:
    lines = ["| model | " + " | ".join(CAUSE_COLUMNS) + " |",
             "|---" * (len(CAUSE_COLUMNS) + 1) + "|"]
    for model, r in results.items():
        c = r["causes"]
        cells = [f"{c[k]:.2e}" if isinstance(c[k], float) else str(c[k])
                 for k in CAUSE_COLUMNS]
        lines.append(f"| {model} | " + " | ".join(cells) + " |")
    lines += ["", "| model | " + " | ".join(METRIC_COLUMNS) + " |",
              "|---" * (len(METRIC_COLUMNS) + 1) + "|"]
    for model, r in results.items():
        m = r["metrics"]
        cells = [f"{m[k]['mean']:.3g} ± {m[k]['std']:.2g}" for k in METRIC_COLUMNS]
        lines.append(f"| {model} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


@cli_main
def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="generalization")
    parser.add_argument("--seeds", type=int, default=100)
    parser.add_argument("--zeta", type=float, default=1.0)
    parser.add_argument("--eta", type=float, default=1.0)
    parser.add_argument("--max-steps", type=int, default=None)
    parser.add_argument("--out", default="results/safety")
    args = parser.parse_args(argv)
    if args.seeds < 1:
        raise InputError(f"--seeds must be >= 1, got {args.seeds}")
    theta = policies.fixed_cbf_params(args.zeta, args.eta)
    out = Path(args.out)
    check_writable(out / "safety.json", "output folder")
    scenario = get_scenario(args.scenario)
    if args.max_steps is not None:
        if args.max_steps < 1:
            raise InputError(f"--max-steps must be >= 1, got {args.max_steps}")
        import dataclasses

        scenario = dataclasses.replace(scenario, max_steps=args.max_steps)
    seeds = range(args.seeds)
    results = {model: run_model(scenario, model, theta, seeds) for model in NEIGHBOUR_MODELS}
    report = {"scenario": scenario.name, "seeds": [0, args.seeds - 1],
              "cbf_params": theta.tolist(), "results": results}
    text = json.dumps(report, indent=2, sort_keys=True)
    atomic_write(out / "safety.json", lambda fh: fh.write(text.encode()), "safety report")
    table = summary_table(results)
    atomic_write(out / "summary.md", lambda fh: fh.write(table.encode()), "safety summary")
    print(table)
    return 0


if __name__ == "__main__":
    sys.exit(main())
