"""What every CLI shares: the exit-2 wrapper, field -> flag names, scenario flags, the
capped-QP flags."""

from __future__ import annotations

import argparse
import dataclasses
import functools
import sys
from collections.abc import Callable, Mapping

from jcbf.common.errors import InputError
from jcbf.config import NEIGHBOUR_BACKENDS, PerceptionConfig
from jcbf.model.tables import (
    DENSITY_HEADROOM,
    LARGE_TEAM,
    covering_cell_capacity,
    covering_rows,
)
from jcbf.scenarios import Scenario, get_scenario, random_scenario_name
from jcbf.scenarios.named import SCENARIO_NAMES_HELP

EXIT_INPUT_ERROR = 2

# Library fields whose flag is not simply --field-name in every CLI that has the flag
# (a CLI's own `flags` come first): the capped-QP flags of add_qp_rows_arguments.
COMMON_FLAGS = {"qp_agent_rows": "--qp-rows", "qp_obstacle_rows": "--qp-rows"}


def flag_of(field: str, flags: Mapping[str, str] | None = None) -> str:
    """The flag that sets library field `field`: ``flags[field]``, else
    ``COMMON_FLAGS[field]``, else ``--field-name`` (a name that already is a flag, ``--x``,
    stays as it is)."""
    if flags and field in flags:
        return flags[field]
    if field in COMMON_FLAGS:
        return COMMON_FLAGS[field]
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


# The random-layout flags: flag -> (args dest, random_scenario_name's field it sets).
RANDOM_LAYOUT_FLAGS = {
    "--agents": ("agents", "num_agents"),
    "--obstacles": ("obstacles", "num_obstacles"),
    "--layout-seed": ("layout_seed", "seed"),
    "--goal-distance": ("goal_distance", "goal_distance"),
    "--layout-perturb": ("layout_perturb", "perturb"),
}


def add_scenario_arguments(parser: argparse.ArgumentParser, required: bool = True) -> None:
    """Add the mutually exclusive ``--scenario NAME`` / ``--scenario-file PATH``, and the
    random-layout flags of :func:`add_random_layout_arguments`."""
    group = parser.add_mutually_exclusive_group(required=required)
    # No argparse `choices`: get_scenario reports unknown names as a one-line input error.
    group.add_argument("--scenario", metavar="NAME",
                       help=f"named scenario: {SCENARIO_NAMES_HELP}; or random with "
                            "--agents and --obstacles")
    group.add_argument("--scenario-file", metavar="PATH",
                       help="scenario JSON file (schema in DESIGN.md section 3)")
    add_random_layout_arguments(parser)


def add_random_layout_arguments(parser: argparse.ArgumentParser) -> None:
    """Add --agents, --obstacles, --layout-seed, --goal-distance, --layout-perturb: the
    layout of ``--scenario random`` (:func:`jcbf.scenarios.random_scenario`). They all
    default to None, so that :func:`scenario_name_from_args` can tell which were given."""
    group = parser.add_argument_group("random layout (with --scenario random)")
    group.add_argument("--agents", type=int, default=None, metavar="N",
                       help="number of agents (>= 1; required with --scenario random)")
    group.add_argument("--obstacles", type=int, default=None, metavar="M",
                       help="number of obstacles (>= 0; required with --scenario random)")
    group.add_argument("--layout-seed", type=int, default=None, metavar="S",
                       help="seed of the layout (default 0)")
    group.add_argument("--goal-distance", type=float, default=None, metavar="L",
                       help="draw each goal within L m of its start (default: anywhere "
                            "in the arena)")
    group.add_argument("--layout-perturb", type=float, default=None, metavar="P",
                       help="per-axis start/goal jitter (m) re-drawn every episode "
                            "(default 0)")


