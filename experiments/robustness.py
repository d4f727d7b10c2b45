"""Robustness to what robots sense (issue 15): success, collisions deeper than 1 mm and the
minimum clearance of the online CBF, the best fixed CBF and the reciprocal model, against
sensing noise, delay and dropped messages, and whether a safety margin removes them.

    python experiments/robustness.py [--scenarios generalization,narrow_passage]
        [--online SCENARIO=RUN_DIR ...] [--seeds 20] [--search-first-seed 1000]
        [--out results/robustness] [--quick]

Methods, per scenario:

* ``online``: the trained online CBF, mean action, every training seed of RUN_DIR (a run
  folder, or a folder of ``seed<k>`` run folders, as experiments/feasibility.py and
  generalization.py write them; default ``results/feasibility/<scenario>/run``, and
  ``results/generalization/run`` for generalization); tables give the mean ± std across
  training seeds;
* ``best_fixed``: the best collision-free fixed CBF of the 10 x 10 grid, searched with
  perfect sensing on the search seeds 1000..;
* ``reciprocal``: the same search under the reciprocal neighbour model (no velocity
  prediction, half the barrier decrease per agent).

Every method plays the test seeds 0..S-1 at every perception level (:data:`LEVELS`) in
one compiled program (jcbf.rollout.compiled_perception_episodes). The perception models
act on what each robot senses, never on the true state: Gaussian noise on neighbour and
obstacle positions (and on velocities), a delay of k steps on neighbours' information,
messages dropped with probability q (the velocity is unknown and predicted as 0), and a
margin (0.05 or 0.1 m) added to the robot's own radius in its CBF rows, the usual remedy,
alone and at several levels of each model. Collisions are
judged on the true state and radii.

Writes in OUT: results.json (every method x level: mean, std and per-episode values),
table.md, and <scenario>.png (one column per perception model, rows success, collisions
> 1 mm per episode and min clearance against the level).
"""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path

import numpy as np

from jcbf import paper as ex
from jcbf import sweep
from jcbf.cli.common import Parser, cli_main
from jcbf.common.errors import InputError
from jcbf.common.files import write_json, write_text
from jcbf.common.validate import check_int
from jcbf.config import ControllerConfig, PerceptionConfig
from jcbf.model import env, perception
from jcbf.plot.style import new_figure, save_png
from jcbf.policies import FixedCBF, OnlineCBF
from jcbf.scenarios import NAMED_SCENARIOS, get_scenario, scenario_list

SCENARIOS = ("generalization", "narrow_passage")
DEFAULT_RUNS = {"generalization": "results/generalization/run"}
# (model, level value, config). The first is perfect sensing; the "+ margin" rows add a
# margin (m) to the robot's own radius at a level of that model; "margin" alone is the
# margin's own cost with perfect sensing.
NOISE = (0.01, 0.03, 0.1)
VELOCITY_NOISE = (0.05, 0.15, 0.5)
DELAY = (1, 3, 10)
DROP = (0.25, 0.5, 1.0)
MARGINS = (0.05, 0.1)
LEVELS: tuple[tuple[str, float, PerceptionConfig], ...] = (
    ("perfect", 0.0, PerceptionConfig()),
    *(("position noise (m)", v, PerceptionConfig(position_noise=v)) for v in NOISE),
    *(("velocity noise (m/s)", v, PerceptionConfig(velocity_noise=v)) for v in VELOCITY_NOISE),
    *(("delay (steps)", v, PerceptionConfig(delay=v)) for v in DELAY),
    *(("dropped messages (p)", v, PerceptionConfig(drop=v)) for v in DROP),
    *(("margin (m)", m, PerceptionConfig(margin=m)) for m in MARGINS),
    ("position noise (m) + margin", 0.01, PerceptionConfig(position_noise=0.01, margin=0.05)),
    ("position noise (m) + margin", 0.03, PerceptionConfig(position_noise=0.03, margin=0.1)),
    ("position noise (m) + margin", 0.1, PerceptionConfig(position_noise=0.1, margin=0.1)),
    ("velocity noise (m/s) + margin", 0.5, PerceptionConfig(velocity_noise=0.5, margin=0.1)),
    ("delay (steps) + margin", 3, PerceptionConfig(delay=3, margin=0.05)),
    ("delay (steps) + margin", 10, PerceptionConfig(delay=10, margin=0.1)),
    ("dropped messages (p) + margin", 1.0, PerceptionConfig(drop=1.0, margin=0.1)),
)
MODELS = ("position noise (m)", "velocity noise (m/s)", "delay (steps)",
          "dropped messages (p)")
