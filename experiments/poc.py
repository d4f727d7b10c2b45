"""Proof of concept (paper Fig. 2): online CBFs on `poc` vs fixed CBFs at the extremes of
one agent's online parameter trace.

    python experiments/poc.py [--quick] [--run RUN_DIR] [--agent 2] [--train-seeds 0,1,2] \
        [--updates U] [--curve-every U] [--seeds 20] [--search-first-seed 1000] \
        [--test-first-seed 0] [--num-envs E] [--num-steps T] [--max-steps N] \
        [--out results/poc]

1. Train the online CBF policy on `poc` with every training seed into OUT/run/seed<k>
   (jcbf.train's defaults at the given scale; complete runs of the same config are
   reused, interrupted ones finished), or use `--run RUN_DIR` as one seed; learning
   curves on the search seeds 1000..
2. Play each on the test seeds 0..S-1, mean and sampled actions (Fig. 2a: the first
   test seed's trajectories of training seed 0; Fig. 2b-c: agent --agent's parameter
   trace, 0-based: the paper's A3 is agent 2).
3. Take the minimum and the maximum over that trace (the steps before the agent reached
   its goal) of each of zeta_a, zeta_o, eta_a, eta_o, and play the fixed CBFs at the
   minimum values and at the maximum values on the same test seeds (Fig. 2d-e).

Writes in OUT: config.json (first), results.json (per-episode values of every metric for
fixed_min and fixed_max; the learned row's curves and per-seed tests), summary.md,
online.png (trajectories + every agent's traces), trace.png (the chosen agent's trace
with its min/max dashed), fixed_min.png, fixed_max.png, curves.png, and an eval folder
per method (online/ of training seed 0, fixed_min/, fixed_max/).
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

SCENARIO = "poc"
DEFAULT_AGENT = 2  # the paper's A3
LABELS = {"online": "online CBF", "fixed_min": "fixed CBF at the trace's minimum",
          "fixed_max": "fixed CBF at the trace's maximum"}


def build_parser() -> excli.ExperimentParser:
    parser = excli.ExperimentParser(prog="python experiments/poc.py",
                                 description=__doc__.split("\n\n")[0],
                                 epilog=excli.scale_epilog(grid=False))
    excli.add_scale_arguments(parser, default_out="results/poc")
    parser.add_argument("--run", metavar="RUN_DIR", default=None,
                        help="use this trained run folder (jcbf.train) instead of training")
    parser.add_argument("--agent", type=int, default=DEFAULT_AGENT,
                        help="0-based agent whose seed-0 trace gives the fixed CBFs "
                             f"(default {DEFAULT_AGENT}, the paper's A3)")
    return parser


@cli_main(flags=excli.FLAGS)
def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    scale = excli.resolve_scale(args)
    scenario = get_scenario(SCENARIO)
    if not 0 <= args.agent < scenario.num_agents:
        raise InputError(f"--agent must be an agent index in [0, "
                            f"{scenario.num_agents - 1}], got {args.agent}")
    search_seeds, seeds = excli.split_seeds(args, scale)
    config = ex.train_config(SCENARIO, scale, scale.train_seeds[0])
    out = Path(args.out)
    check_writable(out / ex.CONFIG_FILE, "output folder (--out)")
    policy = ex.load_run(args.run) if args.run else None
    ex.write_json(out / ex.CONFIG_FILE, {
        "experiment": "poc (paper Fig. 2)", "argv": sys.argv[1:] if argv is None else argv,
        "scale": {k: v for k, v in to_jsonable(scale).items() if k != "grid"},
        "scenario": SCENARIO, "seeds": seeds, "search_seeds": search_seeds,
        "agent": args.agent,
        "run": str(args.run) if args.run else str(out / "run"),
        "train_config": to_jsonable(policy.config if policy else config),
    }, "config file")

    learned = ex.learned_row(SCENARIO, scenario, scale, out / "run", search_seeds, seeds,
                             policy, progress=not args.no_progress)
    policy = learned.policies[0]
    online = learned.mean[0]
    record = online.record(seeds[0])
    low, high = ex.trace_extremes(record, args.agent)
    ex.log(f"agent {args.agent}, seed {seeds[0]}: trace min {ex.format_cbf_params(low)}, "
           f"max {ex.format_cbf_params(high)}; fixed CBFs...")
    fixed = ex.evaluate_fixed(scenario, {"fixed_min": low, "fixed_max": high}, seeds,
                              policy.controller, scale.max_steps)
    methods = [online, fixed["fixed_min"], fixed["fixed_max"]]

    for ev in methods:
        ex.write_evaluation(ev, out / ev.method, meta={"scenario": SCENARIO,
                                                       **policy.describe()})
    plot.plot_rollout(record, out / "online.png",
                      title=f"poc, online CBF, seed {seeds[0]}")
    plot.plot_agent_trace(
        record, args.agent, out / "trace.png", low, high,
        title=f"poc, online CBF, seed {seeds[0]}: agent {args.agent} (dashed: min / max)")
    for ev in methods[1:]:
        plot.plot_rollout(ev.record(seeds[0]), out / f"{ev.method}.png",
                          title=f"poc, {LABELS[ev.method]}, seed {seeds[0]}")
    ex.plot_curves(learned, out / "curves.png", "poc: online CBF, mean action")

    results = {"experiment": "poc", "scenario": SCENARIO, "seeds": seeds,
               "search_seeds": search_seeds, "agent": args.agent, "trace_seed": seeds[0],
               "trace_min": low, "trace_max": high, "policy": policy.describe(),
               "online": learned.results(), "methods": ex.method_results(methods)}
    ex.write_json(out / ex.RESULTS_FILE, results, "results file")
    cap = '' if scale.max_steps is None else f', episodes capped at {scale.max_steps} steps'
    text = (f"## Proof of concept (paper Fig. 2): `poc`\n\n"
            f"Online CBF: {len(learned.train_seeds)} training seeds of "
            f"{policy.config.updates} PPO updates of {policy.config.ppo.num_envs} x "
            f"{policy.config.ppo.num_steps} steps. Tested on seeds {seeds[0]}..{seeds[-1]}"
            f"{cap}. The fixed CBFs take, per parameter, the minimum and the maximum of agent "
            f"{args.agent}'s online trace (training seed {learned.train_seeds[0]}, test "
            f"seed {seeds[0]}; Fig. 2b-c; the paper's A{args.agent + 1}).\n\n"
            + ex.comparison_table(learned, [(LABELS[ev.method], ev) for ev in methods[1:]]))
    ex.write_text(out / ex.SUMMARY_FILE, text, "summary")
    print(json.dumps({"out": str(out), "trace_min": ex.jsonable(low),
                      "trace_max": ex.jsonable(high),
                      **{ev.method: ev.summary["episode_success"]["mean"] for ev in methods}},
                     sort_keys=True))
    return 0


if __name__ == "__main__":
    sys.exit(main())
