"""``python -m jcbf.bench``: benchmarks and CI speed gates, one subcommand each (DESIGN 6).

::

    python -m jcbf.bench qp [--json PATH] [--batches 1,1024,4096,65536]
                            [--osqp-batches 1,1024,4096] [--repeats 3] [--seed 0]
    python -m jcbf.bench env|train|reference|all [--json PATH] [--quick] [...]
    python -m jcbf.bench gates [--update-baseline] [--baseline PATH] [--json PATH]
    python -m jcbf.bench robot [--neighbours 4,16,64] [--calls 2000] [--json PATH]
    python -m jcbf.bench scale [--agents 16,64,256,1024,4096] [--batches 256x16,...]
                               [--steps 50] [--episode-agents 1024] [--json PATH]

Throughput is in **agent-steps/s** throughout (one agent's QP and step = one agent-step),
timed after a warm-up call with ``block_until_ready``, best of a few repeats; compile time
is reported apart (:mod:`jcbf.bench.timing`). The scenario is ``poc`` (4 agents, 4
obstacles) unless ``--scenario`` says otherwise.

* ``qp``: the batched QP solvers side by side (:mod:`jcbf.bench.qp`);
* ``env``: fixed-CBF and policy-driven rollouts against E (:mod:`jcbf.bench.rollouts`);
* ``train``: full PPO updates, their profile and memory (:mod:`jcbf.bench.train`);
* ``reference``: the research-code loop alone, checked against env.step
  (:mod:`jcbf.bench.reference_bench`); ``env``, ``train`` and ``all`` measure it too, in
  the same process, and report their ratios to it (:mod:`jcbf.bench.ratios`);
* ``all`` (``make bench``): everything above; ``ratios`` in the JSON holds
  rollout_vs_reference, train_vs_reference and exact_vs_osqp;
* ``robot``: one robot's command call by call, p50/p99 latency (:mod:`jcbf.bench.robot`);
* ``scale``: large teams with capped QPs, O(N K) (:mod:`jcbf.bench.scale`);
* ``gates``: the figures ``tests/test_perf_gates.py`` compares with
  ``tests/data/perf_baseline.json`` (:mod:`jcbf.bench.gates`); ``--update-baseline``
  rewrites the file.

Each prints its table (:mod:`jcbf.bench.report`) and, with ``--json``, writes the full
report. ``--quick`` runs everything at tiny sizes (tests, CI smoke). Subcommands register
in :data:`SUBCOMMANDS`: a function that adds their arguments and one that runs them. This
module reads the flags, fills and parses them, and hands plain values to the library.
"""

from __future__ import annotations

import argparse
import dataclasses
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from jcbf import scenarios
from jcbf.bench import gates
from jcbf.bench.qp import OSQP_BATCHES, QP_BATCHES, bench_qp, check_qp_inputs
from jcbf.bench.ratios import combined_report
from jcbf.bench.reference_bench import (
    REFERENCE_BACKENDS,
    bench_reference,
    check_reference_inputs,
)
from jcbf.bench.report import bench_table, gates_table, qp_table
from jcbf.bench.robot import CALLS as ROBOT_CALLS
from jcbf.bench.robot import NEIGHBOURS as ROBOT_NEIGHBOURS
from jcbf.bench.robot import bench_robot, robot_table
from jcbf.bench.rollouts import bench_env, check_env_inputs
from jcbf.bench.scale import BATCHES as SCALE_BATCHES
from jcbf.bench.scale import SIZES as SCALE_SIZES
from jcbf.bench.scale import bench_scale, scale_table
from jcbf.bench.timing import machine_info, progress
from jcbf.bench.train import bench_train, check_train_inputs
from jcbf.cli.common import Parser, cli_main
from jcbf.common.errors import InputError
from jcbf.common.files import write_json
from jcbf.config import OBJECTIVES, PolicyConfig, PPOConfig, SolverConfig

# Library fields whose flag is not --field-name.
FLAGS = {"num_steps": "--reference-steps", "baseline_path": "--baseline",
         "configs": "--train-envs"}

