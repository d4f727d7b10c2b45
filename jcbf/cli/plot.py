"""``python -m jcbf.plot``: draw a rollout file (a PNG, an animation or an HTML viewer) or a
scenario layout (a PNG).

Usage::

    python -m jcbf.plot ROLLOUT.npz --out fig.png [--title T]
    python -m jcbf.plot ROLLOUT.npz --animate anim.gif|anim.mp4 [--stride K] [--title T]
    python -m jcbf.plot ROLLOUT.npz --html viewer.html [--compare B.npz]
        [--labels NAME [NAME]] [--title T]
    python -m jcbf.plot --scenario NAME --out fig.png
    python -m jcbf.plot --scenario-file layout.json --out fig.png

Exactly one of --out, --animate, --html. A rollout PNG is drawn by
:func:`jcbf.plot.plot_rollout`, an animation by :func:`jcbf.plot.animate_rollout` (.mp4
needs ffmpeg), a viewer by :func:`jcbf.plot.write_viewer`, a layout by
:func:`jcbf.plot.plot_scenario`; the path of the written file is printed.
"""

from __future__ import annotations

from pathlib import Path

from jcbf.cli.common import Parser, cli_main
from jcbf.common.errors import InputError
from jcbf.common.files import check_writable
from jcbf.plot import animate_rollout, plot_rollout, plot_scenario, write_viewer
from jcbf.plot.playback import check_stride
from jcbf.rollout.records import load_rollout
from jcbf.scenarios import get_scenario

# flag -> (accepted suffixes, what the file is)
OUTPUTS = {
    "--out": ((".png",), "figure"),
    "--animate": ((".gif", ".mp4"), "animation"),
    "--html": ((".html",), "viewer"),
}
ONE_OUTPUT = "give exactly one output: --out FIG.png, --animate ANIM.gif|.mp4 or --html VIEWER.html"


def build_parser() -> Parser:
    parser = Parser(
        prog="python -m jcbf.plot",
        description="Draw a rollout file (trajectories + CBF parameters as a PNG, an "
                    "animation or an HTML viewer) or a scenario layout.",
    )
    parser.add_argument("rollout", nargs="?", help="rollout .npz file (DESIGN 4)")
    parser.add_argument("--out", default=None, help="output .png path (figure)")
    parser.add_argument("--animate", default=None, metavar="PATH",
                        help="output .gif (or .mp4, needs ffmpeg) path: the rollout animated")
    parser.add_argument("--html", default=None, metavar="PATH",
                        help="output .html path: a self-contained viewer of the rollout")
    parser.add_argument("--stride", type=int, default=None,
                        help="--animate: frame k shows step k * K, and the last frame the "
                             "last step (K >= 1; default: about 60 frames)")
    parser.add_argument("--compare", default=None, metavar="ROLLOUT2",
                        help="--html: a second rollout of the same layout, shown beside "
                             "the first on the same clock")
    parser.add_argument("--labels", nargs="+", default=None, metavar="NAME",
                        help="--html: one name per rollout (default: the file names)")
    parser.add_argument("--title", default=None, help="title (rollout mode)")
    # Not common.add_scenario_arguments: a rollout file is the other, equally valid, mode,
    # and its exclusive group would answer both flags with argparse's message rather than
    # the "not both" below.
    parser.add_argument("--scenario", default=None, help="draw this named scenario's layout")
    parser.add_argument("--scenario-file", default=None, help="draw the layout in this JSON file")
    return parser


def _labels(paths: list[str]) -> list[str]:
    """Default panel names: the files' stems, or their paths where the stems coincide."""
    stems = [Path(p).stem for p in paths]
    return stems if len(set(stems)) == len(stems) else [str(p) for p in paths]


@cli_main
def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)

    given = {flag: getattr(args, flag[2:]) for flag in OUTPUTS}
    given = {flag: path for flag, path in given.items() if path is not None}
    if len(given) != 1:
        raise InputError(ONE_OUTPUT)
    (flag, out), = given.items()
    suffixes, what = OUTPUTS[flag]
    if Path(out).suffix.lower() not in suffixes:
        raise InputError(f"{flag} '{out}' must end in {' or '.join(suffixes)}")
    if args.stride is not None and flag != "--animate":
        raise InputError("--stride applies to --animate only")
    for name, value in (("--compare", args.compare), ("--labels", args.labels)):
        if value is not None and flag != "--html":
            raise InputError(f"{name} applies to --html only")
    stride = None if args.stride is None else check_stride(args.stride)

    scenario_mode = args.scenario is not None or args.scenario_file is not None
    if args.rollout is not None and scenario_mode:
        raise InputError("give either ROLLOUT or --scenario/--scenario-file, not both")
    if args.scenario is not None and args.scenario_file is not None:
        raise InputError("give either --scenario or --scenario-file, not both")
    if scenario_mode:
        if flag != "--out":
            raise InputError(f"{flag} draws a rollout: a scenario layout is drawn with --out")
        if args.title is not None:
            raise InputError("--title applies to rollout mode only")
        print(plot_scenario(get_scenario(args.scenario, args.scenario_file), out))
        return 0
    if args.rollout is None:
        raise InputError("give a ROLLOUT file or --scenario NAME or --scenario-file FILE")

    record = load_rollout(args.rollout)
    # Fail before the drawing, which takes seconds for an animation.
    check_writable(out, f"{what} ({flag})")
    if flag == "--out":
        path = plot_rollout(record, out, title=args.title)
    elif flag == "--animate":
        path = animate_rollout(record, out, stride=stride, title=args.title)
    else:
        compare = None if args.compare is None else load_rollout(args.compare)
        labels = args.labels
        if labels is None:
            labels = _labels([args.rollout] + ([] if args.compare is None else [args.compare]))
        path = write_viewer(record, out, compare=compare, labels=labels, title=args.title)
    print(path)
    return 0
