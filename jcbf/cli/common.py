"""What every CLI shares: the exit-2 wrapper, field -> flag names, scenario flags."""

from __future__ import annotations

import argparse
import functools
import sys
from collections.abc import Callable, Mapping

from jcbf.common.errors import InputError
from jcbf.scenarios import NAMED_SCENARIOS, Scenario, get_scenario

EXIT_INPUT_ERROR = 2


def flag_of(field: str, flags: Mapping[str, str] | None = None) -> str:
    """The flag that sets library field `field`: ``flags[field]``, else ``--field-name``
    (a name that already is a flag, ``--x``, stays as it is)."""
    if flags and field in flags:
        return flags[field]
    if field.startswith("-"):
        return field
    return "--" + field.replace("_", "-")


def cli_main(fn: Callable[..., int | None] | None = None, *,
             flags: Mapping[str, str] | None = None) -> Callable[..., int]:
    """Wrap a CLI ``main(argv)``: an :class:`InputError` becomes one line on stderr,
    ``error: <message>`` with the field renamed to its flag (`flags`, else
    :func:`flag_of`'s default), and exit status 2, with no traceback. Anything else is a
    bug and keeps its traceback. Use as ``@cli_main`` or ``@cli_main(flags={...})``."""

    def decorate(main: Callable[..., int | None]) -> Callable[..., int]:
        @functools.wraps(main)
        def wrapper(*args, **kwargs) -> int:
            try:
                code = main(*args, **kwargs)
            except InputError as err:
                if err.field is not None:
                    err = err.renamed(flag_of(err.field, flags))
                print(f"error: {err}", file=sys.stderr)
                return EXIT_INPUT_ERROR
            return 0 if code is None else int(code)

        return wrapper

    return decorate if fn is None else decorate(fn)


class Parser(argparse.ArgumentParser):
    """argparse, but a usage error (unknown flag, bad type) is an InputError, so that it
    gets the same one-line, exit-2 report as every other input error."""

    def error(self, message: str):
        raise InputError(message)


def add_scenario_arguments(parser: argparse.ArgumentParser, required: bool = True) -> None:
    """Add the mutually exclusive ``--scenario NAME`` / ``--scenario-file PATH``."""
    group = parser.add_mutually_exclusive_group(required=required)
    # No argparse `choices`: get_scenario reports unknown names as a one-line input error.
    group.add_argument("--scenario", metavar="NAME",
                       help=f"named scenario: {', '.join(NAMED_SCENARIOS)}")
    group.add_argument("--scenario-file", metavar="PATH",
                       help="scenario JSON file (schema in DESIGN.md section 3)")


def scenario_from_args(args: argparse.Namespace) -> Scenario:
    """The scenario selected by the arguments of :func:`add_scenario_arguments`."""
    return get_scenario(name=args.scenario, path=args.scenario_file)


def add_checkpoint_slot_arguments(parser: argparse.ArgumentParser,
                                  slots_note: str = "--checkpoint only") -> None:
    """--step, --max-neighbours, --max-obstacles: which checkpoint of a run folder
    (--checkpoint only), and a robot controller's slots (`slots_note` in their help)."""
    parser.add_argument("--step", type=int, default=None,
                        help="checkpoint step (default: the newest; --checkpoint only)")
    parser.add_argument("--max-neighbours", type=int, default=None, metavar="K",
                        help=f"neighbour slots ({slots_note})")
    parser.add_argument("--max-obstacles", type=int, default=None, metavar="M",
                        help=f"obstacle slots ({slots_note})")
