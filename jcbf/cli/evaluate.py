"""``python -m jcbf.evaluate``: a trained policy (or the random-CBF baseline) on any
scenario.

::

    python -m jcbf.evaluate [--policy online|random] [--checkpoint RUN_DIR] \
        (--scenario NAME | --scenario-file F) [--episodes 20] [--first-seed 0] [--step K] \
        [--stochastic] [--solver exact|osqp] [--figures 3] [--html] --out DIR \
        [--qp-rows KA,KO [--neighbour-backend dense|cells] [--cell-capacity C]]

``--policy online`` (the default) needs ``--checkpoint``; ``--policy random`` needs no
checkpoint, and with one takes only the run's controller settings (solver, reward
shaping, QP rows) from it; --solver and the capped-QP flags override the run's settings.
DIR receives what :mod:`jcbf.evaluate` writes.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path

from jcbf import evaluate, runs
from jcbf.cli.common import (
    Parser,
    add_qp_rows_arguments,
    add_scenario_arguments,
    cli_main,
    controller_overrides_from_args,
    default_cap,
    parse_step,
    scenario_from_args,
)
from jcbf.common.errors import InputError
from jcbf.common.files import check_writable
from jcbf.common.validate import check_int, seed_range
from jcbf.config import SOLVERS, ControllerConfig, SolverConfig, to_jsonable
from jcbf.model import env
from jcbf.policies import RANDOM_CBF_PERIOD
from jcbf.runs import load_policy

POLICIES = ("online", "random")
# Library fields whose flag is not simply --field-name.
FLAGS = {"run_dir": "--checkpoint"}


def build_parser() -> argparse.ArgumentParser:
    parser = Parser(
        prog="python -m jcbf.evaluate",
        description="Evaluate a trained policy (or the random-CBF baseline): rollout files, "
                    "eval.json and figures.")
    parser.add_argument("--policy", choices=POLICIES, default="online",
                        help="online (default): the trained policy of --checkpoint; random: "
                             "the random-CBF baseline (parameters redrawn every "
                             f"{RANDOM_CBF_PERIOD} steps, no checkpoint needed)")
    parser.add_argument("--checkpoint", metavar="RUN_DIR", default=None,
                        help="run folder written by jcbf.train (required with --policy "
                             "online; with --policy random only its controller settings "
                             "are used)")
    add_scenario_arguments(parser)
    parser.add_argument("--episodes", type=int, default=20, help="episodes (>= 1)")
    parser.add_argument("--first-seed", type=int, default=0, help="seed of the first episode")
    parser.add_argument("--step", default=None, metavar="best|last|N",
                        help="checkpoint: best (on the selection seeds), last (default) or "
                             "a step number")
    parser.add_argument("--stochastic", action="store_true",
                        help="sample the CBF parameters instead of using the policy mean")
    parser.add_argument("--solver", choices=SOLVERS, default=None,
                        help="QP solver (default: the one the run was trained with)")
    parser.add_argument("--figures", type=int, default=3, help="episodes to draw (>= 0)")
    parser.add_argument("--html", action="store_true",
                        help="also write each episode's HTML viewer (episode_SSS.html) "
                             "beside its rollout file")
    add_qp_rows_arguments(parser)
    parser.add_argument("--out", required=True, help="output folder")
    return parser


def _controller(run_dir: Path | None, args: argparse.Namespace):
    """The run's controller config (or the default one), with --solver and the
    capped-QP flags applied."""
    config = ControllerConfig() if run_dir is None else runs.read_run_config(run_dir).controller
    if args.solver is not None:
        config = dataclasses.replace(config, solver=SolverConfig(name=args.solver))
    overrides = controller_overrides_from_args(
        args, base_capped=config.qp_agent_rows is not None)
    return dataclasses.replace(config, **overrides)


@cli_main(flags=FLAGS)
def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    seeds = seed_range(args.first_seed, args.episodes, count_field="episodes")
    check_int("figures", args.figures, 0)
    if args.policy == "online" and args.checkpoint is None:
        raise InputError("--checkpoint RUN_DIR is required with --policy online")
    if args.policy == "random":
        given = [flag for flag, value in (("--step", args.step is not None),
                                          ("--stochastic", args.stochastic)) if value]
        if given:
            raise InputError(f"{', '.join(given)} cannot be used with --policy random "
                             "(it draws its own parameters)")
    run_dir = None if args.checkpoint is None else Path(args.checkpoint)
    scenario = scenario_from_args(args)
    out_dir = Path(args.out)
    check_writable(out_dir / evaluate.EVAL_FILE, "output folder")
    meta = {"checkpoint": None if run_dir is None else str(run_dir), "scenario": scenario.name}
    if args.policy == "online":
        net_params, policy_config, step = load_policy(run_dir, parse_step(args.step))
        config = default_cap(_controller(run_dir, args), scenario, args)
        env_params = env.make_env_params(scenario, config)
        result = evaluate.evaluate_and_write(
            net_params, policy_config, env_params, seeds, out_dir,
            meta={**meta, "step": step, "controller": to_jsonable(config)},
            deterministic=not args.stochastic, figures=args.figures, html=args.html)
    else:
        step = None
        config = default_cap(_controller(run_dir, args), scenario, args)
        env_params = env.make_env_params(scenario, config)
        result = evaluate.evaluate_random_and_write(
            env_params, seeds, out_dir, meta={**meta, "controller": to_jsonable(config)},
            figures=args.figures, html=args.html)
    summary = evaluate.headline_means(result["metrics"])
    summary.update(out=str(out_dir), step=step, episodes=args.episodes, policy=args.policy,
                   wall_s=result["wall_s"])
    print(json.dumps(summary, sort_keys=True))
    return 0
