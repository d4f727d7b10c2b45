"""Basin maps (issue 25): from which start points does a lone agent reach its goal, on
every named scenario, under fixed (1, 1) and the corners of the fixed-CBF grid?

    python experiments/basins.py [--scenarios all|NAME,...] [--points 21]
        [--half-width 1.0] [--out results/basins] [--quick]

Writes in OUT: results.json (per scenario and fixed CBF, the share of the approach
region ending in each failure cause; the trap share), table.md and one figure per
scenario, <scenario>_basins.png (one panel per fixed CBF; every agent's grid, coloured by
how its episode ended).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
from matplotlib.patches import Circle

from jcbf import paper as ex
from jcbf.cli.common import Parser, cli_main
from jcbf.common.errors import InputError
from jcbf.common.files import write_json, write_text
from jcbf.common.validate import check_int, check_number
from jcbf.paper.basins import BASIN_CBFS, BasinMap, basin_map
from jcbf.paper.runs import log
from jcbf.plot.style import new_figure, save_png
from jcbf.rollout.causes import CAUSES
from jcbf.scenarios import NAMED_SCENARIOS, get_scenario, scenario_list

COLOURS = {"reached": "#2ca02c", "trapped": "#d62728", "moving_at_cap": "#ff7f0e",
           "collided": "#000000", "infeasible_stall": "#9467bd", "blocked": "#8c564b",
           "deadlocked": "#e377c2"}


def plot_basins(result: BasinMap, path: Path) -> Path:
    cbfs = result.cbfs
    fig = new_figure((2.9 * len(cbfs), 3.0))
    axes = np.atleast_1d(fig.subplots(1, len(cbfs), sharex=True, sharey=True))
    for c, (ax, name) in enumerate(zip(axes, cbfs, strict=True)):
        for centre, radius in zip(result.obstacles, result.obstacle_radii, strict=True):
            ax.add_patch(Circle(centre, radius, color="0.6", zorder=1))
        for starts, causes in zip(result.starts, result.causes, strict=True):
            colours = [COLOURS[CAUSES[k]] for k in causes[c]]
            ax.scatter(starts[:, 0], starts[:, 1], c=colours, s=4, zorder=2, linewidths=0)
        ax.scatter(result.goals[:, 0], result.goals[:, 1], marker="*", s=40, c="k", zorder=3)
        share = result.shares()[name]
        ax.set_title(f"{name}: reached {share.get('reached', 0.0):.2f}, trapped "
                     f"{share.get('trapped', 0.0):.2f}", fontsize=7)
        ax.set_aspect("equal")
    handles = [ax.scatter([], [], c=col, s=10, label=name) for name, col in COLOURS.items()]
    axes[-1].legend(handles=handles, fontsize=6, loc="upper right")
    fig.suptitle(f"{result.scenario}: a lone agent's start point, coloured by how it ended "
                 "(stars: goals)", fontsize=8)
    return save_png(fig, path)


@cli_main
def main(argv: list[str] | None = None) -> int:
    parser = Parser(prog="python experiments/basins.py", description=__doc__.split("\n\n")[0])
    parser.add_argument("--scenarios", default="all")
    parser.add_argument("--points", type=int, default=21, help="grid points per axis")
    parser.add_argument("--half-width", type=float, default=1.0,
                        help="approach region: start +- this (m) per axis")
    parser.add_argument("--out", default="results/basins")
    parser.add_argument("--quick", action="store_true", help="smoke test: a 3 x 3 grid")
    args = parser.parse_args(argv)
    check_int("points", args.points, 2)
    check_number("half_width", args.half_width, 0.0, inclusive=False)
    names = (list(NAMED_SCENARIOS) if args.scenarios == "all"
             else scenario_list(args.scenarios))
    if not names:
        raise InputError.for_field("scenarios", "name at least one scenario")
    points = 3 if args.quick else args.points
    out = Path(args.out)
    results, rows = {}, []
    for name in names:
        scenario = get_scenario(name)
        if args.quick:
            scenario = dataclasses.replace(scenario, max_steps=20)
        log(f"{name}: {scenario.num_agents} agents x {points}^2 starts x "
            f"{len(BASIN_CBFS)} fixed CBFs...")
        result = basin_map(scenario, points=points, half_width=args.half_width)
        shares = result.shares()
        results[name] = {"shares": shares, "trap_share": result.trap_share(),
                         "points": points, "half_width": args.half_width}
        plot_basins(result, out / f"{name}_basins.png")
        rows.append([name] + [f"{shares[c].get('reached', 0.0):.2f} / "
                              f"{shares[c].get('trapped', 0.0):.2f}" for c in BASIN_CBFS])
    write_json(out / "results.json", {"cbfs": BASIN_CBFS, "scenarios": results})
    table = ex.markdown_table(["scenario"] + [f"{c}: reached / trapped" for c in BASIN_CBFS],
                              rows)
    write_text(out / "table.md", table + "\n\nShares of a lone agent's approach start points "
               f"(grid {points} x {points}, start +- {args.half_width} m) whose episode "
               "reached the goal / ended trapped, per fixed CBF (zeta, eta).\n")
    print(f"wrote {out / 'results.json'}, {out / 'table.md'} and the figures")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
