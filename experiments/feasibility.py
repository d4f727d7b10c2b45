"""Feasibility (paper Fig. 4): online CBFs vs the best fixed CBF of an exhaustive grid
search on `narrow_passage`, `cross` and `singularity`.

    python experiments/feasibility.py [--quick] [--scenarios NAME ...] \
        [--runs-dir DIR | --run RUN_DIR] [--seeds 20] [--grid 10 10] [--updates U] \
        [--num-envs E] [--num-steps T] [--seed S] [--max-steps N] [--out results/feasibility]

For each scenario:

1. Train the online CBF policy on it into OUT/<scenario>/run (jcbf.train's defaults at the
   given scale; a complete run of the same config there is reused, an interrupted one
   finished); or use DIR/<scenario> of `--runs-dir` as it is; or one run folder `--run`
   for every scenario (the GNN runs on any number of agents and obstacles).
2. Grid-search the fixed CBF (jcbf.sweep: zeta geometric over [0.1, 10], eta linear over
   [1, 2], zeta_a = zeta_o, eta_a = eta_o; the best has the highest mean episode success,
   then SPL) on seeds 0..S-1, in one compiled call.
3. Play the online policy on the same seeds.

Writes in OUT: config.json (first), summary.md (per scenario, online vs best fixed),
results.json, and per scenario OUT/<scenario>/: the sweep's sweep.json, best.json,
best_rollout.npz and heatmap.png; online/ and best_fixed/ eval folders (eval.json and one
rollout file per seed); online.png and best_fixed.png (seed-0 trajectories, Fig. 4);
results.json.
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

SCENARIOS = ("narrow_passage", "cross", "singularity")
LABELS = {"online": "online CBF", "best_fixed": "best fixed CBF"}


def build_parser() -> excli.ExperimentParser:
    parser = excli.ExperimentParser(prog="python experiments/feasibility.py",
                                 description=__doc__.split("\n\n")[0],
                                 epilog=excli.scale_epilog(grid=True))
    excli.add_scale_arguments(parser, default_out="results/feasibility", grid=True)
    parser.add_argument("--scenarios", nargs="+", metavar="NAME", default=list(SCENARIOS),
                        help=f"scenarios to run (default: {' '.join(SCENARIOS)})")
    runs = parser.add_mutually_exclusive_group()
    runs.add_argument("--runs-dir", metavar="DIR", default=None,
                      help="use the trained run folders DIR/<scenario> instead of training")
    runs.add_argument("--run", metavar="RUN_DIR", default=None,
                      help="use this one trained run folder for every scenario")
    return parser


def run_scenario(name: str, scale: ex.Scale, seeds: list[int], policy: ex.TrainedPolicy,
                 out: Path) -> dict:
    """Sweep, online evaluation and outputs of one scenario; returns its results."""
    scenario = get_scenario(name)
    num_zeta, num_eta = scale.grid
    zetas, etas = sweep.grid_axes(num_zeta=num_zeta, num_eta=num_eta)
    grid = sweep.parameter_grid(num_zeta=num_zeta, num_eta=num_eta)
    result = sweep.run_sweep(scenario, grid, seeds, policy.controller, scale.max_steps,
                             log=ex.log)
    _, best = sweep.write_sweep(result, out, scenario_name=name, zetas=zetas, etas=etas,
                                solver=policy.controller.solver.name)
    fixed = ex.evaluation_from_sweep(result, best, "best_fixed")
    ex.log(f"{name}: best fixed CBF {ex.format_cbf_params(fixed.cbf_params)}; online CBF on "
           f"{len(seeds)} seeds...")
    online = ex.evaluate_online(policy, scenario, seeds, scale.max_steps)
    methods = [online, fixed]
    for ev in methods:
        ex.write_evaluation(ev, out / ev.method, meta={"scenario": name, **policy.describe()})
        plot.plot_rollout(ev.record(seeds[0]), out / f"{ev.method}.png",
                          title=f"{name}, {LABELS[ev.method]}, seed {seeds[0]}")
    results = {"experiment": "feasibility", "scenario": name, "seeds": seeds,
               "grid": [num_zeta, num_eta], "best_index": best, "policy": policy.describe(),
               "methods": ex.method_results(methods)}
    ex.write_json(out / ex.RESULTS_FILE, results, "results file")
    return {"results": results, "methods": methods, "policy": policy}


def summary_text(per_scenario: dict[str, dict], seeds: list[int], scale: ex.Scale) -> str:
    header = ["scenario", "method", "CBF parameters (zeta_a, zeta_o, eta_a, eta_o)"]
    header += [ex.metric_label(c) for c in ex.TABLE_METRICS]
    rows = []
    for name, item in per_scenario.items():
        for ev in item["methods"]:
            rows.append([name, LABELS[ev.method], ex.format_cbf_params(ev.cbf_params)]
                        + ex.metric_table_rows(ev.summary))
    policies = "\n".join(f"- `{name}`: {ex.describe_policy(item['policy'])}"
                         for name, item in per_scenario.items())
    cap = "" if scale.max_steps is None else f", episodes capped at {scale.max_steps} steps"
    return (f"## Feasibility (paper Fig. 4): online vs best fixed CBF\n\n"
            f"Best fixed CBF: exhaustive grid search over {scale.grid[0]} x {scale.grid[1]} "
            f"(zeta, eta) in [0.1, 10] x [1, 2] (highest mean episode success, then SPL), on "
            f"the same seeds as the online policy. Mean ± std over seeds "
            f"{seeds[0]}..{seeds[-1]}{cap}.\n\n{policies}\n\n"
            + ex.markdown_table(header, rows))


def run_location(args, out: Path, name: str) -> Path:
    """Where the run of scenario `name` comes from (or is trained into)."""
    if args.run is not None:
        return Path(args.run)
    if args.runs_dir is not None:
        return Path(args.runs_dir) / name
    return out / name / "run"


@cli_main(flags=excli.FLAGS)
def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    scale = excli.resolve_scale(args)
    names = list(dict.fromkeys(args.scenarios))
    for name in names:
        get_scenario(name)  # unknown names: one-line error before any work
    seeds = excli.seed_range(0, scale.seeds)
    sweep.grid_axes(num_zeta=scale.grid[0], num_eta=scale.grid[1])
    out = Path(args.out)
    check_writable(out / ex.CONFIG_FILE, "output folder (--out)")
    shared = ex.load_run(args.run) if args.run else None
    given = {}  # scenario -> its run of --runs-dir, loaded before any work
    if args.runs_dir is not None:
        for name in names:
            if not (Path(args.runs_dir) / name).is_dir():
                raise InputError(f"--runs-dir: '{args.runs_dir}' has no run folder '{name}'")
            given[name] = ex.load_run(Path(args.runs_dir) / name, field="runs_dir")
    configs = {name: ex.train_config(name, scale, args.seed) for name in names}
    ex.write_json(out / ex.CONFIG_FILE, {
        "experiment": "feasibility (paper Fig. 4)",
        "argv": sys.argv[1:] if argv is None else argv, "scale": to_jsonable(scale),
        "scenarios": names, "seeds": seeds,
        "runs": {name: str(run_location(args, out, name)) for name in names},
        "train_configs": {name: to_jsonable(shared.config if shared else
                                            given[name].config if given else c)
                          for name, c in configs.items()},
        "best_criterion": sweep.BEST_CRITERION,
    }, "config file")

    per_scenario = {}
    for name in names:
        if shared is not None:
            policy = shared
        elif given:
            policy = given[name]
        else:
            policy = ex.train_or_load(configs[name], get_scenario(name), out / name / "run",
                                      progress=not args.no_progress)
        per_scenario[name] = run_scenario(name, scale, seeds, policy, out / name)

    ex.write_json(out / ex.RESULTS_FILE, {
        "experiment": "feasibility", "seeds": seeds,
        "scenarios": {n: item["results"] for n, item in per_scenario.items()}},
        "results file")
    ex.write_text(out / ex.SUMMARY_FILE, summary_text(per_scenario, seeds, scale), "summary")
    print(json.dumps({"out": str(out), **{
        f"{n}/{ev.method}": ev.summary["episode_success"]["mean"]
        for n, item in per_scenario.items() for ev in item["methods"]}}, sort_keys=True))
    return 0


if __name__ == "__main__":
    sys.exit(main())
