"""Trained on 8 agents, tested on 1,024 (issue 14): the GCBF+-style transfer table.

    python experiments/transfer.py [--out results/transfer] [--updates 50]
        [--train-seeds 0,1,2] [--sizes 8,32,128,512,1024] [--seeds 20]
        [--aggregations sum,mean] [--neighbour-models velocity[,reciprocal]] [--keep-rows]
        [--runs NAME=DIR ...] [--quick]

* **Training**: 8 agents and 1 obstacle in the 4 m x 4 m arena of
  ``random(agents=8,obstacles=1,seed=1000,goal_distance=4,perturb=1)`` (the layout seed is
  in the search range, never a test seed; every episode re-draws starts and goals within
  1 m of the base), PPO as ``python -m jcbf.train`` runs it, all rows (8 agents: the cap
  covers everyone), once per training seed and per aggregation (sum, the paper's, and
  mean), and per agent-row model (``--neighbour-models``: DESIGN's velocity prediction,
  or the reciprocal rows, each agent taking half of a pair's barrier decrease, which
  docs/safety.md proves pairwise safe). Runs land in ``OUT/runs/<aggregation>/seed<k>``
  (``<aggregation>_reciprocal`` for the reciprocal rows) and are reused when present.
* **Baselines**: the best collision-free fixed CBF of the 10 x 10 grid, searched on the
  training distribution (8 agents, search seeds 1000..), with DESIGN's velocity model and
  with the reciprocal model (no velocity prediction, half the barrier decrease each).
* **Test**: held-out layouts ``random_scenario(N, max(1, N / 8), seed, goal_distance=4)``
  for seeds 0..S-1 at every N (same density, 0.5 agents/m^2, and trip lengths), every QP
  capped at K_a = 8, K_o = 4 rows from a cell-list table (:mod:`jcbf.model.tables`), one
  episode of up to 500 steps each (:func:`jcbf.rollout.team.team_rollout`).

* **Runs trained elsewhere** (``--runs NAME=DIR``, once per training seed): one more
  learned row of the given run folders, each at its last checkpoint, with the
  controller and policy outputs it was trained with (e.g. ppo_stability's steering head
  on the reciprocal rows, trained on the same 8-agent layout by name).

Columns: reach rate (agents at their goal at the end), safety rate (agents that never
overlap anything by more than 1 mm), deep-collision agent-steps, and the shares of
agent-steps whose table was truncated or whose solve was uncertified (a dropped row
violated at u*). Learned rows: mean ± std across training seeds of the per-seed means;
fixed rows: mean ± std across the test layouts.

Writes in OUT: results.json (every episode), table.md and transfer.png.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from jcbf import paper as ex
from jcbf import sweep
from jcbf.cli.common import Parser, cli_main
from jcbf.common.errors import InputError
from jcbf.common.files import write_json, write_text
from jcbf.common.validate import check_int
from jcbf.config import ControllerConfig, PolicyConfig, PPOConfig, TrainConfig
from jcbf.model import env
from jcbf.plot.style import new_figure, save_png
from jcbf.policies import FixedCBF, OnlineCBF
from jcbf.rollout.team import team_metrics, team_rollout
from jcbf.scenarios import get_scenario, random_scenario, random_scenario_name

TRAIN_AGENTS = 8
TRAIN_LAYOUT_SEED = 1000
GOAL_DISTANCE = 4.0  # m
TRAIN_PERTURB = 1.0  # m
ROWS = (8, 4)  # K_a, K_o of the test QPs
SIZES = (8, 32, 128, 512, 1024)
AGGREGATIONS = ("sum", "mean")
METRICS = ("reach_rate", "safety_rate", "deep_collision_steps", "truncated_rate",
           "uncertified_rate", "unsolved_rate", "unchecked_rate", "overflow_steps",
           "min_clearance", "length")
QUICK = {"updates": 2, "sizes": (8, 16), "seeds": 2, "grid": (2, 2), "max_steps": 20,
         "train_seeds": (0,), "ppo": PPOConfig(num_envs=16, num_steps=8, epochs=1,
                                               minibatches=2)}


def obstacles_for(num_agents: int) -> int:
    return max(1, num_agents // 8)


def train_scenario():
    return get_scenario(random_scenario_name(TRAIN_AGENTS, obstacles_for(TRAIN_AGENTS),
                                             TRAIN_LAYOUT_SEED, goal_distance=GOAL_DISTANCE,
                                             perturb=TRAIN_PERTURB))


def test_params(num_agents: int, seed: int, controller: ControllerConfig, max_steps=None):
    scenario = random_scenario(num_agents, obstacles_for(num_agents), seed,
                               goal_distance=GOAL_DISTANCE)
    config = ControllerConfig(**{**controller.__dict__, "qp_agent_rows": ROWS[0],
                                 "qp_obstacle_rows": ROWS[1], "neighbour_backend": "cells",
                                 "collision_penalty": 0.0})
    return env.make_env_params(scenario, config, max_steps=max_steps)


def play(make_policy, controller: ControllerConfig, sizes, seeds, max_steps, policy_args):
    """N -> metric -> [S] episodes of the policy built by make_policy(params, *args)."""
    out = {}
    for n in sizes:
        run = jax.jit(lambda p, *a: team_metrics(team_rollout(jax.random.PRNGKey(0), p,
                                                              make_policy(p, *a))))
        per = {k: [] for k in METRICS}
        start = time.perf_counter()
        for seed in seeds:
            m = jax.device_get(run(test_params(n, seed, controller, max_steps), *policy_args))
            for k in METRICS:
                per[k].append(float(m[k]))
        ex.log(f"  N = {n}: {len(seeds)} layouts in {time.perf_counter() - start:.0f} s, "
               f"reach {np.mean(per['reach_rate']):.3f}, "
               f"safety {np.mean(per['safety_rate']):.3f}")
        out[n] = per
    return out


def fixed_row(controller: ControllerConfig, grid, search_seeds, sizes, test_seeds,
              max_steps):
    result, by_rank = ex.fixed.search_grid(train_scenario(), grid, search_seeds, controller,
                                           max_steps)
    index = by_rank["collision-free"]
    if index is None:
        ex.log("  no collision-free fixed CBF on the search seeds")
        return {"cbf_params": None, "episodes": None}
    theta = jnp.asarray(result.grid[index], jnp.float32)
    ex.log(f"  best collision-free fixed CBF {np.round(np.asarray(theta), 3).tolist()}")
    episodes = play(lambda p, th: FixedCBF(th), controller, sizes, test_seeds, max_steps,
                    (theta,))
    return {"cbf_params": np.asarray(theta).tolist(), "episodes": episodes}


def learned_name(aggregation: str, neighbour_model: str) -> str:
    """The table's row name (DESIGN's velocity model keeps the original names)."""
    if neighbour_model == "velocity":
        return f"online ({aggregation})"
    return f"online ({aggregation}, {neighbour_model})"


def learned_folder(aggregation: str, neighbour_model: str) -> str:
    """The runs' folder under OUT/runs (velocity: the original ``<aggregation>``)."""
    return aggregation if neighbour_model == "velocity" else f"{aggregation}_{neighbour_model}"


