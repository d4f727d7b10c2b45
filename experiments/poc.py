"""Proof of concept (paper Fig. 2): online CBFs on `poc` vs fixed CBFs at the extremes of
one agent's online parameter trace.

    python experiments/poc.py [--quick] [--run RUN_DIR] [--agent 2] [--seeds 20] \
        [--updates U] [--num-envs E] [--num-steps T] [--seed S] [--max-steps N] \
        [--out results/poc]

1. Train the online CBF policy on `poc` into OUT/run (jcbf.train's defaults at the given
   scale; a complete run of the same config there is reused, an interrupted one
   finished), or use `--run RUN_DIR` as it is.
2. Play it on seeds 0..S-1 (Fig. 2a: the seed-0 trajectories; Fig. 2b-c: agent --agent's
   parameter trace, 0-based: the paper's A3 is agent 2).
3. Take the minimum and the maximum over that trace (the steps before the agent reached
   its goal) of each of zeta_a, zeta_o, eta_a, eta_o, and play the fixed CBFs at the
   minimum values and at the maximum values on the same seeds (Fig. 2d-e).

Writes in OUT: config.json (first), results.json (mean/std and per-episode values of every
metric for online, fixed_min, fixed_max), summary.md, online.png (trajectories + every
agent's traces, seed 0), trace.png (the chosen agent's trace with its min/max dashed),
fixed_min.png, fixed_max.png, and an eval folder per method (online/, fixed_min/,
fixed_max/: eval.json and one rollout file per seed).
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
    seeds = excli.seed_range(0, scale.seeds)
    config = ex.train_config(SCENARIO, scale, args.seed)
    out = Path(args.out)
    check_writable(out / ex.CONFIG_FILE, "output folder (--out)")
    policy = ex.load_run(args.run) if args.run else None
    ex.write_json(out / ex.CONFIG_FILE, {
        "experiment": "poc (paper Fig. 2)", "argv": sys.argv[1:] if argv is None else argv,
        "scale": {k: v for k, v in to_jsonable(scale).items() if k != "grid"},
        "scenario": SCENARIO, "seeds": seeds,
        "agent": args.agent,
        "run": str(args.run) if args.run else str(out / "run"),
        "train_config": to_jsonable(policy.config if policy else config),
    }, "config file")

    if policy is None:
        policy = ex.train_or_load(config, scenario, out / "run", progress=not args.no_progress)
    ex.log(f"online CBF on {len(seeds)} seeds...")
    online = ex.evaluate_online(policy, scenario, seeds, scale.max_steps)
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

    results = {"experiment": "poc", "scenario": SCENARIO, "seeds": seeds,
               "agent": args.agent, "trace_seed": seeds[0], "trace_min": low,
               "trace_max": high, "policy": policy.describe(),
               "methods": ex.method_results(methods)}
    ex.write_json(out / ex.RESULTS_FILE, results, "results file")
    text = (f"## Proof of concept (paper Fig. 2): `poc`\n\n"
            f"{ex.describe_policy(policy)} Mean ± std over seeds {seeds[0]}..{seeds[-1]}"
            f"{'' if scale.max_steps is None else f', episodes capped at {scale.max_steps} steps'}"
            f". The fixed CBFs take, per parameter, the minimum and the maximum of agent "
            f"{args.agent}'s online trace in seed {seeds[0]} (Fig. 2b-c; the paper's "
            f"A{args.agent + 1}).\n\n" + ex.methods_table(methods, labels=LABELS))
    ex.write_text(out / ex.SUMMARY_FILE, text, "summary")
    print(json.dumps({"out": str(out), "trace_min": ex.jsonable(low),
                      "trace_max": ex.jsonable(high),
                      **{ev.method: ev.summary["episode_success"]["mean"] for ev in methods}},
                     sort_keys=True))
    return 0


if __name__ == "__main__":
    sys.exit(main())
