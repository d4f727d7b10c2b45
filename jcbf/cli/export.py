"""``python -m jcbf.export``: write a controller artifact folder (:mod:`jcbf.export`).

::

    python -m jcbf.export (--checkpoint RUN_DIR [--step N] | --fixed ZETA_A ZETA_O ETA_A ETA_O) \
        --out controller/ [--max-neighbours K] [--max-obstacles M] [--platforms cpu,cuda]

writes ``controller.jax``, ``schema.json`` and ``loader.py`` into ``--out`` and prints one
JSON line (the folder, the platforms lowered for and why any failed, K, M, the source).
Slots default as :meth:`jcbf.robot.RobotController.from_run` / ``fixed`` choose them.
"""

from __future__ import annotations

import argparse
import json

from jcbf.cli.common import Parser, add_checkpoint_slot_arguments, cli_main, parse_step
from jcbf.common.errors import InputError
from jcbf.config import CBF_PARAM_NAMES
from jcbf.export.artifact import DEFAULT_PLATFORMS, KNOWN_PLATFORMS, export_controller
from jcbf.robot import RobotController

# A fixed parameter's error names its place in --fixed.
FLAGS = {"run_dir": "--checkpoint", "cbf_params": "--fixed",
         **{name: f"--fixed {name.upper()}" for name in CBF_PARAM_NAMES}}


def build_parser() -> argparse.ArgumentParser:
    parser = Parser(prog="python -m jcbf.export",
                    description="Export one robot's controller (policy + QP) as a jax.export "
                                "artifact folder that runs with jax alone.")
    source = parser.add_mutually_exclusive_group(required=True)
    source.add_argument("--checkpoint", metavar="RUN_DIR",
                        help="a jcbf.train run folder: its trained GNN policy and config")
    source.add_argument("--fixed", nargs=4, type=float,
                        metavar=tuple(name.upper() for name in CBF_PARAM_NAMES),
                        help="a fixed CBF instead (zeta > 0, eta >= 1), paper constants")
    add_checkpoint_slot_arguments(parser, "default 8, or what the run needs")
    parser.add_argument("--platforms", default=",".join(DEFAULT_PLATFORMS),
                        help=f"comma-separated, of {', '.join(KNOWN_PLATFORMS)} (default "
                             f"{','.join(DEFAULT_PLATFORMS)}); one that fails to lower is "
                             "left out and recorded in schema.json")
    parser.add_argument("--out", required=True, metavar="DIR",
                        help="artifact folder to write (created)")
    return parser


@cli_main(flags=FLAGS)
def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    slots = dict(max_neighbours=args.max_neighbours, max_obstacles=args.max_obstacles)
    if args.checkpoint is not None:
        controller = RobotController.from_run(args.checkpoint, parse_step(args.step), **slots)
    else:
        if args.step is not None:
            raise InputError("--step can only be used with --checkpoint")
        controller = RobotController.fixed(args.fixed, **slots)
    schema = export_controller(controller, args.out, args.platforms)
    print(json.dumps({"out": args.out, "platforms": schema["platforms"],
                      "platforms_failed": schema["platforms_failed"],
                      "max_neighbours": schema["max_neighbours"],
                      "max_obstacles": schema["max_obstacles"], "source": schema["source"]},
                     sort_keys=True))
    return 0