def learned_row(aggregation: str, train_seeds, updates: int, ppo: PPOConfig, root: Path,
                sizes, test_seeds, max_steps, neighbour_model: str = "velocity"):
    """The online CBF trained (PPO, team objective) and tested with the agent rows of
    `neighbour_model`: DESIGN's velocity prediction, or the reciprocal rows (each agent
    takes half of every pair's barrier decrease; pairwise safe, docs/safety.md)."""
    scenario = train_scenario()
    controller = ControllerConfig(neighbour_model=neighbour_model)
    per_seed, runs = [], []
    for seed in train_seeds:
        config = TrainConfig(scenario=scenario.name, seed=seed, updates=updates,
                             eval_episodes=0, ppo=ppo, controller=controller,
                             policy=PolicyConfig(aggregation=aggregation))
        folder = learned_folder(aggregation, neighbour_model)
        trained = ex.train_or_load(config, scenario, root / folder / f"seed{seed}")
        ex.log(f"  {folder} seed {seed}: {trained.source} {trained.run_dir}")
        per_seed.append(play_trained(trained, sizes, test_seeds, max_steps))
        runs.append(trained.describe())
    return {"runs": runs, "per_seed": per_seed}


def play_trained(trained, sizes, test_seeds, max_steps):
    """A trained policy's episodes (:func:`play`) with the controller it was trained with."""
    pc = trained.policy
    return play(lambda p, net: OnlineCBF(net, p, pc), trained.controller, sizes, test_seeds,
                max_steps, (trained.net_params,))


def run_row(trained_runs, sizes, test_seeds, max_steps):
    """Runs trained elsewhere (e.g. by ``experiments/ppo_stability.py``: any policy
    outputs, either agent-row model; loaded by :func:`jcbf.paper.load_run`), one per
    training seed, each at its last checkpoint, tested as the learned rows are, with the
    controller each run was trained with."""
    per_seed, runs = [], []
    for trained in trained_runs:
        ex.log(f"  {trained.run_dir} (update {trained.step}, outputs "
               f"{','.join(trained.policy.outputs)}, {trained.controller.neighbour_model} rows)")
        per_seed.append(play_trained(trained, sizes, test_seeds, max_steps))
        runs.append(trained.describe())
    return {"runs": runs, "per_seed": per_seed}


