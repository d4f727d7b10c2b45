"""``python -m jcbf.baselines.orca``: the ORCA baseline (:mod:`jcbf.baselines.orca`) on any
scenario, written like ``jcbf.evaluate``'s output.

::

    python -m jcbf.baselines.orca (--scenario NAME | --scenario-file F) \
        [--episodes 20] [--first-seed 0] [--time-horizon 0.5] \
        [--obstacle-time-horizon 0.5] [--neighbour-dist 2.0] [--max-neighbours 10] \
        [--noise 0.01] [--polygon-sides 16] [--figures 3] [--html] --out DIR

DIR receives eval.json (every metric and failure cause, mean and std, and per episode) and
one DESIGN-4 rollout file per episode (``controller = "orca"``, CBF parameters NaN).
Without the optional extra pyrvo the command exits 2 with a line saying how to install it.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from pathlib import Path

from jcbf import evaluate
from jcbf.baselines import orca
from jcbf.cli.common import Parser, add_scenario_arguments, cli_main, scenario_from_args
from jcbf.common.errors import InputError
from jcbf.common.files import check_writable
from jcbf.common.validate import check_int, seed_range
from jcbf.model import env

# ORCAConfig field -> flag
FLAGS = {f.name: "--" + f.name.replace("_", "-") for f in dataclasses.fields(orca.ORCAConfig)}


def build_parser() -> argparse.ArgumentParser:
    parser = Parser(prog="python -m jcbf.baselines.orca",
                    description="ORCA (RVO2) on a jcbf scenario, scored by jcbf's metrics.")
    add_scenario_arguments(parser)
    parser.add_argument("--episodes", type=int, default=20, help="episodes (>= 1)")
    parser.add_argument("--first-seed", type=int, default=0, help="seed of the first episode")
    default = orca.ORCAConfig()
    for field in dataclasses.fields(orca.ORCAConfig):
        kind = int if isinstance(getattr(default, field.name), int) else float
        parser.add_argument(FLAGS[field.name], type=kind, default=getattr(default, field.name),
                            help=f"ORCA's {field.name} (default {getattr(default, field.name)})")
    parser.add_argument("--figures", type=int, default=3, help="episodes to draw (>= 0)")
    parser.add_argument("--html", action="store_true", help="also write each episode's viewer")
    parser.add_argument("--out", required=True, metavar="DIR", help="output folder")
    return parser


@cli_main(flags=FLAGS)
def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    seeds = seed_range(args.first_seed, args.episodes, count_field="episodes")
    check_int("figures", args.figures, 0)
    config = orca.ORCAConfig(**{f.name: getattr(args, f.name)
                                for f in dataclasses.fields(orca.ORCAConfig)})
    if not orca.available():
        raise InputError(orca.INSTALL_HINT)
    scenario = scenario_from_args(args)
    out_dir = Path(args.out)
    check_writable(out_dir / evaluate.EVAL_FILE, "output folder")
    params = env.make_env_params(scenario)
    start = time.perf_counter()
    trajs, per_episode = orca.orca_episodes(params, seeds, config)
    wall_s = time.perf_counter() - start
    result = evaluate.write_evaluation(
        trajs, per_episode, params, seeds, out_dir,
        meta={"controller": orca.CONTROLLER, "scenario": scenario.name,
              "orca": dataclasses.asdict(config)},
        figures=args.figures, wall_s=wall_s, html=args.html,
        record_keys={"controller": orca.CONTROLLER})
    summary = evaluate.headline_means(result["metrics"])
    summary.update(out=str(out_dir), episodes=args.episodes, controller=orca.CONTROLLER,
                   wall_s=result["wall_s"])
    print(json.dumps(summary, sort_keys=True))
    return 0
