"""Feasibility (paper Fig. 4), tested fairly: online CBFs vs the best fixed CBF of an
exhaustive grid search on `narrow_passage`, `ordering_passage`, `cross`, `cross_dense` and
`singularity`, with a searched ORCA row beside them (skipped without pyrvo).

    python experiments/feasibility.py [--quick] [--scenarios NAME ...] \
        [--runs-dir DIR | --run RUN_DIR] [--train-seeds 0,1,2] [--updates U] \
        [--curve-every U] [--seeds 20] [--search-first-seed 1000] [--test-first-seed 0] \
        [--grid 10 10] [--num-envs E] [--num-steps T] [--max-steps N] \
        [--out results/feasibility]

For each scenario:

1. Grid-search the fixed CBF (jcbf.sweep: zeta geometric over [0.1, 10], eta linear over
   [1, 2], zeta_a = zeta_o, eta_a = eta_o) on the *search* seeds 1000..1019, and take the
   best by both rankings: collision-free (among the combinations none of whose search
   episodes overlaps deeper than 1 mm, the highest episode success, then SPL: the
   experiment's baseline) and success (colliding or not, as the paper's search reads).
2. Train the online CBF with every training seed into OUT/<scenario>/run/seed<k>
   (jcbf.train's defaults at the given scale; complete runs of the same config are
   reused, interrupted ones finished), checkpointing every --curve-every updates; or use
   DIR/<scenario> of `--runs-dir`, or `--run` for every scenario, as one seed.
3. Learning curves: every checkpoint's mean action on the search seeds; the training
   minutes to the first point with episode success >= 0.9 and < 0.1 deep collisions.
4. Test every method on the *test* seeds 0..19, disjoint from the search seeds: the
   online CBF with its mean action and with sampled actions, and both best fixed CBFs.

Nothing is chosen on the test seeds. Writes in OUT: config.json (first), summary.md,
results.json, methods.png (episode success and deep collisions of the online CBF, the best
collision-free fixed CBF and ORCA per scenario), and per scenario OUT/<scenario>/: search/
(the sweep: sweep.json with both seed ranges, best.json, best_rollout.npz, heatmap.png),
the eval folders online/ (training seed 0's mean action), best_fixed/,
best_fixed_success/, orca/, online.png and best_fixed.png (first test seed's trajectories,
Fig. 4), curves.png, results.json.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from jcbf import paper as ex
from jcbf import plot
from jcbf.cli import experiments as excli
from jcbf.cli.common import cli_main
from jcbf.common.errors import InputError
from jcbf.common.files import check_writable
from jcbf.config import to_jsonable
from jcbf.scenarios import get_scenario
from jcbf.sweep import RANK_CRITERIA

SCENARIOS = ("narrow_passage", "ordering_passage", "cross", "cross_dense", "singularity")
LABELS = {"online": "online CBF", "best_fixed": "best fixed CBF (collision-free rank)",
          "best_fixed_success": "best fixed CBF (success rank)", "orca": "ORCA (searched)"}


def build_parser() -> excli.ExperimentParser:
    parser = excli.ExperimentParser(prog="python experiments/feasibility.py",
                                    description=__doc__.split("\n\n")[0],
                                    epilog=excli.scale_epilog(grid=True))
    excli.add_scale_arguments(parser, default_out="results/feasibility", grid=True)
    parser.add_argument("--scenarios", nargs="+", metavar="NAME", default=list(SCENARIOS),
                        help=f"scenarios to run (default: {' '.join(SCENARIOS)})")
    runs = parser.add_mutually_exclusive_group()
    runs.add_argument("--runs-dir", metavar="DIR", default=None,
                      help="use the trained run folders DIR/<scenario> (one training seed "
                           "each) instead of training")
    runs.add_argument("--run", metavar="RUN_DIR", default=None,
                      help="use this one trained run folder for every scenario")
    return parser


def run_scenario(name: str, scale: ex.Scale, search_seeds: list[int], test_seeds: list[int],
                 given: ex.TrainedPolicy | None, out: Path, progress: bool) -> dict:
    """Search, training, curves, tests and outputs of one scenario; returns its results."""
    scenario = get_scenario(name)
    controller = (given.controller if given is not None
                  else ex.train_config(name, scale).controller)
    fixed = ex.fixed_baselines(scenario, name, scale.grid, search_seeds, test_seeds,
                               controller, out / "search", scale.max_steps)
    learned = ex.learned_row(name, scenario, scale, out / "run", search_seeds, test_seeds,
                             given, progress)
    orca_ev = ex.evaluate_orca(scenario, search_seeds, test_seeds, scale.max_steps, ex.log)
    first = learned.mean[0]
    others = [*fixed.tested.values(), *([] if orca_ev is None else [orca_ev])]
    methods = [first, *others]
    for ev in methods:
        ex.write_evaluation(ev, out / ev.method,
                            meta={"scenario": name, **learned.policies[0].describe()})
        plot.plot_rollout(ev.record(test_seeds[0]), out / f"{ev.method}.png",
                          title=f"{name}, {LABELS[ev.method]}, seed {test_seeds[0]}")
    ex.plot_curves(learned, out / "curves.png", f"{name}: online CBF, mean action")
    cf = fixed.tested.get("best_fixed")
    online = learned.summary("mean")
    verdict = ex.claim_verdict(online["episode_success"]["mean"],
                               online["deep_collisions"]["mean"],
                               None if cf is None else cf.summary["episode_success"]["mean"])
    results = {"experiment": "feasibility", "scenario": name, "search_seeds": search_seeds,
               "test_seeds": test_seeds, "grid": list(scale.grid), "verdict": verdict,
               "fixed": fixed.results(), "online": learned.results(),
               "methods": ex.method_results(others),
               "orca": None if orca_ev is None else orca_ev.orca}
    ex.write_json(out / ex.RESULTS_FILE, results, "results file")
    return {"results": results, "learned": learned, "fixed": fixed, "verdict": verdict,
            "orca": orca_ev}


def scenario_text(name: str, item: dict) -> str:
    fixed = item["fixed"]
    baselines = [(LABELS[m], ev) for m, ev in fixed.tested.items()]
    if item["orca"] is not None:
        baselines.append((LABELS["orca"], item["orca"]))
    missing = [LABELS[m] for m in ex.FIXED_METHODS if m not in fixed.tested]
    return (f"### `{name}`: {item['verdict']}\n\n"
            + ex.comparison_table(item["learned"], baselines, missing))


def summary_text(per_scenario: dict[str, dict], search: list[int], test: list[int],
                 scale: ex.Scale) -> str:
    cap = "" if scale.max_steps is None else f" Episodes capped at {scale.max_steps} steps."
    item = next(iter(per_scenario.values()))
    policy = item["learned"].policies[0]
    return (f"## Feasibility (paper Fig. 4): online vs best fixed CBF\n\n"
            f"Best fixed CBF: exhaustive grid search over {scale.grid[0]} x {scale.grid[1]} "
            f"(zeta, eta) in [0.1, 10] x [1, 2] on the search seeds {search[0]}..{search[-1]};"
            f" collision-free rank: {RANK_CRITERIA['collision-free']}; success rank: "
            f"{RANK_CRITERIA['success']}. Online CBF: {len(item['learned'].train_seeds)} "
            f"training seeds of {policy.config.updates} PPO updates of "
            f"{policy.config.ppo.num_envs} x {policy.config.ppo.num_steps} steps; its rows "
            f"are the mean ± std across training seeds of each seed's test mean. Every row "
            f"is tested on seeds {test[0]}..{test[-1]}; time to {ex.QUALITY:g}: training "
            f"minutes (updates only) to the first checkpoint reaching it on the search "
            f"seeds with < 0.1 collisions deeper than 1 mm per episode.{cap}\n\n"
            + "\n".join(scenario_text(n, it) for n, it in per_scenario.items()))


def comparison(per_scenario: dict[str, dict]) -> dict[str, dict[str, dict[str, float]]]:
    """scenario -> method -> test means of episode success and deep collisions, for the
    at-a-glance figure (methods.png)."""
    keys = ("episode_success", "deep_collisions")
    out = {}
    for name, item in per_scenario.items():
        online = item["learned"].summary("mean")
        row = {LABELS["online"]: {k: online[k]["mean"] for k in keys}}
        fixed = item["fixed"].tested.get("best_fixed")
        if fixed is not None:
            row[LABELS["best_fixed"]] = {k: fixed.summary[k]["mean"] for k in keys}
        if item["orca"] is not None:
            row[LABELS["orca"]] = {k: item["orca"].summary[k]["mean"] for k in keys}
        out[name] = row
    return out


def given_runs(args, names: list[str]) -> dict[str, ex.TrainedPolicy]:
    """scenario -> its run of --run / --runs-dir (loaded before any work); {} to train."""
    if args.run is not None:
        shared = ex.load_run(args.run)
        return {name: shared for name in names}
    if args.runs_dir is None:
        return {}
    given = {}
    for name in names:
        if not (Path(args.runs_dir) / name).is_dir():
            raise InputError(f"--runs-dir: '{args.runs_dir}' has no run folder '{name}'")
        given[name] = ex.load_run(Path(args.runs_dir) / name, field="runs_dir")
    return given


@cli_main(flags=excli.FLAGS)
def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    scale = excli.resolve_scale(args)
    names = list(dict.fromkeys(args.scenarios))
    for name in names:
        get_scenario(name)  # unknown names: one-line error before any work
    search_seeds, test_seeds = excli.split_seeds(args, scale)
    out = Path(args.out)
    check_writable(out / ex.CONFIG_FILE, "output folder (--out)")
    given = given_runs(args, names)
    ex.write_json(out / ex.CONFIG_FILE, {
        "experiment": "feasibility (paper Fig. 4)",
        "argv": sys.argv[1:] if argv is None else argv, "scale": to_jsonable(scale),
        "scenarios": names, "search_seeds": search_seeds, "test_seeds": test_seeds,
        "runs": {name: str(given[name].run_dir) if given else str(out / name / "run")
                 for name in names},
        "train_configs": {name: to_jsonable(given[name].config if given else
                                            ex.train_config(name, scale, seed))
                          for name in names for seed in scale.train_seeds[:1]},
        "rankings": {m: RANK_CRITERIA[r] for m, r in ex.FIXED_METHODS.items()},
    }, "config file")

    per_scenario = {name: run_scenario(name, scale, search_seeds, test_seeds, given.get(name),
                                       out / name, progress=not args.no_progress)
                    for name in names}
    ex.write_json(out / ex.RESULTS_FILE, {
        "experiment": "feasibility", "search_seeds": search_seeds, "test_seeds": test_seeds,
        "scenarios": {n: item["results"] for n, item in per_scenario.items()}},
        "results file")
    ex.write_text(out / ex.SUMMARY_FILE,
                  summary_text(per_scenario, search_seeds, test_seeds, scale), "summary")
    plot.plot_method_comparison(comparison(per_scenario), out / "methods.png",
                                title="the test seeds, every method on the same layouts")
    print(json.dumps({"out": str(out), **{
        f"{n}/{key}": value for n, item in per_scenario.items() for key, value in (
            ("online", item["learned"].summary("mean")["episode_success"]["mean"]),
            *((m, ev.summary["episode_success"]["mean"])
              for m, ev in item["fixed"].tested.items()))}}, sort_keys=True))
    return 0


if __name__ == "__main__":
    sys.exit(main())