def parse_runs(given: list[str]) -> dict[str, list[str]]:
    """``--runs NAME=DIR`` (repeatable; a name given again adds a training seed to its
    row) -> {row name: run folders}. One folder per flag, so folder names may hold commas
    (a scenario's name such as ``random(agents=8,...)`` does)."""
    rows: dict[str, list[str]] = {}
    for item in given:
        name, sep, folder = item.partition("=")
        if not sep or not name.strip() or not folder.strip():
            raise InputError.for_field("runs", f"{item!r}: expected NAME=DIR")
        rows.setdefault(name.strip(), []).append(folder.strip())
    return rows


def rows_by_size(row: dict) -> dict:
    """A row read back from results.json with its sizes as ints again (JSON keeps them as
    strings; the tables index them by N)."""
    out = dict(row)
    if row.get("episodes"):
        out["episodes"] = {int(n): per for n, per in row["episodes"].items()}
    if row.get("per_seed"):
        out["per_seed"] = [{int(n): per for n, per in s.items()} for s in row["per_seed"]]
    return out


def summary(results: dict) -> dict:
    """method -> N -> metric -> {mean, std, over}: learned rows across training seeds
    (of per-seed means), fixed rows across test layouts. A row kept from an older file
    (``--keep-rows``) is summarised on the metrics it holds: the ones added since (e.g.
    ``unchecked_rate``) are absent from it, not zero."""
    out = {}
    for name, row in results["methods"].items():
        out[name] = {}
        for n in results["sizes"]:
            if row.get("per_seed"):
                held = [k for k in METRICS if all(k in s[n] for s in row["per_seed"])]
                values = {k: [float(np.mean(s[n][k])) for s in row["per_seed"]]
                          for k in held}
                over = "training seeds"
            elif row.get("episodes"):
                values = {k: row["episodes"][n][k] for k in METRICS
                          if k in row["episodes"][n]}
                over = "test layouts"
            else:
                continue
            out[name][n] = {k: {"mean": float(np.mean(v)),
                                "std": float(np.std(v, ddof=1)) if len(v) > 1 else 0.0,
                                "over": over} for k, v in values.items()}
    return out


def table(results: dict) -> str:
    lines = ["| method | N | reach rate | safety rate | deep-collision agent-steps | "
             "truncated | uncertified |", "|---|---|---|---|---|---|---|"]
    for name, by_n in summary(results).items():
        for n, m in by_n.items():
            cell = lambda k, f=".3f", m=m: f"{m[k]['mean']:{f}} ± {m[k]['std']:{f}}"
            lines.append(f"| {name} | {n} | {cell('reach_rate')} | {cell('safety_rate')} | "
                         f"{cell('deep_collision_steps', '.1f')} | "
                         f"{cell('truncated_rate')} | {cell('uncertified_rate', '.1e')} |")
    goal = results.get("goal")
    if goal:
        lines.append(f"\nGoal at N = {goal['at']}: safety rate >= {goal['safety']}, reach "
                     f"rate >= {goal['reach']}; best method {goal['best']}: "
                     f"{'met' if goal['met'] else 'not met'}")
    return "\n".join(lines)


def plot(results: dict, out: Path) -> Path:
    fig = new_figure((10, 3.6))
    axes = fig.subplots(1, 2)
    for name, by_n in summary(results).items():
        sizes = sorted(by_n)
        for ax, k in zip(axes, ("reach_rate", "safety_rate"), strict=True):
            mean = np.array([by_n[n][k]["mean"] for n in sizes])
            std = np.array([by_n[n][k]["std"] for n in sizes])
            ax.errorbar(sizes, mean, yerr=std, marker="o", capsize=3, label=name)
    for ax, title in zip(axes, ("reach rate", "safety rate"), strict=True):
        ax.set_xscale("log", base=2)
        ax.set_xlabel("agents N (same density)")
        ax.set_title(title)
    axes[0].legend(fontsize=8)
    return save_png(fig, out)


def goal(results: dict, at: int, safety: float = 0.99, reach: float = 0.9) -> dict | None:
    rows = {name: by_n[at] for name, by_n in summary(results).items() if at in by_n}
    if not rows:
        return None
    score = lambda m: (m["safety_rate"]["mean"] >= safety, m["reach_rate"]["mean"])
    best = max(rows, key=lambda name: score(rows[name]))
    m = rows[best]
    return {"at": at, "safety": safety, "reach": reach, "best": best,
            "safety_rate": m["safety_rate"]["mean"], "reach_rate": m["reach_rate"]["mean"],
            "met": m["safety_rate"]["mean"] >= safety and m["reach_rate"]["mean"] >= reach}