METRICS = ("episode_success", "deep_collisions", "min_clearance")
LABELS = {"online": "online CBF", "best_fixed": "best fixed CBF",
          "reciprocal": "reciprocal model"}
QUICK = {"seeds": 2, "grid": (2, 2), "max_steps": 20}


def level_name(model: str, value: float, config: PerceptionConfig) -> str:
    if model == "perfect":
        return model
    base, plus, _ = model.partition(" + margin")
    return f"{base} = {value:g}" + (f", + {config.margin:g} m margin" if plus else "")


def run_dirs(path: Path) -> list[Path]:
    """A run folder, or the seed<k> run folders of a learned row."""
    return ex.seed_run_dirs(path, "--online")


def play(policy, params, seeds, levels) -> dict[str, np.ndarray]:
    """metric -> [L, S] of one policy at every level."""
    return ex.perception_metrics(policy, params, seeds, levels)


def best_fixed(scenario, controller: ControllerConfig, search_seeds, grid, max_steps):
    """The best collision-free fixed CBF (zeta_a, zeta_o, eta_a, eta_o) on the search seeds,
    or None."""
    result, by_rank = ex.fixed.search_grid(scenario, grid, search_seeds, controller, max_steps)
    index = by_rank["collision-free"]
    return None if index is None else result.grid[index]


def summarise(per_policy: list[dict[str, np.ndarray]]) -> list[dict]:
    """Per level: for each metric the mean ± std across policies (training seeds) of the
    per-policy episode means (:func:`jcbf.paper.level_summary`), and every episode (of
    the first policy)."""
    out = []
    for k in range(len(LEVELS)):
        entry = ex.level_summary(per_policy, k, METRICS)
        for m in METRICS:
            entry[m]["per_episode"] = per_policy[0][m][k].tolist()
        out.append(entry)
    return out


def one_scenario(name: str, online_dir: Path | None, test_seeds, search_seeds, grid,
                 max_steps) -> dict:
    scenario = get_scenario(name)
    levels = perception.stack_levels([c for _, _, c in LEVELS])
    methods = {}
    policies = [ex.load_run(d) for d in run_dirs(online_dir)] if online_dir else []
    controller = policies[0].controller if policies else ControllerConfig()
    params = env.make_env_params(scenario, controller, max_steps=max_steps)
    if policies:
        ex.log(f"{name}: online CBF, {len(policies)} training seeds x {len(LEVELS)} levels")
        methods["online"] = {"runs": [str(p.run_dir) for p in policies], "levels": summarise([
            play(OnlineCBF(net_params=p.net_params, env_params=params, config=p.policy),
                 params, test_seeds, levels) for p in policies])}
    for method, model in (("best_fixed", "velocity"), ("reciprocal", "reciprocal")):
        config = dataclasses.replace(controller, neighbour_model=model)
        theta = best_fixed(scenario, config, search_seeds, grid, max_steps)
        if theta is None:
            methods[method] = {"cbf_params": None, "levels": None}
            continue
        p = env.make_env_params(scenario, config, max_steps=max_steps)
        ex.log(f"{name}: {method} {ex.format_cbf_params(theta)} x {len(LEVELS)} levels")
        methods[method] = {"cbf_params": [float(v) for v in theta], "levels": summarise(
            [play(FixedCBF(np.asarray(theta, np.float32)), p, test_seeds, levels)])}
    return methods


def table(results: dict) -> str:
    lines = []
    for name, methods in results["scenarios"].items():
        header = ["perception", *(f"{LABELS[m]}: {c}" for m in methods
                                  for c in ("success", "coll. > 1 mm", "min clear. (m)"))]
        lines += [f"### `{name}`\n", "| " + " | ".join(header) + " |",
                  "|" + "---|" * len(header)]
        for k, (model, value, config) in enumerate(LEVELS):
            cells = [level_name(model, value, config)]
            for entry in methods.values():
                if entry["levels"] is None:
                    cells += ["-"] * 3
                    continue
                level = entry["levels"][k]
                for m, fmt in zip(METRICS, ("{:.2f}", "{:.2f}", "{:.3f}"), strict=True):
                    cell = fmt.format(level[m]["mean"])
                    if len(entry.get("runs", [])) > 1:
                        cell += " ± " + fmt.format(level[m]["std"])
                    cells.append(cell)
            lines.append("| " + " | ".join(cells) + " |")
        lines.append("")
    return "\n".join(lines)


