"""``python -m jcbf.sweep``: the best fixed CBF by grid search (paper, Sec. V).

::

    python -m jcbf.sweep (--scenario NAME | --scenario-file F) [--zeta-range 0.1 10] \
        [--eta-range 1 2] [--grid 10 10] [--seeds 20] [--first-seed 0] \
        [--solver exact|osqp] [--max-steps N] [--random-baseline] [--html] --out DIR \
        [--qp-rows KA,KO [--neighbour-backend dense|cells] [--cell-capacity C]]

writes, in DIR, what :mod:`jcbf.sweep.outputs` describes, plus ``config.json``; progress
goes to stderr, and one JSON line (best combination, timings, output paths) last on
stdout.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from jcbf.cli.common import (
    Parser,
    add_qp_rows_arguments,
    add_scenario_arguments,
    cli_main,
    controller_overrides_from_args,
    default_cap,
    scenario_from_args,
)
from jcbf.common.errors import InputError
from jcbf.common.files import check_writable, write_json
from jcbf.common.validate import check_int, seed_range
from jcbf.config import ETA_RANGE, SOLVERS, ZETA_RANGE, ControllerConfig, SolverConfig, to_jsonable
from jcbf.policies import RANDOM_CBF_PERIOD
from jcbf.scenarios import scenario_to_json
from jcbf.sweep import (
    COLLISION_TOLERANCE,
    DEFAULT_GRID,
    DEFAULT_SEEDS,
    GRID_ORDER,
    OUTPUT_FILES,
    RANDOM_FILE,
    RANK_CRITERIA,
    RANKS,
    VIEWER_FILE,
    check_rank,
    grid_axes,
    parameter_grid,
    run_random_baseline,
    run_sweep,
    summary_json,
    write_sweep,
)

# Library fields whose flag is not simply --field-name.
FLAGS = {"num_zeta": "--grid (zeta count)", "num_eta": "--grid (eta count)",
         "num_seeds": "--seeds"}


def build_parser() -> argparse.ArgumentParser:
    parser = Parser(
        prog="python -m jcbf.sweep",
        description="Grid-search the best fixed CBF (zeta, eta) over many seeds, in one "
                    "compiled call.",
    )
    add_scenario_arguments(parser)
    parser.add_argument("--zeta-range", type=float, nargs=2, metavar=("LO", "HI"),
                        default=list(ZETA_RANGE),
                        help="zeta range, geometric grid (LO > 0; default 0.1 10)")
    parser.add_argument("--eta-range", type=float, nargs=2, metavar=("LO", "HI"),
                        default=list(ETA_RANGE),
                        help="eta range, linear grid (LO >= 1; default 1 2)")
    parser.add_argument("--grid", type=int, nargs=2, metavar=("NZ", "NE"),
                        default=list(DEFAULT_GRID),
                        help="number of zeta and eta values (>= 1 each; 1 needs LO == HI; "
                             "default 10 10)")
    parser.add_argument("--seeds", type=int, default=DEFAULT_SEEDS,
                        help=f"number of seeds per combination (>= 1; default {DEFAULT_SEEDS})")
    parser.add_argument("--first-seed", type=int, default=0,
                        help="seeds are FIRST, FIRST + 1, ... (in [0, 2**32); default 0)")
    parser.add_argument("--solver", choices=SOLVERS, default="exact",
                        help="QP solver: exact (default) or osqp (jaxopt BoxOSQP reference)")
    parser.add_argument("--max-steps", type=int, default=None,
                        help="episode cap (>= 1; default: the scenario's)")
    add_qp_rows_arguments(parser)
    parser.add_argument("--random-baseline", action="store_true",
                        help="also play the random-CBF baseline (parameters redrawn every "
                             f"{RANDOM_CBF_PERIOD} steps) on the same seeds: "
                             f"{RANDOM_FILE}")
    parser.add_argument("--rank", choices=RANKS, default="collision-free",
                        help="how the best combination is chosen: collision-free (default: "
                             "among those none of whose episodes overlaps deeper than "
                             "--collision-tolerance, by episode success then SPL) or success "
                             "(among all, by episode success then SPL)")
    parser.add_argument("--collision-tolerance", type=float, default=COLLISION_TOLERANCE,
                        metavar="M", help="overlap depth (m) that still counts as collision-"
                        f"free (>= 0; default {COLLISION_TOLERANCE:g})")
    parser.add_argument("--html", action="store_true",
                        help=f"also write the best rollout's HTML viewer ({VIEWER_FILE})")
    parser.add_argument("--out", required=True, metavar="DIR", help="output folder")
    return parser


def _log(message: str) -> None:
    print(message, file=sys.stderr, flush=True)


@cli_main(flags=FLAGS)
def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    num_zeta, num_eta = args.grid
    zetas, etas = grid_axes(args.zeta_range, args.eta_range, num_zeta, num_eta)
    grid = parameter_grid(args.zeta_range, args.eta_range, num_zeta, num_eta)
    seeds = seed_range(args.first_seed, args.seeds)
    check_rank(args.rank, args.collision_tolerance)
    controller = controller_overrides_from_args(args)
    if args.max_steps is not None:
        check_int("max_steps", args.max_steps, 1)
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise InputError(f"--out '{out}' exists and is not a folder")
    check_writable(out / OUTPUT_FILES["sweep"], "sweep output (--out)")
    scenario = scenario_from_args(args)
    config = default_cap(ControllerConfig(solver=SolverConfig(name=args.solver), **controller),
                         scenario, args)
    paths = {name: out / fname for name, fname in OUTPUT_FILES.items()}

    # The resolved configuration first, so that even a crashed run says what it was.
    resolved = {
        "command": "python -m jcbf.sweep",
        "args": vars(args),
        "controller": to_jsonable(config),
        "scenario": scenario_to_json(scenario),
        "seeds": seeds,
        "zetas": zetas.tolist(),
        "etas": etas.tolist(),
        "grid_order": GRID_ORDER,
        "best_criterion": RANK_CRITERIA[args.rank],
    }
    write_json(paths["config"], resolved, "config file")

    result = run_sweep(scenario, grid, seeds, config, args.max_steps, log=_log)
    episodes = len(grid) * len(seeds)
    _log(f"done: {episodes} episodes, compile {result.compile_s:.1f} s, "
         f"run {result.run_s:.1f} s")
    entries, best = write_sweep(result, out, scenario_name=scenario.name, zetas=zetas,
                                etas=etas, zeta_range=args.zeta_range,
                                eta_range=args.eta_range, solver=args.solver,
                                html=args.html, rank=args.rank,
                                tolerance=args.collision_tolerance)
    if best is None:
        _log(f"no combination is collision-free (tolerance {args.collision_tolerance:g} m): "
             "best.json says so; --rank success ranks them all")
    chosen = None if best is None else entries[best]
    printed = {
        "rank": args.rank,
        "best": None if chosen is None else {
            k: chosen[k] for k in ("index", "zeta", "eta", "cbf_params")},
        "best_episode_success": None if chosen is None else chosen["mean"]["episode_success"],
        "best_spl": None if chosen is None else chosen["mean"]["spl"],
        "compile_s": round(result.compile_s, 3),
        "run_s": round(result.run_s, 3),
        "episodes": episodes,
        "outputs": {name: str(path) for name, path in paths.items()},
    }
    if best is None:  # nothing to play back
        printed["outputs"].pop("best_rollout")
    elif args.html:
        printed["outputs"]["best_viewer"] = str(out / VIEWER_FILE)
    if args.random_baseline:
        rand = run_random_baseline(scenario, seeds, config, args.max_steps, log=_log)
        random_path = out / RANDOM_FILE
        write_json(random_path, {
            "scenario": scenario.name,
            "seeds": seeds,
            "solver": args.solver,
            "max_steps": result.num_steps,
            "period": rand.period,
            "policy_key": "jax.random.fold_in(jax.random.PRNGKey(seed), 1)",
            "zeta_range": list(ZETA_RANGE),
            "eta_range": list(ETA_RANGE),
            "compile_s": rand.compile_s,
            "run_s": rand.run_s,
            "episodes": len(seeds),
            **summary_json(rand.metrics),
        }, "random-baseline file")
        printed["outputs"]["random"] = str(random_path)
        printed["random_compile_s"] = round(rand.compile_s, 3)
        printed["random_run_s"] = round(rand.run_s, 3)
    print(json.dumps(printed, sort_keys=True))
    return 0