# Full sizes (make bench) and --quick sizes (tests, CI smoke). None = not applicable.
SIZES = {
    "full": {"envs": "1,64,1024,4096", "steps": 100, "osqp_envs": "1,64", "osqp_steps": 10,
             "policy_envs": None, "reference_steps": 20,
             # The default PPOConfig's E and 4 x that (T is the default's too).
             "train_envs": f"{PPOConfig().num_envs},{4 * PPOConfig().num_envs}",
             "repeats": 3, "batches": ",".join(map(str, QP_BATCHES)),
             "osqp_batches": ",".join(map(str, OSQP_BATCHES))},
    "quick": {"envs": "1,4", "steps": 5, "osqp_envs": "1", "osqp_steps": 2,
              "policy_envs": None, "reference_steps": 3, "train_envs": "4",
              "repeats": 1, "batches": "1,64", "osqp_batches": "1"},
}
QUICK_PPO = PPOConfig(num_envs=4, num_steps=8, epochs=1, minibatches=2)


# --- flag values ------------------------------------------------------------------------

def _int_list(text: str, field: str) -> tuple[int, ...]:
    """A comma-separated flag value as integers (the library checks that they are >= 1)."""
    try:
        values = tuple(int(v) for v in text.split(",") if v.strip())
    except ValueError:
        values = ()
    if not values:
        raise InputError.for_field(
            field, f"must be comma-separated positive integers, got '{text}'")
    return values


def _check_json(path: str | None) -> None:
    if path is not None and not Path(path).parent.exists():
        raise InputError(f"--json: directory of '{path}' does not exist")


def _write_report(path: str | None, report: dict[str, Any]) -> None:
    if path is not None:
        write_json(path, report, "bench report", sort_keys=False)


# --- arguments --------------------------------------------------------------------------

def _add_json(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--json", default=None, metavar="PATH", help="write results here")


def add_qp_arguments(parser: argparse.ArgumentParser) -> None:
    _add_json(parser)
    parser.add_argument("--batches", default=",".join(map(str, QP_BATCHES)),
                        help="batch sizes for every solver (default: %(default)s)")
    parser.add_argument("--osqp-batches", default=",".join(map(str, OSQP_BATCHES)),
                        help="the batch sizes at which osqp runs too; osqp is slow under "
                             "vmap, so the larger ones are skipped (default: %(default)s)")
    parser.add_argument("--osqp-tol", type=float, default=SolverConfig.tol,
                        help="osqp tolerance (default: %(default)s, the solver's default)")
    parser.add_argument("--osqp-maxiter", type=int, default=SolverConfig.maxiter,
                        help="osqp iteration cap (default: %(default)s)")
    parser.add_argument("--repeats", type=int, default=3,
                        help="timed repeats per measurement; the best is kept (default: 3)")
    parser.add_argument("--seed", type=int, default=0, help="instance seed (default: 0)")


def add_robot_arguments(parser: argparse.ArgumentParser) -> None:
    _add_json(parser)
    parser.add_argument("--neighbours", default=",".join(map(str, ROBOT_NEIGHBOURS)),
                        help="sensed neighbours K, slots sized to K (default: %(default)s)")
    parser.add_argument("--calls", type=int, default=ROBOT_CALLS,
                        help="timed single calls per path and K (default: %(default)s)")
    parser.add_argument("--quick", action="store_true", help="2 x 50 calls (tests)")
    parser.add_argument("--seed", type=int, default=0, help="observation seed (default 0)")


def run_robot(args: argparse.Namespace) -> int:
    _check_json(args.json)
    neighbours = "2,4" if args.quick else args.neighbours
    calls = 50 if args.quick else args.calls
    report = bench_robot(_int_list(neighbours, "neighbours"), calls, args.seed)
    report["machine"] = machine_info()
    print(robot_table(report))
    _write_report(args.json, report)
    return 0


def add_scale_arguments(parser: argparse.ArgumentParser) -> None:
    _add_json(parser)
    parser.add_argument("--agents", default=",".join(map(str, SCALE_SIZES)),
                        help="team sizes N of the E = 1 rows (default: %(default)s)")
    parser.add_argument("--batches", default=",".join(f"{e}x{n}" for e, n in SCALE_BATCHES),
                        help="E x N rows at constant N E (default: %(default)s)")
    parser.add_argument("--steps", type=int, default=50, help="steps per timed scan")
    parser.add_argument("--episode-agents", type=int, default=1024,
                        help="agents of the timed fixed-CBF episode (0: none)")
    parser.add_argument("--quick", action="store_true", help="tiny sizes (tests)")


def _batch_list(text: str) -> tuple[tuple[int, int], ...]:
    try:
        pairs = tuple(tuple(int(v) for v in item.split("x")) for item in text.split(",")
                      if item.strip())
        if not pairs or any(len(p) != 2 or min(p) < 1 for p in pairs):
            raise ValueError
    except ValueError:
        raise InputError.for_field(
            "batches", f"must be comma-separated ExN pairs of positive integers, got "
            f"'{text}'") from None
    return pairs


def run_scale(args: argparse.Namespace) -> int:
    _check_json(args.json)
    if args.quick:
        report = bench_scale((16, 32), ((2, 16),), steps=1, episode_agents=32,
                             episode_steps=5, repeats=1)
    else:
        report = bench_scale(_int_list(args.agents, "agents"), _batch_list(args.batches),
                             steps=args.steps, episode_agents=args.episode_agents)
    report["machine"] = machine_info()
    print(scale_table(report))
    _write_report(args.json, report)
    return 0


def add_gates_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--update-baseline", action="store_true",
                        help="rewrite the baseline file with this machine's figures")
    parser.add_argument("--baseline", default=str(gates.BASELINE_PATH), metavar="PATH",
                        help="baseline file (default: tests/data/perf_baseline.json)")
    _add_json(parser)