def plot(name: str, methods: dict, out: Path) -> Path:
    fig = new_figure((12.0, 7.5))
    axes = fig.subplots(len(METRICS), len(MODELS), squeeze=False)
    titles = {"episode_success": "episode success", "deep_collisions": "collisions > 1 mm",
              "min_clearance": "min clearance (m)"}
    for col, model in enumerate(MODELS):
        index = [0] + [k for k, (m, _, _) in enumerate(LEVELS) if m == model]
        xs = [0.0] + [LEVELS[k][1] for k in index[1:]]
        margin_ks = [k for k, (m, _, _) in enumerate(LEVELS) if m == f"{model} + margin"]
        for row, metric in enumerate(METRICS):
            ax = axes[row, col]
            for c, (method, entry) in enumerate(methods.items()):
                if entry["levels"] is None:
                    continue
                ys = [entry["levels"][k][metric]["mean"] for k in index]
                ax.plot(xs, ys, marker="o", ms=3, color=f"C{c}", label=LABELS[method])
                if margin_ks:
                    ax.plot([LEVELS[k][1] for k in margin_ks],
                            [entry["levels"][k][metric]["mean"] for k in margin_ks],
                            marker="*", ms=9, ls="none", color=f"C{c}")
            if row == 0:
                ax.set_title(model, fontsize=9)
            if col == 0:
                ax.set_ylabel(titles[metric])
            if row == len(METRICS) - 1:
                ax.set_xlabel("level (stars: with a margin, table.md)", fontsize=8)
    axes[0, 0].legend(fontsize=7)
    fig.suptitle(f"{name}: perception robustness, test seeds", fontsize=10)
    return save_png(fig, out)


@cli_main
def main(argv: list[str] | None = None) -> int:
    parser = Parser(prog="python experiments/robustness.py",
                    description=__doc__.split("\n\n")[0])
    parser.add_argument("--scenarios", default=",".join(SCENARIOS))
    parser.add_argument("--online", action="append", default=[], metavar="SCENARIO=RUN_DIR",
                        help="the trained runs of a scenario (default "
                             "results/feasibility/<scenario>/run; results/generalization/"
                             "run for generalization); NONE to leave the online CBF out")
    parser.add_argument("--seeds", type=int, default=20,
                        help="test seeds 0..S-1 and search seeds 1000.. (default 20)")
    parser.add_argument("--search-first-seed", type=int, default=ex.SEARCH_FIRST_SEED)
    parser.add_argument("--out", default="results/robustness")
    parser.add_argument("--quick", action="store_true",
                        help="smoke test: 2 seeds, a 2 x 2 grid, 20-step episodes")
    args = parser.parse_args(argv)
    names = scenario_list(args.scenarios)
    for name in names:
        if name not in NAMED_SCENARIOS:
            raise InputError(f"--scenarios: unknown scenario {name!r}")
    runs = {n: Path(DEFAULT_RUNS.get(n, f"results/feasibility/{n}/run")) for n in names}
    for item in args.online:
        name, sep, path = item.partition("=")
        if not sep or name not in runs:
            raise InputError(f"--online: expected SCENARIO=RUN_DIR with SCENARIO one of "
                             f"{', '.join(names)}, got {item!r}")
        runs[name] = None if path == "NONE" else Path(path)
    for path in runs.values():
        if path is not None:
            run_dirs(path)  # refuse a missing run before any work
    seeds = QUICK["seeds"] if args.quick else check_int("--seeds", args.seeds, 1)
    test_seeds, search_seeds = ex.split_seeds(seeds, search_first=args.search_first_seed)[::-1]
    grid = QUICK["grid"] if args.quick else sweep.DEFAULT_GRID
    max_steps = QUICK["max_steps"] if args.quick else None
    results = {"test_seeds": test_seeds, "search_seeds": search_seeds,
               "levels": [{"model": m, "value": v, "config": dataclasses.asdict(c)}
                          for m, v, c in LEVELS],
               "scenarios": {}}
    out = Path(args.out)
    for name in names:
        results["scenarios"][name] = one_scenario(name, runs[name], test_seeds, search_seeds,
                                                  grid, max_steps)
        plot(name, results["scenarios"][name], out / f"{name}.png")
        write_json(out / "results.json", results, "results.json")
        write_text(out / "table.md", table(results), "table.md")
        write_text(out / "summary.md", "## Robustness to sensing (issue 15)\n\nTest seeds "
                   f"{test_seeds[0]}..{test_seeds[-1]}; online CBF: mean ± std across its "
                   "training seeds; plots: `<scenario>.png`.\n\n" + table(results),
                   "summary")
    print(table(results))
    return 0


if __name__ == "__main__":
    sys.exit(main())
