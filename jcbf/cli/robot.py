"""``python -m jcbf.robot serve``: one robot's controller behind a process boundary.

::

    python -m jcbf.robot serve --controller controller/
    python -m jcbf.robot serve --checkpoint RUN_DIR [--step N] [--max-neighbours K] \
        [--max-obstacles M]

reads one JSON observation per line on stdin (the schema of
:meth:`jcbf.robot.Observation.from_dict`) and writes one JSON command per line on stdout,
flushed (:meth:`jcbf.robot.Command.to_dict`'s keys). ``--controller`` runs an exported
artifact through :mod:`jcbf.export.loader`; ``--checkpoint`` runs
:class:`jcbf.robot.RobotController` in-process. A bad line (not JSON, a bad field) gets
``{"error": "...", "field": "..."}`` and the server goes on (a line over
:data:`jcbf.export.loader.MAX_LINE_BYTES` is skipped unread; an unexpected error is an
``internal error`` line, never a traceback); end of input, or the client closing stdout,
ends it with exit status 0 and one line on stderr: lines served and the sustained rate.
A controller that cannot be loaded is the usual one-line error, exit status 2.
"""

from __future__ import annotations

import argparse
import sys

from jcbf.cli.common import Parser, add_checkpoint_slot_arguments, cli_main, parse_step
from jcbf.common.errors import InputError
from jcbf.export import loader
from jcbf.robot import RobotController

FLAGS = {"run_dir": "--checkpoint"}


def build_parser() -> argparse.ArgumentParser:
    parser = Parser(prog="python -m jcbf.robot",
                    description="One robot's controller as a process: JSON lines in, out.")
    commands = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    serve = commands.add_parser("serve", help="serve JSON observations on stdin/stdout")
    source = serve.add_mutually_exclusive_group(required=True)
    source.add_argument("--controller", metavar="DIR",
                        help="an exported artifact folder (python -m jcbf.export)")
    source.add_argument("--checkpoint", metavar="RUN_DIR",
                        help="a jcbf.train run folder, run in-process")
    add_checkpoint_slot_arguments(serve)
    return parser


def _act(args: argparse.Namespace):
    """The command function of the chosen controller: plain dict in, plain dict out."""
    if args.controller is not None:
        given = [flag for flag, value in (("--step", args.step),
                                          ("--max-neighbours", args.max_neighbours),
                                          ("--max-obstacles", args.max_obstacles))
                 if value is not None]
        if given:
            raise InputError(f"{', '.join(given)} cannot be used with --controller (the "
                             "artifact's slots and weights are fixed when exporting)")
        try:
            return loader.load(args.controller).act
        except loader.InputError as err:
            raise InputError.for_field(err.field, err.detail, err.sep) from None
    controller = RobotController.from_run(args.checkpoint, parse_step(args.step),
                                          max_neighbours=args.max_neighbours,
                                          max_obstacles=args.max_obstacles)
    return lambda observation: controller.act(observation).to_dict()


@cli_main(flags=FLAGS)
def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    act = _act(args)
    # Both kinds of bad observation (the loader's checks, jcbf.robot.Observation's) become
    # error lines; anything else is reported as an internal error line and serving goes
    # on (a robot's server must not die on one message). The sustained rate goes to stderr.
    loader.serve(act, loader.bounded_lines(sys.stdin.buffer), sys.stdout,
                 errors=(loader.InputError, InputError), report=sys.stderr)
    return 0