def _add_common(parser: argparse.ArgumentParser) -> None:
    _add_json(parser)
    parser.add_argument("--quick", action="store_true",
                        help="tiny sizes everywhere (tests, CI smoke); explicit flags win")
    parser.add_argument("--repeats", type=int, default=None,
                        help="timed repeats per measurement, best kept (default: 3; quick 1)")
    parser.add_argument("--seed", type=int, default=0, help="episode/instance seed (default 0)")
    parser.add_argument("--scenario", default="poc",
                        help="named scenario (default: poc, 4 agents and 4 obstacles)")
    parser.add_argument("--reference-steps", type=int, default=None,
                        help="steps of the NumPy + cvxpy/Clarabel reference episode (default: 20; "
                             "quick 3)")


def _add_env(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--envs", default=None,
                        help="environment counts E, exact solver (default: 1,64,1024,4096)")
    parser.add_argument("--steps", type=int, default=None,
                        help="steps per rollout, exact and policy (default: 100)")
    parser.add_argument("--osqp-envs", default=None,
                        help="the E (among --envs) at which osqp runs too, or 'none'; it is "
                             "~1000x slower (default: 1,64)")
    parser.add_argument("--osqp-steps", type=int, default=None,
                        help="steps per osqp rollout (default: 10)")
    parser.add_argument("--policy-envs", default=None,
                        help="E for the policy-driven rollouts (default: --envs)")


def _add_train(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--train-envs", default=None,
                        help="num_envs of the timed PPO updates; the first is profiled and "
                             "its memory reported (default: "
                             f"{PPOConfig().num_envs},{4 * PPOConfig().num_envs}, i.e. the "
                             "default PPOConfig's E and 4 x that; quick: 4 with a tiny "
                             "config)")
    parser.add_argument("--train-steps", default=None,
                        help="num_steps T of those updates: one value for all, or one per "
                             "--train-envs entry (default: the PPOConfig's, "
                             f"{PPOConfig().num_steps}; quick 8)")
    parser.add_argument("--train-objective", choices=OBJECTIVES, default=None,
                        help="PPOConfig.objective of those updates (default: the "
                             "PPOConfig's)")
    parser.add_argument("--no-profile", action="store_true",
                        help="skip the QP/GNN/env/PPO profile of the update")


def _add_qp_sizes(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--batches", default=None,
                        help="qp bench batch sizes (default: 1,1024,4096,65536)")
    parser.add_argument("--osqp-batches", default=None,
                        help="qp bench batches where osqp runs too (default: 1,1024,4096)")
    parser.add_argument("--osqp-tol", type=float, default=SolverConfig.tol,
                        help="osqp tolerance in the qp bench (default: %(default)s)")
    parser.add_argument("--osqp-maxiter", type=int, default=SolverConfig.maxiter,
                        help="osqp iteration cap in the qp bench (default: %(default)s)")


