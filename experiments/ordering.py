"""Does the best fixed CBF fail a passage whose only difficulty is ordering (issue 25)?

    python experiments/ordering.py [--scenarios ordering_passage,narrow_passage]
        [--seeds 20] [--grid 10 10] [--out results/ordering] [--quick]

For each scenario: the fixed CBF grid-searched on the search seeds 1000.. (both rankings
of jcbf.sweep, as the feasibility experiment), its best combinations and a searched ORCA
(skipped without pyrvo) played on the test seeds 0.., with every metric and the failure
causes, and the scenario's basin-map trap share under (1, 1) (:mod:`jcbf.paper.basins`).
Writes OUT/results.json and OUT/table.md.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from jcbf import paper as ex
from jcbf.cli.common import Parser, cli_main
from jcbf.common.files import write_json, write_text
from jcbf.config import ControllerConfig
from jcbf.paper.basins import basin_map
from jcbf.paper.seeds import split_seeds
from jcbf.rollout.causes import CAUSES
from jcbf.scenarios import get_scenario, scenario_list

COLUMNS = ("episode_success", "success", "deep_collisions", "spl")


def causes_text(metrics) -> str:
    return ", ".join(f"{c} {np.mean(metrics[f'cause_{c}']):.2f}" for c in CAUSES
                     if np.mean(metrics[f"cause_{c}"]) > 0)


@cli_main
def main(argv: list[str] | None = None) -> int:
    parser = Parser(prog="python experiments/ordering.py", description=__doc__.split("\n\n")[0])
    parser.add_argument("--scenarios", default="ordering_passage,narrow_passage")
    parser.add_argument("--seeds", type=int, default=20)
    parser.add_argument("--grid", type=int, nargs=2, default=(10, 10))
    parser.add_argument("--out", default="results/ordering")
    parser.add_argument("--quick", action="store_true", help="smoke test: tiny everything")
    args = parser.parse_args(argv)
    names = scenario_list(args.scenarios)
    search, test = split_seeds(2 if args.quick else args.seeds)
    grid = (2, 2) if args.quick else tuple(args.grid)
    max_steps = 20 if args.quick else None
    out = Path(args.out)
    controller = ControllerConfig()
    rows, results = [], {}
    for name in names:
        scenario = get_scenario(name)
        if args.quick:
            scenario = dataclasses.replace(scenario, max_steps=20)
        trap = basin_map(scenario, points=3 if args.quick else 15).trap_share()
        fixed = ex.fixed_baselines(scenario, name, grid, search, test, controller,
                                   out / name / "search", max_steps)
        methods = dict(fixed.tested)
        orca_ev = ex.evaluate_orca(scenario, search, test, max_steps, ex.log)
        if orca_ev is not None:
            methods["orca"] = orca_ev
        results[name] = {"trap_share_(1, 1)": trap, "fixed": fixed.results(),
                         "methods": ex.method_results(list(methods.values()))}
        for method, ev in methods.items():
            params = (ex.format_cbf_params(ev.cbf_params) if ev.orca is None else
                      f"horizon {ev.orca['time_horizon']:g} s, noise {ev.orca['noise']:g}")
            rows.append([name, f"{trap:.2f}", method, params]
                        + [ex.format_mean_std(ev.summary[c]) for c in COLUMNS]
                        + [causes_text(ev.metrics)])
        for method in ex.FIXED_METHODS:
            if method not in fixed.tested:
                rows.append([name, f"{trap:.2f}", method, "none qualifies"]
                            + ["-"] * (len(COLUMNS) + 1))
    header = ["scenario", "trap share (1, 1)", "method", "parameters", *COLUMNS,
              "agents per cause (mean)"]
    write_json(out / "results.json", {"search_seeds": search, "test_seeds": test,
                                      "grid": list(grid), "scenarios": results})
    write_text(out / "table.md", ex.markdown_table(header, rows) + "\n")
    print(f"wrote {out / 'results.json'} and {out / 'table.md'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
