"""Ablation of the trainer's learning levers (issue 12): one change at a time from a base
configuration, several training seeds each, scored on held-out layouts.

    python experiments/ablation.py [--scenarios narrow_passage,poc] [--rows all]
        [--train-seeds 0,1,2] [--updates 40] [--test-seeds 20] [--out results/ablation]
        [--quick]

Rows (each differs from ``base`` in one field):

* ``base``: the team objective, truncation bootstrap, E = 1,024 x T = 8, collision
  penalty 5, the velocity neighbour model;
* ``individual``: each agent's own return and critic;
* ``cut``: returns cut at the time cap (no bootstrap);
* ``e64``: E = 64 x T = 128, the same env-steps per update;
* ``penalty0``: the paper's reward (no collision penalty);
* ``reciprocal``: the reciprocal neighbour model;
* ``untrained`` (a reference): the base's network as initialised, before any update.

Every row trains ``--updates`` updates of 8,192 env-steps, so rows compare at an equal
env-step budget (and, since the two shapes take about the same time per update on 2 CPU
cores, at about equal wall-clock). Each trained policy is played deterministically on
*test* seeds 0..S-1, layouts the trainer never drew (training draws its layouts from its
own PRNG stream), and on *validation* seeds 1000..1000+S-1. Choices between rows (the
defaults of ``make train``) are made on the validation seeds and the training curves;
the test seeds only report.

Writes in OUT: ``<scenario>/<row>/seed<k>/`` (a run folder: config.json, metrics.csv,
checkpoints, learning_curve.png; ``test/`` and ``validation/`` eval folders),
``results.json`` (every run's metrics, env-steps and wall-clock) and ``table.md`` (mean
+- std across training seeds). Runs already complete are reused, so an interrupted
ablation continues where it stopped.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import math
import sys
import time
from pathlib import Path
from types import SimpleNamespace

import jax
import numpy as np

from jcbf.cli.common import Parser, cli_main
from jcbf.common.errors import InputError
from jcbf.common.files import write_json, write_text
from jcbf.common.validate import check_int, check_seed
from jcbf.config import PPOConfig, TrainConfig, to_jsonable
from jcbf.evaluate import EVAL_FILE, evaluate_and_write
from jcbf.model import env
from jcbf.paper.runs import train_or_load
from jcbf.runs import METRICS_FILE
from jcbf.scenarios import NAMED_SCENARIOS, get_scenario
from jcbf.train.runner import build_runner

TEST_FIRST_SEED = 0
VALIDATION_FIRST_SEED = 1000
SPLITS = {"test": TEST_FIRST_SEED, "validation": VALIDATION_FIRST_SEED}
BASE_PPO = {"objective": "team", "bootstrap_truncation": True, "num_envs": 1024,
            "num_steps": 8}
# row -> (what it changes, PPOConfig fields, ControllerConfig fields)
ROWS: dict[str, tuple[str, dict, dict]] = {
    "base": ("team, bootstrap, E=1024 x T=8, penalty 5, velocity", {}, {}),
    "individual": ("individual objective", {"objective": "individual"}, {}),
    "cut": ("no truncation bootstrap", {"bootstrap_truncation": False}, {}),
    "e64": ("E=64 x T=128", {"num_envs": 64, "num_steps": 128}, {}),
    "penalty0": ("collision penalty 0", {}, {"collision_penalty": 0.0}),
    "reciprocal": ("reciprocal neighbour model", {}, {"neighbour_model": "reciprocal"}),
}
# A reference, not a lever: the base's network as initialised (no update), i.e. a nearly
# fixed CBF at theta ~ (1, 1, 1.5, 1.5); 0 env-steps, 0 minutes.
UNTRAINED = "untrained"
ALL_ROWS = [UNTRAINED, *ROWS]
# table column -> (eval metric, format)
COLUMNS = {"episode success": ("episode_success", "{:.2f}"),
           "agents reaching": ("success", "{:.2f}"),
           "SPL": ("spl", "{:.2f}"),
           "PCTSpeed": ("pct_speed", "{:.2f}"),
           "collisions >1 mm / episode": ("deep_collisions", "{:.2f}")}
QUICK = {"updates": 2, "test_seeds": 2, "num_envs_scale": 64, "max_steps": 20}


def row_config(scenario: str, row: str, seed: int, updates: int,
               quick: bool = False) -> TrainConfig:
    """The TrainConfig of one ablation run: jcbf.train's defaults, the base's PPO fields,
    then the row's change."""
    _, ppo_change, controller_change = ROWS[row]
    ppo = {**BASE_PPO, **ppo_change}
    if quick:  # a smoke test: same fields, tiny shapes
        ppo["num_envs"] = max(1, ppo["num_envs"] // QUICK["num_envs_scale"])
        ppo["num_steps"] = 8
    base = TrainConfig()
    ppo_config = dataclasses.replace(PPOConfig(), **ppo)
    controller = dataclasses.replace(base.controller, **controller_change)
    return dataclasses.replace(base, scenario=scenario, scenario_file=None, seed=seed,
                               updates=updates, eval_episodes=0, ppo=ppo_config,
                               controller=controller)


def metric_rows(run_dir: Path) -> list[dict]:
    """The rows of a run's metrics.csv (one per update)."""
    with open(run_dir / METRICS_FILE, newline="") as f:
        return list(csv.DictReader(f))


def train_seconds(rows: list[dict]) -> float:
    """Wall-clock of the updates (metrics.csv's update_s; compilation excluded)."""
    return float(sum(float(r["update_s"]) for r in rows))


def evaluate_run(trained, scenario, seeds: list[int], out_dir: Path,
                 max_steps: int | None) -> dict:
    """eval.json of the trained policy on `seeds` (reused when already written)."""
    path = out_dir / EVAL_FILE
    if path.exists():
        return json.loads(path.read_text())
    params = env.make_env_params(scenario, trained.controller, max_steps=max_steps)
    return evaluate_and_write(trained.net_params, trained.policy, params, seeds, out_dir,
                              meta={"run": str(trained.run_dir)}, figures=1)


def one_run(scenario_name: str, row: str, seed: int, args, out: Path) -> dict:
    config = row_config(scenario_name, "base" if row == UNTRAINED else row, seed,
                        args.updates, args.quick)
    scenario = get_scenario(scenario_name)
    run_dir = out / scenario_name / row / f"seed{seed}"
    t0 = time.perf_counter()
    if row == UNTRAINED:
        params = env.make_env_params(scenario, config.controller)
        net_params = jax.device_get(build_runner(config, params).net_params)
        # What evaluate_run reads of a trained policy (jcbf.paper.TrainedPolicy).
        policy = SimpleNamespace(run_dir=run_dir, net_params=net_params,
                                 controller=config.controller, policy=config.policy)
        return {"scenario": scenario_name, "row": row, "seed": seed, "env_steps": 0,
                "train_minutes": 0.0, "call_seconds": time.perf_counter() - t0,
                "source": "initialised",
                **{split: evaluate_split(policy, scenario, first, run_dir / split, args)
                   for split, first in SPLITS.items()},
                "final_training_episode_success": None}
    trained = train_or_load(config, scenario, run_dir, progress=not args.no_progress)
    wall = time.perf_counter() - t0
    results = {split: evaluate_split(trained, scenario, first, run_dir / split, args)
               for split, first in SPLITS.items()}
    rows = metric_rows(run_dir)
    return {"scenario": scenario_name, "row": row, "seed": seed,
            "env_steps": config.updates * config.ppo.num_envs * config.ppo.num_steps,
            "train_minutes": train_seconds(rows) / 60.0,
            "call_seconds": wall, "source": trained.source, **results,
            "final_training_episode_success": final_training_success(rows)}


def evaluate_split(policy, scenario, first: int, out_dir: Path, args) -> dict:
    """{metric: mean over the split's episodes} of the policy on seeds first..first+S-1."""
    seeds = list(range(first, first + args.test_seeds))
    max_steps = QUICK["max_steps"] if args.quick else None
    evaluation = evaluate_run(policy, scenario, seeds, out_dir, max_steps)
    return {k: evaluation["metrics"][k]["mean"] for k in evaluation["metrics"]}


def final_training_success(rows: list[dict]) -> float | None:
    """Mean in-training episode success over the last quarter of updates (NaN-free)."""
    tail = [float(r["episode_success"]) for r in rows[-max(1, len(rows) // 4):]]
    tail = [x for x in tail if math.isfinite(x)]
    return float(np.mean(tail)) if tail else None


def mean_std(values: list[float]) -> str:
    arr = np.asarray(values, float)
    return f"{arr.mean():.2f} ± {arr.std(ddof=1) if len(arr) > 1 else 0.0:.2f}"


def table(runs: list[dict], split: str) -> str:
    """Markdown: one line per (scenario, row), mean +- std across training seeds."""
    header = ["scenario", "row", "seeds"] + list(COLUMNS) + ["train minutes"]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for scenario in dict.fromkeys(r["scenario"] for r in runs):
        for row in ALL_ROWS:
            group = [r for r in runs if r["scenario"] == scenario and r["row"] == row]
            if not group:
                continue
            cells = [scenario, f"{row} ({ROWS[row][0]})" if row == "base" else row,
                     str(len(group))]
            for metric, _ in COLUMNS.values():
                cells.append(mean_std([r[split][metric] for r in group]))
            cells.append(mean_std([r["train_minutes"] for r in group]))
            lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def parse_list(text: str, flag: str) -> list[str]:
    items = [x.strip() for x in text.split(",") if x.strip()]
    if not items:
        raise InputError(f"{flag}: empty list")
    return items


@cli_main
def main(argv: list[str] | None = None) -> int:
    parser = Parser(prog="python experiments/ablation.py", description=__doc__.split("\n\n")[0])
    parser.add_argument("--scenarios", default="narrow_passage,poc")
    parser.add_argument("--rows", default="all", help=f"comma list of {', '.join(ROWS)}")
    parser.add_argument("--train-seeds", default="0,1,2")
    parser.add_argument("--updates", type=int, default=40)
    parser.add_argument("--test-seeds", type=int, default=20,
                        help="episodes per split (test 0..S-1, validation 1000..)")
    parser.add_argument("--out", default="results/ablation")
    parser.add_argument("--quick", action="store_true", help="smoke test: tiny shapes")
    parser.add_argument("--no-progress", action="store_true")
    args = parser.parse_args(argv)
    if args.quick:
        args.updates, args.test_seeds = QUICK["updates"], QUICK["test_seeds"]
    check_int("--updates", args.updates, 1)
    check_int("--test-seeds", args.test_seeds, 1)
    scenarios = parse_list(args.scenarios, "--scenarios")
    for name in scenarios:
        if name not in NAMED_SCENARIOS:
            raise InputError(f"--scenarios: unknown scenario {name!r} (named scenarios: "
                             f"{', '.join(NAMED_SCENARIOS)})")
    rows = list(ALL_ROWS) if args.rows == "all" else parse_list(args.rows, "--rows")
    for row in rows:
        if row not in ALL_ROWS:
            raise InputError(f"--rows: unknown row {row!r} (rows: {', '.join(ALL_ROWS)})")
    seeds = []
    for text in parse_list(args.train_seeds, "--train-seeds"):
        try:
            seed = int(text)
        except ValueError:
            raise InputError(f"--train-seeds: {text!r} is not an integer") from None
        seeds.append(check_seed("--train-seeds", seed))
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    results_path = out / "results.json"
    previous = json.loads(results_path.read_text())["runs"] if results_path.exists() else []
    runs = {(r["scenario"], r["row"], r["seed"]): r for r in previous}
    for scenario in scenarios:
        for row in rows:
            for seed in seeds:
                print(f"[ablation] {scenario} {row} seed {seed}", file=sys.stderr, flush=True)
                runs[(scenario, row, seed)] = one_run(scenario, row, seed, args, out)
                ordered = sorted(runs.values(), key=lambda r: (
                    r["scenario"], ALL_ROWS.index(r["row"]), r["seed"]))
                write_json(results_path, {
                    "devices": [str(d) for d in jax.devices()],
                    "base": to_jsonable(row_config(scenario, "base", 0, args.updates,
                                                   args.quick)),
                    "rows": {UNTRAINED: "the base's network before training",
                             **{k: v[0] for k, v in ROWS.items()}}, "runs": ordered},
                    "results.json")
                write_text(out / "table.md", "## Test seeds (0..S-1)\n\n"
                           + table(ordered, "test") + "\n## Validation seeds (1000..)\n\n"
                           + table(ordered, "validation"), "table.md")
    print((out / "table.md").read_text())
    return 0


if __name__ == "__main__":
    sys.exit(main())
