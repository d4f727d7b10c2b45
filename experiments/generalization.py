"""Generalisation (paper Fig. 5): online vs best fixed vs random CBFs on randomly shifted
layouts of `generalization` (8 obstacles, 750 steps).

    python experiments/generalization.py [--quick] [--run RUN_DIR] [--seeds 20] \
        [--grid 10 10] [--search-first-seed 1000] [--test-seeds 20] [--test-first-seed 0] \
        [--updates U] [--num-envs E] [--num-steps T] [--seed S] [--max-steps N] \
        [--out results/generalization]

1. Train the online CBF policy on `generalization` into OUT/run (jcbf.train's defaults at
   the given scale; a complete run of the same config there is reused, an interrupted one
   finished), or use `--run RUN_DIR` as it is.
2. Grid-search the fixed CBF (jcbf.sweep, as in the feasibility experiment) on the search
   seeds SEARCH..SEARCH+S-1 (default 1000..1019).
3. Test online, the best fixed and the random CBF (parameters redrawn uniformly every 10
   steps) on the test seeds TEST..TEST+K-1 (default 0..19, the paper's 20 random
   initialisations).

The random shift of the paper is the scenario's own seeded perturbation (starts, goals and
obstacles each move by up to 0.3 m per axis, env.reset with jax.random.PRNGKey(seed)), so
each seed is one shifted layout; the search and test seeds must not overlap, so the fixed
CBF is never tuned on a test layout. Training draws its layouts from the PPO key stream of
the training seed, not from PRNGKey(test seed).

Writes in OUT: config.json (first), results.json (mean/std and per-episode values of every
metric per method), bars.png (SPL and PCTSpeed, mean ± std, Fig. 5b), summary.md,
online.png (first test seed's trajectories, Fig. 5a), search/ (the sweep: sweep.json,
best.json, best_rollout.npz, heatmap.png), and the eval folders online/, best_fixed/,
random/ (eval.json and one rollout file per test seed).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from jcbf import paper as ex
from jcbf import plot, sweep
from jcbf.cli import experiments as excli
from jcbf.cli.common import cli_main
from jcbf.common.errors import InputError
from jcbf.common.files import check_writable
from jcbf.config import to_jsonable
from jcbf.scenarios import get_scenario

SCENARIO = "generalization"
DEFAULT_SEARCH_FIRST_SEED = 1000
LABELS = {"online": "online CBF", "best_fixed": "best fixed CBF", "random": "random CBF"}


def build_parser() -> excli.ExperimentParser:
    c, q = ex.CPU_SCALE, ex.QUICK_SCALE
    parser = excli.ExperimentParser(prog="python experiments/generalization.py",
                                 description=__doc__.split("\n\n")[0],
                                 epilog=excli.scale_epilog(grid=True))
    excli.add_scale_arguments(
        parser, default_out="results/generalization", grid=True,
        seeds_help=f"grid-search seeds (default {c.seeds}; --quick {q.seeds})")
    parser.add_argument("--search-first-seed", type=int, default=DEFAULT_SEARCH_FIRST_SEED,
                        help="first grid-search seed (default "
                             f"{DEFAULT_SEARCH_FIRST_SEED})")
    parser.add_argument("--test-seeds", type=int, default=None,
                        help=f"test layouts (default {c.seeds}, the paper's 20; --quick "
                             f"{q.seeds})")
    parser.add_argument("--test-first-seed", type=int, default=0,
                        help="first test seed (default 0)")
    parser.add_argument("--run", metavar="RUN_DIR", default=None,
                        help="use this trained run folder (jcbf.train) instead of training")
    return parser


@cli_main(flags=excli.FLAGS)
def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    scale = excli.resolve_scale(args)
    scenario = get_scenario(SCENARIO)
    search_seeds = excli.seed_range(args.search_first_seed, scale.seeds, "--search-first-seed",
                                 "--seeds")
    default_test = (ex.QUICK_SCALE if args.quick else ex.CPU_SCALE).seeds
    num_test = default_test if args.test_seeds is None else args.test_seeds
    test_seeds = excli.seed_range(args.test_first_seed, num_test, "--test-first-seed",
                               "--test-seeds")
    overlap = set(search_seeds) & set(test_seeds)
    if overlap:
        raise InputError(f"the grid-search seeds {search_seeds[0]}..{search_seeds[-1]} "
                         f"overlap the test seeds {test_seeds[0]}..{test_seeds[-1]} (e.g. "
                         f"{min(overlap)}); move --search-first-seed or --test-first-seed")
    num_zeta, num_eta = scale.grid
    zetas, etas = sweep.grid_axes(num_zeta=num_zeta, num_eta=num_eta)
    config = ex.train_config(SCENARIO, scale, args.seed)
    out = Path(args.out)
    check_writable(out / ex.CONFIG_FILE, "output folder (--out)")
    policy = ex.load_run(args.run) if args.run else None
    ex.write_json(out / ex.CONFIG_FILE, {
        "experiment": "generalization (paper Fig. 5)",
        "argv": sys.argv[1:] if argv is None else argv, "scale": to_jsonable(scale),
        "scenario": SCENARIO, "search_seeds": search_seeds, "test_seeds": test_seeds,
        "run": str(args.run) if args.run else str(out / "run"),
        "train_config": to_jsonable(policy.config if policy else config),
        "best_criterion": sweep.BEST_CRITERION,
    }, "config file")

    if policy is None:
        policy = ex.train_or_load(config, scenario, out / "run", progress=not args.no_progress)
    grid = sweep.parameter_grid(num_zeta=num_zeta, num_eta=num_eta)
    search = sweep.run_sweep(scenario, grid, search_seeds, policy.controller, scale.max_steps,
                             log=ex.log)
    _, best = sweep.write_sweep(search, out / "search", scenario_name=SCENARIO, zetas=zetas,
                                etas=etas, solver=policy.controller.solver.name)
    theta = search.grid[best]
    ex.log(f"best fixed CBF {ex.format_cbf_params(theta)}; testing on {len(test_seeds)} "
           "seeds...")
    online = ex.evaluate_online(policy, scenario, test_seeds, scale.max_steps)
    fixed = ex.evaluate_fixed(scenario, {"best_fixed": theta}, test_seeds, policy.controller,
                              scale.max_steps)["best_fixed"]
    random = ex.evaluate_random(scenario, test_seeds, policy.controller, scale.max_steps)
    methods = [online, fixed, random]
    for ev in methods:
        ex.write_evaluation(ev, out / ev.method, meta={"scenario": SCENARIO,
                                                       **policy.describe()})
    plot.plot_rollout(online.record(test_seeds[0]), out / "online.png",
                      title=f"{SCENARIO}, online CBF, seed {test_seeds[0]}")
    plot.plot_metric_bars(
        {ev.method: ev.summary for ev in methods}, out / "bars.png", ("spl", "pct_speed"),
        method_labels=LABELS,
        title=f"{SCENARIO}: {len(test_seeds)} shifted layouts (seeds "
              f"{test_seeds[0]}..{test_seeds[-1]})")

    results = {"experiment": "generalization", "scenario": SCENARIO,
               "search_seeds": search_seeds, "test_seeds": test_seeds,
               "grid": [num_zeta, num_eta], "best_index": best,
               "best_search_metrics": {k: {"mean": float(v["mean"][best]),
                                           "std": float(v["std"][best])}
                                       for k, v in search.summary.items()},
               "policy": policy.describe(), "methods": ex.method_results(methods)}
    ex.write_json(out / ex.RESULTS_FILE, results, "results file")
    cap = "" if scale.max_steps is None else f", episodes capped at {scale.max_steps} steps"
    text = (f"## Generalisation (paper Fig. 5): `{SCENARIO}`\n\n"
            f"{ex.describe_policy(policy)} Best fixed CBF: grid search over {num_zeta} x "
            f"{num_eta} (zeta, eta) on seeds {search_seeds[0]}..{search_seeds[-1]}; random "
            f"CBF: parameters redrawn uniformly every 10 steps. Tested on the shifted "
            f"layouts of seeds {test_seeds[0]}..{test_seeds[-1]} (disjoint from the search "
            f"seeds); mean ± std{cap}. Bars: `bars.png`.\n\n"
            + ex.methods_table(methods, labels=LABELS))
    ex.write_text(out / ex.SUMMARY_FILE, text, "summary")
    print(json.dumps({"out": str(out), **{
        f"{ev.method}/{m}": ev.summary[m]["mean"] for ev in methods
        for m in ("spl", "pct_speed")}}, sort_keys=True))
    return 0


if __name__ == "__main__":
    sys.exit(main())