@cli_main
def main(argv: list[str] | None = None) -> int:
    parser = Parser(prog="python experiments/transfer.py",
                    description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", default="results/transfer")
    parser.add_argument("--updates", type=int, default=50)
    parser.add_argument("--train-seeds", default="0,1,2")
    parser.add_argument("--sizes", default=",".join(map(str, SIZES)))
    parser.add_argument("--seeds", type=int, default=20,
                        help="test layouts 0..S-1 and fixed-CBF search seeds 1000..")
    parser.add_argument("--aggregations", default=",".join(AGGREGATIONS))
    parser.add_argument("--neighbour-models", default="velocity",
                        help="the learned rows' agent-row models, from velocity (DESIGN's) "
                             "and reciprocal; one learned row per aggregation and model")
    parser.add_argument("--keep-rows", action="store_true",
                        help="keep every row of OUT/results.json, search no fixed CBF, and "
                             "compute only the learned rows asked for")
    parser.add_argument("--runs", action="append", default=[], metavar="NAME=DIR",
                        help="a run trained elsewhere, at its last checkpoint, in the row "
                             "NAME (repeat the flag, one run folder per training seed); with "
                             "--keep-rows and --neighbour-models '' only these rows are "
                             "computed")
    parser.add_argument("--quick", action="store_true", help="smoke test: tiny everything")
    args = parser.parse_args(argv)
    # Loaded once, before any work: a bad folder is one line naming --runs.
    given_runs = {name: [ex.load_run(folder, field="runs") for folder in folders]
                  for name, folders in parse_runs(args.runs).items()}
    try:
        sizes = tuple(int(v) for v in args.sizes.split(",") if v.strip())
        train_seeds = tuple(int(v) for v in args.train_seeds.split(",") if v.strip())
    except ValueError:
        raise InputError("--sizes and --train-seeds: comma-separated integers") from None
    aggregations = [a.strip() for a in args.aggregations.split(",") if a.strip()]
    for a in aggregations:
        PolicyConfig(aggregation=a)  # InputError naming aggregation
    models = [m.strip() for m in args.neighbour_models.split(",") if m.strip()]
    for m in models:
        ControllerConfig(neighbour_model=m)  # InputError naming neighbour_model
    if args.quick:
        sizes, train_seeds = QUICK["sizes"], QUICK["train_seeds"]
        seeds, updates, grid = QUICK["seeds"], QUICK["updates"], QUICK["grid"]
        max_steps, ppo = QUICK["max_steps"], QUICK["ppo"]
    else:
        seeds = check_int("--seeds", args.seeds, 1)
        updates = check_int("--updates", args.updates, 1)
        grid, max_steps, ppo = sweep.DEFAULT_GRID, None, PPOConfig()
    for n in sizes:
        check_int("--sizes", n, 1)
    search_seeds, test_seeds = ex.split_seeds(seeds)
    out = Path(args.out)
    results = {"sizes": list(sizes), "test_seeds": test_seeds, "search_seeds": search_seeds,
               "train_scenario": train_scenario().name, "rows": list(ROWS),
               "goal_distance": GOAL_DISTANCE, "methods": {}}

    def save():
        results["goal"] = goal(results, max(sizes))
        write_json(out / "results.json", results, "results.json")
        write_text(out / "table.md", table(results), "table.md")

    if args.keep_rows:
        previous = out / "results.json"
        if previous.exists():
            kept = json.loads(previous.read_text())
            if kept.get("sizes") != list(sizes) or kept.get("test_seeds") != list(test_seeds):
                raise InputError.for_field("keep-rows", f"{previous} was played on other "
                                           "sizes or test seeds; run without --keep-rows")
            results["methods"].update({name: rows_by_size(row)
                                       for name, row in kept["methods"].items()})
    else:
        for name, controller in (("best fixed (velocity)", ControllerConfig()),
                                 ("best fixed (reciprocal)",
                                  ControllerConfig(neighbour_model="reciprocal"))):
            ex.log(f"{name}: grid search on {TRAIN_AGENTS} agents ...")
            results["methods"][name] = fixed_row(controller, grid, search_seeds, sizes,
                                                 test_seeds, max_steps)
            save()
    for model in models:
        for aggregation in aggregations:
            name = learned_name(aggregation, model)
            ex.log(f"{name} ...")
            results["methods"][name] = learned_row(
                aggregation, train_seeds, updates, ppo, out / "runs", sizes, test_seeds,
                max_steps, neighbour_model=model)
            save()
    for name, trained_runs in given_runs.items():
        ex.log(f"{name} ...")
        results["methods"][name] = run_row(trained_runs, sizes, test_seeds, max_steps)
        save()
    plot(results, out / "transfer.png")
    print(table(results))
    return 0


if __name__ == "__main__":
    sys.exit(main())