def scenario_name_from_args(args: argparse.Namespace) -> str | None:
    """The scenario name the arguments select: ``--scenario random --agents N
    --obstacles M ...`` gives the canonical ``random(agents=N,obstacles=M,seed=S,...)``
    (:func:`jcbf.scenarios.random_scenario_name`), any other --scenario is returned as
    given (None with --scenario-file or neither). The random-layout flags without
    ``--scenario random``, or it without --agents/--obstacles, are an InputError naming
    the flag."""
    given = {flag: getattr(args, dest, None) for flag, (dest, _) in RANDOM_LAYOUT_FLAGS.items()}
    if args.scenario != "random":
        extra = [flag for flag, value in given.items() if value is not None]
        if extra:
            raise InputError.for_field(
                extra[0], f"sets a random layout; use it with --scenario random "
                f"(got {'--scenario ' + args.scenario if args.scenario else 'no --scenario'})")
        return args.scenario
    for flag in ("--agents", "--obstacles"):
        if given[flag] is None:
            raise InputError.for_field(flag, "is required with --scenario random")
    flag_of_field = {field: flag for flag, (_, field) in RANDOM_LAYOUT_FLAGS.items()}
    try:
        return random_scenario_name(
            given["--agents"], given["--obstacles"],
            0 if given["--layout-seed"] is None else given["--layout-seed"],
            goal_distance=given["--goal-distance"],
            perturb=0.0 if given["--layout-perturb"] is None else given["--layout-perturb"])
    except InputError as err:
        # The library names random_scenario's fields; here the flags that set them.
        raise err.renamed(flag_of_field.get(err.field, err.field)) from None


def scenario_from_args(args: argparse.Namespace) -> Scenario:
    """The scenario selected by the arguments of :func:`add_scenario_arguments`."""
    return get_scenario(name=scenario_name_from_args(args), path=args.scenario_file)


def add_checkpoint_slot_arguments(parser: argparse.ArgumentParser,
                                  slots_note: str = "--checkpoint only") -> None:
    """--step, --max-neighbours, --max-obstacles: which checkpoint of a run folder
    (--checkpoint only), and a robot controller's slots (`slots_note` in their help)."""
    parser.add_argument("--step", default=None, metavar="best|last|N",
                        help="checkpoint: best (on the selection seeds), last (default) "
                             "or a step number (--checkpoint only)")
    parser.add_argument("--max-neighbours", type=int, default=None, metavar="K",
                        help=f"neighbour slots ({slots_note})")
    parser.add_argument("--max-obstacles", type=int, default=None, metavar="M",
                        help=f"obstacle slots ({slots_note})")


def parse_step(text: str | None, flag: str = "--step") -> int | str | None:
    """A checkpoint named on the command line: ``best`` (the best on the selection seeds,
    :mod:`jcbf.runs.selection`), ``last`` or None (the newest: None) or a step number;
    InputError naming `flag` otherwise."""
    if text is None or text == "last":
        return None
    if text == "best":
        return "best"
    try:
        value = int(text)
    except ValueError:
        raise InputError.for_field(flag, f"must be best, last or a checkpoint step, got "
                                   f"{text!r}") from None
    if value < 1:
        raise InputError.for_field(flag, f"must be >= 1, got {value}")
    return value


# --perception's keys -> PerceptionConfig fields (and how each value is read).
PERCEPTION_KEYS = {"noise": ("position_noise", float), "velocity_noise": ("velocity_noise", float),
                   "delay": ("delay", int), "drop": ("drop", float),
                   "fallback": ("drop_fallback", str), "margin": ("margin", float)}


def parse_perception(text: str, flag: str = "--perception") -> tuple[PerceptionConfig, ...]:
    """Perception levels from the command line: ``noise=0.01,delay=2`` (one level: keys
    of :data:`PERCEPTION_KEYS`, m, steps, probability) or several separated by ``;``
    to mix them in a batch; ``perfect`` is the perfect level. InputError naming `flag`."""
    levels = []
    for part in text.split(";"):
        part = part.strip()
        if part == "perfect":
            levels.append(PerceptionConfig())
            continue
        fields = {}
        for item in filter(None, (x.strip() for x in part.split(","))):
            key, eq, value = item.partition("=")
            if not eq or key not in PERCEPTION_KEYS:
                raise InputError.for_field(flag, f"must be levels like noise=0.01,delay=2 "
                                           f"(keys {list(PERCEPTION_KEYS)}; levels separated "
                                           f"by ';', or 'perfect'), got {item!r}")
            name, kind = PERCEPTION_KEYS[key]
            try:
                fields[name] = kind(value)
            except ValueError:
                raise InputError.for_field(flag, f"{key} must be a {kind.__name__}, got "
                                           f"{value!r}") from None
        if not fields:
            raise InputError.for_field(flag, f"has an empty level in {text!r}")
        try:
            levels.append(PerceptionConfig(**fields))
        except InputError as err:
            raise InputError.for_field(flag, str(err)) from None
    return tuple(levels)


