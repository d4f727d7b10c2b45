"""Generalisation (paper Fig. 5), tested fairly: online vs best fixed vs random CBFs on
randomly shifted layouts of `generalization` (8 obstacles, 750 steps).

    python experiments/generalization.py [--quick] [--run RUN_DIR] [--train-seeds 0,1,2] \
        [--updates U] [--curve-every U] [--seeds 20] [--search-first-seed 1000] \
        [--test-first-seed 0] [--grid 10 10] [--num-envs E] [--num-steps T] \
        [--max-steps N] [--out results/generalization]

1. Grid-search the fixed CBF (jcbf.sweep, as in the feasibility experiment, both
   rankings) on the search seeds 1000..1019.
2. Train the online CBF with every training seed into OUT/run/seed<k> (or use `--run
   RUN_DIR` as one seed); learning curves on the search seeds.
3. Test the online CBF (mean and sampled actions), both best fixed CBFs and the random
   CBF (parameters redrawn uniformly every 10 steps) on the test seeds 0..19 (the paper's
   20 random initialisations), disjoint from the search seeds.

The random shift of the paper is the scenario's own seeded perturbation (starts, goals and
obstacles each move by up to 0.3 m per axis, env.reset with jax.random.PRNGKey(seed)), so
each seed is one shifted layout. Training draws its layouts from the PPO key stream of the
training seed, not from PRNGKey(test seed).

The paper's Fig. 5b claim compares means *and* spreads over layouts, so besides the
across-training-seed table, summary.md gives each method's mean ± std over test episodes
(the online CBF's pooled over its training seeds) and checks the claim on them.

Writes in OUT: config.json (first), results.json (every method's per-episode values; the
learned row's curves and per-seed tests), bars.png (SPL and PCTSpeed, mean ± std over
test episodes, Fig. 5b), curves.png, summary.md, online.png (first test seed's
trajectories, Fig. 5a), search/ (the sweep), and the eval folders online/ (training seed
0), best_fixed/, best_fixed_success/, random/.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

from jcbf import paper as ex
from jcbf import plot
from jcbf.cli import experiments as excli
from jcbf.cli.common import cli_main
from jcbf.common.files import check_writable
from jcbf.config import to_jsonable
from jcbf.scenarios import get_scenario
from jcbf.sweep import RANK_CRITERIA

SCENARIO = "generalization"
LABELS = {"online": "online CBF", "best_fixed": "best fixed CBF (collision-free rank)",
          "best_fixed_success": "best fixed CBF (success rank)", "random": "random CBF",
          "orca": "ORCA (searched)"}
# Fig. 5b's metrics
BAR_METRICS = ("spl", "pct_speed")


def build_parser() -> excli.ExperimentParser:
    parser = excli.ExperimentParser(prog="python experiments/generalization.py",
                                    description=__doc__.split("\n\n")[0],
                                    epilog=excli.scale_epilog(grid=True))
    excli.add_scale_arguments(parser, default_out="results/generalization", grid=True)
    parser.add_argument("--run", metavar="RUN_DIR", default=None,
                        help="use this trained run folder (jcbf.train) as the one training "
                             "seed instead of training")
    return parser


def pooled(evaluations, metric: str) -> dict[str, float]:
    """Mean and std over every test episode of several evaluations (training seeds)."""
    values = np.concatenate([np.asarray(ev.metrics[metric], np.float64)
                             for ev in evaluations])
    return {"mean": float(values.mean()), "std": float(values.std())}


def fig5b_claim(spread: dict[str, dict[str, dict[str, float]]]) -> dict[str, str]:
    """The paper's Fig. 5b text, checked on means and episode stds: online beats both
    baselines on SPL and PCTSpeed with higher means and lower stds; random has a higher
    SPL than the best fixed CBF but a lower PCTSpeed."""
    fixed, online, random = spread["best_fixed"], spread["online"], spread["random"]
    verdict = {}
    for m in BAR_METRICS:
        higher = all(online[m]["mean"] > spread[b][m]["mean"] for b in ("best_fixed", "random"))
        lower = all(online[m]["std"] < spread[b][m]["std"] for b in ("best_fixed", "random"))
        verdict[f"online beats both on {m}"] = (
            "holds" if higher and lower else "partly" if higher or lower
            else "does not hold here")
    rs = random["spl"]["mean"] > fixed["spl"]["mean"]
    rp = random["pct_speed"]["mean"] < fixed["pct_speed"]["mean"]
    verdict["random: higher SPL, lower PCTSpeed than fixed"] = (
        "holds" if rs and rp else "partly" if rs or rp else "does not hold here")
    return verdict


@cli_main(flags=excli.FLAGS)
def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    scale = excli.resolve_scale(args)
    scenario = get_scenario(SCENARIO)
    search_seeds, test_seeds = excli.split_seeds(args, scale)
    out = Path(args.out)
    check_writable(out / ex.CONFIG_FILE, "output folder (--out)")
    given = ex.load_run(args.run) if args.run else None
    ex.write_json(out / ex.CONFIG_FILE, {
        "experiment": "generalization (paper Fig. 5)",
        "argv": sys.argv[1:] if argv is None else argv, "scale": to_jsonable(scale),
        "scenario": SCENARIO, "search_seeds": search_seeds, "test_seeds": test_seeds,
        "run": str(args.run) if args.run else str(out / "run"),
        "train_config": to_jsonable(given.config if given else
                                    ex.train_config(SCENARIO, scale, scale.train_seeds[0])),
        "rankings": {m: RANK_CRITERIA[r] for m, r in ex.FIXED_METHODS.items()},
    }, "config file")

    controller = given.controller if given else ex.train_config(SCENARIO, scale).controller
    fixed = ex.fixed_baselines(scenario, SCENARIO, scale.grid, search_seeds, test_seeds,
                               controller, out / "search", scale.max_steps)
    learned = ex.learned_row(SCENARIO, scenario, scale, out / "run", search_seeds,
                             test_seeds, given, progress=not args.no_progress)
    random = ex.evaluate_random(scenario, test_seeds, controller, scale.max_steps)
    orca_ev = ex.evaluate_orca(scenario, search_seeds, test_seeds, scale.max_steps, ex.log)
    baselines = [*fixed.tested.values(), random, *([] if orca_ev is None else [orca_ev])]
    for ev in [learned.mean[0], *baselines]:
        ex.write_evaluation(ev, out / ev.method, meta={"scenario": SCENARIO,
                                                       **learned.policies[0].describe()})
    plot.plot_rollout(learned.mean[0].record(test_seeds[0]), out / "online.png",
                      title=f"{SCENARIO}, online CBF, seed {test_seeds[0]}")
    ex.plot_curves(learned, out / "curves.png", f"{SCENARIO}: online CBF, mean action")
    # Fig. 5b: mean ± std over the test layouts (the online CBF's pooled over its seeds).
    spread = {"online": {m: pooled(learned.mean, m) for m in BAR_METRICS}}
    spread.update({ev.method: {m: ev.summary[m] for m in BAR_METRICS} for ev in baselines})
    plot.plot_metric_bars(
        spread, out / "bars.png", BAR_METRICS, method_labels=LABELS,
        title=f"{SCENARIO}: {len(test_seeds)} shifted layouts (seeds "
              f"{test_seeds[0]}..{test_seeds[-1]}; online: {len(learned.train_seeds)} "
              "training seeds pooled)")
    claim = fig5b_claim(spread) if "best_fixed" in spread else {}

    results = {"experiment": "generalization", "scenario": SCENARIO,
               "search_seeds": search_seeds, "test_seeds": test_seeds,
               "grid": list(scale.grid), "fixed": fixed.results(),
               "online": learned.results(), "episode_spread": spread, "fig5b_claim": claim,
               "methods": ex.method_results(baselines)}
    ex.write_json(out / ex.RESULTS_FILE, results, "results file")
    cap = "" if scale.max_steps is None else f", episodes capped at {scale.max_steps} steps"
    policy = learned.policies[0]
    spread_rows = [[LABELS[m], *(ex.format_mean_std(v[k]) for k in BAR_METRICS)]
                   for m, v in spread.items()]
    text = (f"## Generalisation (paper Fig. 5): `{SCENARIO}`\n\n"
            f"Online CBF: {len(learned.train_seeds)} training seeds of "
            f"{policy.config.updates} PPO updates of {policy.config.ppo.num_envs} x "
            f"{policy.config.ppo.num_steps} steps. Best fixed CBFs: grid search over "
            f"{scale.grid[0]} x {scale.grid[1]} (zeta, eta) on seeds "
            f"{search_seeds[0]}..{search_seeds[-1]}; random CBF: parameters redrawn "
            f"uniformly every 10 steps. Tested on the shifted layouts of seeds "
            f"{test_seeds[0]}..{test_seeds[-1]} (disjoint from the search seeds){cap}.\n\n"
            + ex.comparison_table(learned, [(LABELS[ev.method], ev) for ev in baselines],
                                  [LABELS[m] for m in ex.FIXED_METHODS
                                   if m not in fixed.tested])
            + "\nFig. 5b, mean ± std over the test layouts (bars: `bars.png`):\n\n"
            + ex.markdown_table(["method", "SPL", "PCTSpeed"], spread_rows)
            + "".join(f"\n- {k}: **{v}**" for k, v in claim.items()) + "\n")
    ex.write_text(out / ex.SUMMARY_FILE, text, "summary")
    print(json.dumps({"out": str(out), **{f"{m}/{k}": v[k]["mean"] for m, v in spread.items()
                                          for k in BAR_METRICS}}, sort_keys=True))
    return 0


if __name__ == "__main__":
    sys.exit(main())