def add_env_arguments(parser):
    _add_common(parser)
    _add_env(parser)


def add_train_arguments(parser):
    _add_common(parser)
    _add_train(parser)


def add_reference_arguments(parser):
    _add_common(parser)


def add_all_arguments(parser):
    _add_common(parser)
    _add_env(parser)
    _add_train(parser)
    _add_qp_sizes(parser)


def _resolve(args: argparse.Namespace) -> argparse.Namespace:
    """Fill the flags left at None from the full or quick sizes, parse them, and validate
    every bench's inputs before any runs."""
    sizes = SIZES["quick" if args.quick else "full"]
    for name, value in sizes.items():
        if hasattr(args, name) and getattr(args, name) is None:
            setattr(args, name, value)
    _check_json(args.json)
    check_reference_inputs(args.reference_steps, args.repeats, args.seed)
    try:
        args.scenario_obj = scenarios.get_scenario(args.scenario)
    except scenarios.ScenarioError as err:
        raise InputError(f"--scenario: {err}") from None
    if hasattr(args, "envs"):
        args.envs = _int_list(args.envs, "envs")
        args.osqp_envs = () if args.osqp_envs.strip().lower() == "none" else _int_list(
            args.osqp_envs, "osqp_envs")
        args.policy_envs = (args.envs if args.policy_envs is None
                            else _int_list(args.policy_envs, "policy_envs"))
        args.envs, args.osqp_envs, args.policy_envs = check_env_inputs(
            args.envs, args.steps, args.osqp_envs, args.osqp_steps, args.policy_envs,
            args.repeats, args.seed)
    if hasattr(args, "train_envs"):
        envs = _int_list(args.train_envs, "train_envs")
        base = QUICK_PPO if args.quick else PPOConfig()
        if args.train_objective is not None:
            base = dataclasses.replace(base, objective=args.train_objective)
        steps = ([base.num_steps] if args.train_steps is None
                 else _int_list(args.train_steps, "train_steps"))
        if len(steps) not in (1, len(envs)):
            raise InputError(f"--train-steps: give one value or one per --train-envs entry "
                             f"({len(envs)}), got {len(steps)}")
        steps = steps * len(envs) if len(steps) == 1 else steps
        try:
            args.ppo_configs = [dataclasses.replace(base, num_envs=e, num_steps=s)
                                for e, s in zip(envs, steps, strict=True)]
        except ValueError as err:
            raise InputError(f"--train-envs/--train-steps: {err}") from None
        check_train_inputs(args.ppo_configs, args.repeats, args.seed)
    if hasattr(args, "batches"):
        args.batches, args.osqp_batches = _qp_inputs(args)
    args.policy_config = gates.GATE_POLICY if args.quick else PolicyConfig()
    return args


def _qp_inputs(args: argparse.Namespace) -> tuple[tuple[int, ...], tuple[int, ...]]:
    return check_qp_inputs(_int_list(args.batches, "batches"),
                           _int_list(args.osqp_batches, "osqp_batches"), args.osqp_tol,
                           args.osqp_maxiter, args.repeats, args.seed)


# --- running ------------------------------------------------------------------------------

def run_qp(args: argparse.Namespace) -> int:
    batches, osqp_batches = _qp_inputs(args)
    _check_json(args.json)
    machine = machine_info()
    report = bench_qp(batches, osqp_batches, args.osqp_tol, args.osqp_maxiter, args.repeats,
                      args.seed)
    report["machine"] = machine
    print(qp_table(report))
    _write_report(args.json, report)
    return 0


def run_gates(args: argparse.Namespace) -> int:
    _check_json(args.json)
    result = gates.run_gates(args.baseline, update_baseline=args.update_baseline)
    if args.update_baseline:
        print(f"wrote {Path(args.baseline)}")
    print(gates_table(result, updated=args.update_baseline))
    _write_report(args.json, {"benchmark": "gates", "figures": result["figures"],
                              "compile_checks": result["compile_checks"],
                              "problems": result["problems"], "machine": machine_info()})
    return 1 if result["problems"] else 0