def add_qp_rows_arguments(parser: argparse.ArgumentParser) -> None:
    """Add --qp-rows KA,KO, --neighbour-backend, --cell-capacity: the capped QP
    (ControllerConfig.qp_agent_rows / qp_obstacle_rows, neighbour_backend,
    cell_capacity). They all default to None, so that
    :func:`controller_overrides_from_args` can tell which were given."""
    group = parser.add_argument_group(
        "capped QP (default: a row for every neighbour; teams of more than 256 agents "
        "get a cap from the layout's density, which the command announces)")
    # A string, parsed by controller_overrides_from_args: a bad value is a one-line error.
    group.add_argument("--qp-rows", default=None, metavar="KA,KO",
                       help="keep each agent's KA agent and KO obstacle neighbours of "
                            "smallest clearance only: 1 + KA + KO + 4 QP rows (integers "
                            ">= 1), or 'all': a row for every agent and obstacle, at any "
                            "team size (default: every neighbour; above 256 agents a cap "
                            "from the layout's density, which the command announces)")
    group.add_argument("--neighbour-backend", choices=NEIGHBOUR_BACKENDS, default=None,
                       help="neighbour-table search of the capped QP: dense (default, top-k "
                            "over all pairs) or cells (cell list, O(N K))")
    group.add_argument("--cell-capacity", type=int, default=None, metavar="C",
                       help="agents (obstacles) per cell with --neighbour-backend cells "
                            "(>= 1; default max(8, 2 K))")


def _parse_qp_rows(text: str) -> tuple[int | None, int | None]:
    if text.strip() == "all":
        return None, None
    parts = text.split(",")
    try:
        rows = tuple(int(part) for part in parts)
    except ValueError:
        rows = ()
    if len(rows) != 2 or min(rows) < 1:
        raise InputError.for_field(
            "--qp-rows", f"must be two integers >= 1, KA,KO (agent and obstacle rows), "
            f"or 'all', got {text!r}")
    return rows


def default_cap(config, scenario, args: argparse.Namespace, out=None):
    """`config` with the default cap of a large team when neither --qp-rows nor the
    config caps the QP and the team has more than LARGE_TEAM (256) agents: the tables of
    :func:`jcbf.model.tables.covering_rows` on a cell list sized by
    :func:`jcbf.model.tables.covering_cell_capacity`, so that each QP has O(K) rows
    instead of N + M and a step costs O(N K). Says so on `out` (stderr) when it applies
    it. ``--qp-rows all`` keeps DESIGN's every-row program."""
    if (args.qp_rows is not None or config.qp_agent_rows is not None
            or scenario.num_agents <= LARGE_TEAM):
        return config
    agents, obstacles = covering_rows(scenario, config.sigma)
    if agents >= scenario.num_agents - 1 and obstacles >= scenario.num_obstacles:
        return config
    capacity = covering_cell_capacity(scenario, config.sigma, obstacles)
    print(f"note: {scenario.num_agents} agents: each QP keeps its {agents} agent and "
          f"{obstacles} obstacle neighbours of smallest clearance (--qp-rows "
          f"{agents},{obstacles}: {DENSITY_HEADROOM}x the most any agent has at its start "
          f"or goal, every obstacle a neighbourhood can hold); fuller tables are "
          f"truncated and each solve is certified against the rows it drops; "
          f"--qp-rows all keeps a row for every agent", file=sys.stderr if out is None else out)
    return dataclasses.replace(config, qp_agent_rows=agents, qp_obstacle_rows=obstacles,
                               neighbour_backend="cells", cell_capacity=capacity)


def controller_overrides_from_args(args: argparse.Namespace,
                                   base_capped: bool = False) -> dict:
    """The ControllerConfig fields that the flags of :func:`add_qp_rows_arguments` set
    (only those given), for ``ControllerConfig(**...)`` or ``dataclasses.replace``.
    --neighbour-backend and --cell-capacity apply to a capped QP only: without --qp-rows
    (and a `base_capped` config, a saved run's, say) they are an InputError naming the
    flag. Values are range-checked by ControllerConfig (cli_main names the flag)."""
    fields = {}
    every_row = args.qp_rows is not None and args.qp_rows.strip() == "all"
    if args.qp_rows is not None:
        fields["qp_agent_rows"], fields["qp_obstacle_rows"] = _parse_qp_rows(args.qp_rows)
    for flag, dest in (("--neighbour-backend", "neighbour_backend"),
                       ("--cell-capacity", "cell_capacity")):
        value = getattr(args, dest)
        if value is None:
            continue
        if (args.qp_rows is None and not base_capped) or every_row:
            raise InputError.for_field(flag, "applies to a capped QP only; use it with "
                                             "--qp-rows KA,KO")
        fields[dest] = value
    return fields
