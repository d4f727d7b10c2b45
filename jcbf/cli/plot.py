"""``python -m jcbf.plot``: draw a rollout file or a scenario layout to a PNG.

Usage::

    python -m jcbf.plot ROLLOUT.npz --out fig.png [--title T]
    python -m jcbf.plot --scenario NAME --out fig.png
    python -m jcbf.plot --scenario-file layout.json --out fig.png

A rollout is drawn by :func:`jcbf.plot.plot_rollout`, a layout by
:func:`jcbf.plot.plot_scenario`; the path of the written PNG is printed.
"""

from __future__ import annotations

from pathlib import Path

from jcbf.cli.common import Parser, cli_main
from jcbf.common.errors import InputError
from jcbf.plot import plot_rollout, plot_scenario
from jcbf.rollout.records import load_rollout
from jcbf.scenarios import get_scenario


def build_parser() -> Parser:
    parser = Parser(
        prog="python -m jcbf.plot",
        description="Draw a rollout file (trajectories + CBF parameters) or a scenario layout.",
    )
    parser.add_argument("rollout", nargs="?", help="rollout .npz file (DESIGN 4)")
    parser.add_argument("--out", required=True, help="output .png path")
    parser.add_argument("--title", default=None, help="figure title (rollout mode)")
    # Not common.add_scenario_arguments: a rollout file is the other, equally valid, mode,
    # and its exclusive group would answer both flags with argparse's message rather than
    # the "not both" below.
    parser.add_argument("--scenario", default=None, help="draw this named scenario's layout")
    parser.add_argument("--scenario-file", default=None, help="draw the layout in this JSON file")
    return parser


@cli_main
def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)

    if Path(args.out).suffix.lower() != ".png":
        raise InputError(f"--out '{args.out}' must end in .png")
    scenario_mode = args.scenario is not None or args.scenario_file is not None
    if args.rollout is not None and scenario_mode:
        raise InputError("give either ROLLOUT or --scenario/--scenario-file, not both")
    if args.scenario is not None and args.scenario_file is not None:
        raise InputError("give either --scenario or --scenario-file, not both")
    if scenario_mode:
        if args.title is not None:
            raise InputError("--title applies to rollout mode only")
        out = plot_scenario(get_scenario(args.scenario, args.scenario_file), args.out)
    elif args.rollout is not None:
        out = plot_rollout(load_rollout(args.rollout), args.out, title=args.title)
    else:
        raise InputError("give a ROLLOUT file or --scenario NAME or --scenario-file FILE")
    print(out)
    return 0
