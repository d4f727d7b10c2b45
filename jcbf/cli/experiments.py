"""The command line of the paper's experiment scripts (``experiments/*.py``): the scale
flags and their parser. The experiments themselves are library code, :mod:`jcbf.paper`."""

from __future__ import annotations

import argparse
import textwrap

from jcbf.cli.common import Parser
from jcbf.common.errors import InputError
from jcbf.common.validate import check_int, check_seed
from jcbf.common.validate import seed_range as _seed_range
from jcbf.paper.scale import CPU_SCALE, QUICK_SCALE, Scale
from jcbf.paper.seeds import SEARCH_FIRST_SEED, TEST_FIRST_SEED, check_disjoint

# Library fields whose flag in the experiment scripts is not simply --field-name
# (``@cli_main(flags=FLAGS)``): the scripts set num_envs and num_steps, not minibatches.
FLAGS = {"num_seeds": "--seeds",
         "minibatches": "--num-envs x --num-steps: PPOConfig.minibatches"}


def scale_epilog(grid: bool) -> str:
    """The --help epilog describing the scales (with or without --grid)."""
    c, q = CPU_SCALE, QUICK_SCALE
    cg = f" --grid {c.grid[0]} {c.grid[1]}" if grid else ""
    qg = f" --grid {q.grid[0]} {q.grid[1]}" if grid else ""
    paragraphs = [
        f"defaults (CPU-friendly, a few minutes per trained run on 2 cores): --updates "
        f"{c.updates} --num-envs {c.num_envs} --num-steps {c.num_steps} --seeds {c.seeds}{cg};"
        " episodes as long as the scenario's max_steps.",
        f"--quick (smoke test): --updates {q.updates} --num-envs {q.num_envs} --num-steps "
        f"{q.num_steps} --seeds {q.seeds}{qg} --max-steps {q.max_steps}; explicit flags "
        "override it.",
        "paper scale: the 20 seeds" + (" and the 10 x 10 grid over [0.1, 10] x [1, 2]"
                                       if grid else "")
        + " are already the paper's, and the defaults; the paper gives no training budget, "
        "so for a stronger policy train longer (--updates) on more environments (--num-envs "
        "4096 or more on a GPU).",
    ]
    body = "\n".join(textwrap.fill(t, 88, initial_indent="  ", subsequent_indent="    ")
                     for t in paragraphs)
    return "scale:\n" + body + "\n"


class ExperimentParser(Parser):
    """The CLIs' :class:`~jcbf.cli.common.Parser` (a usage error is an InputError, hence
    one line on stderr and exit 2 via cli_main) keeping the line breaks of the epilog."""

    def __init__(self, *args, **kwargs):
        kwargs.setdefault("formatter_class", argparse.RawDescriptionHelpFormatter)
        super().__init__(*args, **kwargs)


def add_scale_arguments(parser: argparse.ArgumentParser, *, default_out: str,
                        grid: bool = False, seeds_help: str | None = None) -> None:
    """--quick, --updates, --num-envs, --num-steps, --train-seeds, --curve-every, --seeds,
    --search-first-seed, --test-first-seed, [--grid],
    --max-steps, --out and --no-progress."""
    c, q = CPU_SCALE, QUICK_SCALE
    parser.add_argument("--quick", action="store_true",
                        help="tiny smoke-test defaults (see 'scale' below)")
    parser.add_argument("--updates", type=int, default=None,
                        help=f"PPO updates per trained run (default {c.updates}; "
                             f"--quick {q.updates})")
    parser.add_argument("--num-envs", type=int, default=None,
                        help=f"parallel training environments (default {c.num_envs}; "
                             f"--quick {q.num_envs})")
    parser.add_argument("--num-steps", type=int, default=None,
                        help=f"rollout steps per update (default {c.num_steps}; "
                             f"--quick {q.num_steps})")
    parser.add_argument("--train-seeds", default=None, metavar="K,K,...",
                        help="PPO seeds of each learned row (default "
                             f"{','.join(map(str, c.train_seeds))}; --quick "
                             f"{','.join(map(str, q.train_seeds))})")
    parser.add_argument("--curve-every", type=int, default=None, metavar="U",
                        help="learning-curve spacing in updates, evaluated on the search "
                             f"seeds (default {c.curve_every}; --quick {q.curve_every})")
    parser.add_argument("--seeds", type=int, default=None,
                        help=seeds_help or f"episodes per seed range: search seeds "
                        f"{SEARCH_FIRST_SEED}.. (grid search, learning curves) and test "
                        f"seeds {TEST_FIRST_SEED}.. (the tables) (default {c.seeds}; "
                        f"--quick {q.seeds})")
    parser.add_argument("--search-first-seed", type=int, default=SEARCH_FIRST_SEED,
                        help=f"first search seed (default {SEARCH_FIRST_SEED})")
    parser.add_argument("--test-first-seed", type=int, default=TEST_FIRST_SEED,
                        help=f"first test seed (default {TEST_FIRST_SEED})")
    if grid:
        parser.add_argument("--grid", type=int, nargs=2, metavar=("NZ", "NE"), default=None,
                            help=f"fixed-CBF grid: zeta and eta values (default {c.grid[0]} "
                                 f"{c.grid[1]}, the paper's 100; --quick {q.grid[0]} "
                                 f"{q.grid[1]})")
    parser.add_argument("--max-steps", type=int, default=None,
                        help="episode cap of the evaluation episodes (default: the "
                             f"scenario's; --quick {q.max_steps})")
    parser.add_argument("--out", default=default_out,
                        help=f"output folder (default {default_out})")
    parser.add_argument("--no-progress", action="store_true", help="no training progress bar")