def _run_reference(args):
    progress(f"reference: NumPy loop with {', '.join(REFERENCE_BACKENDS)}, "
             f"{args.reference_steps} steps x 1 env ...")
    return bench_reference(args.scenario_obj, args.reference_steps, args.repeats, args.seed)


def _run_env(args):
    return bench_env(args.scenario_obj, args.envs, args.steps, args.osqp_envs,
                     args.osqp_steps, args.policy_envs, args.policy_config, args.repeats,
                     args.seed)


def _run_train(args):
    return bench_train(args.scenario_obj, args.ppo_configs, args.policy_config, args.repeats,
                       profile=not args.no_profile, seed=args.seed)


def _finish(report: dict[str, Any], args, machine: dict[str, Any]) -> int:
    report["machine"] = machine
    print(bench_table(report))
    _write_report(args.json, report)
    return 0


def run_reference(args):
    args = _resolve(args)
    machine = machine_info()
    report = combined_report("reference", args.quick, args.scenario,
                             reference=_run_reference(args))
    return _finish(report, args, machine)


def run_env(args):
    args = _resolve(args)
    machine = machine_info()
    ref = _run_reference(args)
    report = combined_report("env", args.quick, args.scenario, reference=ref,
                             env=_run_env(args))
    return _finish(report, args, machine)


def run_train(args):
    args = _resolve(args)
    machine = machine_info()
    ref = _run_reference(args)
    report = combined_report("train", args.quick, args.scenario, reference=ref,
                             train=_run_train(args))
    return _finish(report, args, machine)


def run_all(args):
    args = _resolve(args)
    machine = machine_info()
    start = time.perf_counter()
    ref = _run_reference(args)
    # Train first, so that the peak RSS it reports is not the env bench's at E = 4096.
    train_report = _run_train(args)
    env_report = _run_env(args)
    qp_report = bench_qp(args.batches, args.osqp_batches, args.osqp_tol, args.osqp_maxiter,
                         args.repeats, args.seed)
    report = combined_report("all", args.quick, args.scenario, reference=ref,
                             env=env_report, train=train_report, qp=qp_report)
    report["wall_s"] = time.perf_counter() - start
    return _finish(report, args, machine)


# --- entry point ---------------------------------------------------------------------

# name -> (help, add its arguments, run it)
SUBCOMMANDS: dict[str, tuple[str, Callable, Callable]] = {
    "qp": ("QP solvers side by side: QPs/s, compile time, flops per QP",
           add_qp_arguments, run_qp),
    "env": ("fixed-CBF (exact, osqp) and policy-driven rollouts: agent-steps/s vs E, and "
            "the ratio to the NumPy + cvxpy/Clarabel reference", add_env_arguments, run_env),
    "train": ("full PPO updates: agent-steps/s, compile time, profile (QP/GNN/env/PPO), "
              "memory, ratio to the reference", add_train_arguments, run_train),
    "reference": ("the NumPy + cvxpy/Clarabel reference loop alone, checked against env.step",
                  add_reference_arguments, run_reference),
    "all": ("reference, train, env and qp in one process, with the ratios (make bench)",
            add_all_arguments, run_all),
    "robot": ("one robot's command, call by call: p50/p99 latency of RobotController.act, "
              "its jitted core and the exported artifact, for 4, 16 and 64 neighbours",
              add_robot_arguments, run_robot),
    "scale": ("large teams: fixed-CBF and policy steps at N = 16 ... 4,096 with capped QPs "
              "(agent-steps/s, flops, temporaries, compile), E x N at constant N E, and one "
              "1,024-agent episode", add_scale_arguments, run_scale),
    "gates": ("the CI speed gates: cost-analysis figures vs tests/data/perf_baseline.json, "
              "compile counts; --update-baseline rewrites the baseline",
              add_gates_arguments, run_gates),
}


def build_parser() -> argparse.ArgumentParser:
    parser = Parser(prog="python -m jcbf.bench", description="jcbf benchmarks.")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND",
                                parser_class=Parser)
    for name, (help_text, add_arguments, run) in SUBCOMMANDS.items():
        p = sub.add_parser(name, help=help_text, description=help_text)
        add_arguments(p)
        p.set_defaults(run=run)
    return parser


@cli_main(flags=FLAGS)
def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return args.run(args)