def resolve_scale(args: argparse.Namespace) -> Scale:
    """The Scale of parsed :func:`add_scale_arguments` flags: the --quick or CPU defaults,
    overridden by every flag given; validated (InputError naming the flag)."""
    base = QUICK_SCALE if getattr(args, "quick", False) else CPU_SCALE
    values = {}
    for flag, name in (("--updates", "updates"), ("--num-envs", "num_envs"),
                       ("--num-steps", "num_steps"), ("--seeds", "seeds")):
        value = getattr(args, name, None)
        values[name] = getattr(base, name) if value is None else check_int(flag, value, 1)
    grid = getattr(args, "grid", None)
    if grid is None:
        values["grid"] = base.grid
    else:
        values["grid"] = (check_int("--grid (zeta count)", grid[0], 1),
                          check_int("--grid (eta count)", grid[1], 1))
    max_steps = getattr(args, "max_steps", None)
    values["max_steps"] = (base.max_steps if max_steps is None
                           else check_int("--max-steps", max_steps, 1))
    values["train_seeds"] = (base.train_seeds if getattr(args, "train_seeds", None) is None
                             else parse_seed_list(args.train_seeds, "--train-seeds"))
    every = getattr(args, "curve_every", None)
    values["curve_every"] = (base.curve_every if every is None
                             else check_int("--curve-every", every, 1))
    return Scale(**values)


def parse_seed_list(text: str, flag: str) -> tuple[int, ...]:
    """'0,1,2' -> (0, 1, 2), distinct seeds in [0, 2**32), or InputError naming `flag`."""
    seeds = []
    for item in (x.strip() for x in str(text).split(",")):
        try:
            value = int(item)
        except ValueError:
            raise InputError(f"{flag}: {item!r} is not an integer seed") from None
        seeds.append(check_seed(flag, value))
    if len(set(seeds)) != len(seeds):
        raise InputError(f"{flag}: seeds repeat in {text!r}")
    return tuple(seeds)


def split_seeds(args: argparse.Namespace, scale: Scale) -> tuple[list[int], list[int]]:
    """(search seeds, test seeds) of the parsed flags: `scale.seeds` of each, from
    --search-first-seed and --test-first-seed; InputError when they overlap."""
    search = seed_range(args.search_first_seed, scale.seeds, "--search-first-seed", "--seeds")
    test = seed_range(args.test_first_seed, scale.seeds, "--test-first-seed", "--seeds")
    try:
        check_disjoint(search, test)
    except InputError as err:
        raise InputError(f"--search-first-seed / --test-first-seed: {err.detail}") from None
    return search, test


def seed_range(first: int, count: int, first_flag: str = "--first-seed",
               count_flag: str = "--seeds") -> list[int]:
    """Seeds first..first+count-1, all in [0, 2**32), or InputError naming the flags."""
    return _seed_range(first, count, first_flag, count_flag)
