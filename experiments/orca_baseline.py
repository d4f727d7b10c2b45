"""ORCA beside the CLF-CBF methods (issue 25): ORCA's own parameters grid-searched on the
search seeds like the fixed CBF's, then tested on the test seeds, on the feasibility and
generalisation scenarios and on the transfer experiment's random layouts of 8 to 1,024
agents.

    python experiments/orca_baseline.py [--scenarios narrow_passage,ordering_passage,
        cross,cross_dense,singularity,generalization] [--seeds 20]
        [--sizes 8,32,128,512,1024] [--scale-seeds 20,20,10,5,3] [--out results/orca]
        [--quick]

Per scenario: the search grid (:func:`jcbf.baselines.orca.search_grid`, time horizon x
perturbation, neighbour distance = sigma) on seeds 1000..; the best combination by the
collision-free ranking of jcbf.sweep; its test episodes (seeds 0..) with every DESIGN-2
metric and failure cause. Scale: the combination searched on the transfer experiment's
8-agent training layout (experiments/transfer.py), played on its test layouts
``random(N, N / 8, seed, goal_distance=4)``, reporting the transfer table's columns.
Needs the optional extra pyrvo (``pip install -e '.[baselines]'``); without it the script
says so in one line and exits 2.

Writes in OUT: results.json, table.md.
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path

import numpy as np

from jcbf import paper as ex
from jcbf.baselines import orca
from jcbf.cli.common import Parser, cli_main
from jcbf.common.errors import InputError
from jcbf.common.files import write_json, write_text
from jcbf.model import env
from jcbf.paper.seeds import split_seeds
from jcbf.rollout.causes import CAUSES
from jcbf.rollout.metrics import DEEP_COLLISION_DEPTH
from jcbf.scenarios import get_scenario, random_scenario, random_scenario_name, scenario_list

SCENARIOS = ("narrow_passage", "ordering_passage", "cross", "cross_dense", "singularity",
             "generalization")
# The transfer experiment's layouts (experiments/transfer.py).
TRAIN_AGENTS, TRAIN_LAYOUT_SEED, GOAL_DISTANCE, TRAIN_PERTURB = 8, 1000, 4.0, 1.0
SIZES = (8, 32, 128, 512, 1024)
SCALE_SEEDS = (20, 20, 10, 5, 3)
TABLE = ("episode_success", "success", "deep_collisions", "spl", "pct_speed")


def obstacles_for(num_agents: int) -> int:
    return max(1, num_agents // 8)


def deep_agent_steps(traj) -> np.ndarray:
    """[S] agent-steps in a deep overlap (> 1 mm) with another agent, per episode."""
    out = []
    for s in range(traj.positions.shape[0]):
        t = int(traj.length[s])
        count = 0
        for p in traj.positions[s, 1: t + 1]:
            d = np.linalg.norm(p[:, None] - p[None], axis=-1)
            np.fill_diagonal(d, np.inf)
            count += int(np.sum(np.any(d < 0.3 - DEEP_COLLISION_DEPTH, axis=1)))
        out.append(count)
    return np.asarray(out, np.float64)


def mean_std(values) -> str:
    values = np.asarray(values, np.float64)
    return f"{values.mean():.2f} ± {values.std():.2f}"


def scenario_rows(names, num_seeds, quick):
    search, test = split_seeds(num_seeds)
    rows, results = [], {}
    for given in names:
        # A layout file (experiments/layouts/*.json) by path, named by its stem.
        scenario = (get_scenario(path=given) if given.endswith(".json")
                    else get_scenario(given))
        name = Path(given).stem if given.endswith(".json") else given
        params = env.make_env_params(scenario, max_steps=20 if quick else None)
        start = time.perf_counter()
        grid = orca.search_grid(float(params.sigma))[: 2 if quick else None]
        best, searched = orca.search(params, search, grid)
        _, tested = orca.orca_episodes(params, test, best)
        ex.log(f"{name}: best ORCA {dataclasses.asdict(best)} in "
               f"{time.perf_counter() - start:.0f} s; test episode success "
               f"{np.mean(tested['episode_success']):.2f}")
        results[name] = {
            "best": dataclasses.asdict(best), "search_seeds": search, "test_seeds": test,
            "search": [{"config": dataclasses.asdict(c),
                        **{m: float(np.mean(r[m])) for m in TABLE},
                        "min_clearance": float(np.min(r["min_clearance"]))}
                       for c, r in zip(grid, searched, strict=True)],
            "test": {k: np.asarray(v, np.float64).tolist() for k, v in tested.items()}}
        causes = ", ".join(f"{c} {np.mean(tested[f'cause_{c}']):.2f}" for c in CAUSES
                           if np.mean(tested[f"cause_{c}"]) > 0)
        rows.append([name, f"{best.time_horizon:g} s, {best.noise:g} m/s"]
                    + [mean_std(tested[m]) for m in TABLE] + [causes])
    header = ["scenario", "searched ORCA (horizon, noise)", "episode success", "success",
              "deep collisions", "SPL", "PCTSpeed", "agents per cause (mean)"]
    return results, ex.markdown_table(header, rows)


def scale_rows(sizes, scale_seeds, num_seeds, quick):
    search, _ = split_seeds(num_seeds)
    train = get_scenario(random_scenario_name(TRAIN_AGENTS, obstacles_for(TRAIN_AGENTS),
                                              TRAIN_LAYOUT_SEED, goal_distance=GOAL_DISTANCE,
                                              perturb=TRAIN_PERTURB))
    params = env.make_env_params(train, max_steps=20 if quick else None)
    grid = orca.search_grid(float(params.sigma))[: 2 if quick else None]
    best, _ = orca.search(params, search, grid)
    ex.log(f"scale: best ORCA at N = 8 {dataclasses.asdict(best)}")
    rows, results = [], {"best": dataclasses.asdict(best), "sizes": {}}
    for n, count in zip(sizes, scale_seeds, strict=True):
        per = {"reach_rate": [], "safety_rate": [], "deep_agent_steps": [], "seconds": []}
        for seed in range(count):
            scenario = random_scenario(n, obstacles_for(n), seed, goal_distance=GOAL_DISTANCE)
            p = env.make_env_params(scenario, max_steps=20 if quick else None)
            start = time.perf_counter()
            traj, m = orca.orca_episodes(p, [0], best)
            per["seconds"].append(time.perf_counter() - start)
            per["reach_rate"].append(float(m["success"][0]))
            per["safety_rate"].append(1.0 - float(m["cause_collided"][0]) / n)
            per["deep_agent_steps"].append(float(deep_agent_steps(traj)[0]))
        ex.log(f"  N = {n}: reach {np.mean(per['reach_rate']):.3f}, safety "
               f"{np.mean(per['safety_rate']):.3f}, {np.mean(per['seconds']):.1f} s/episode")
        results["sizes"][n] = per
        rows.append(["ORCA (searched at N = 8)", str(n), str(count),
                     mean_std(per["reach_rate"]), mean_std(per["safety_rate"]),
                     mean_std(per["deep_agent_steps"]), f"{np.mean(per['seconds']):.1f}"])
    header = ["method", "N", "layouts", "reach rate", "safety rate",
              "deep-collision agent-steps", "s per episode"]
    return results, ex.markdown_table(header, rows)


@cli_main
def main(argv: list[str] | None = None) -> int:
    parser = Parser(prog="python experiments/orca_baseline.py",
                    description=__doc__.split("\n\n")[0])
    parser.add_argument("--scenarios", default=",".join(SCENARIOS))
    parser.add_argument("--seeds", type=int, default=20)
    parser.add_argument("--sizes", default=",".join(map(str, SIZES)))
    parser.add_argument("--scale-seeds", default=",".join(map(str, SCALE_SEEDS)))
    parser.add_argument("--out", default="results/orca")
    parser.add_argument("--quick", action="store_true", help="smoke test: tiny everything")
    args = parser.parse_args(argv)
    names = scenario_list(args.scenarios)
    sizes = [int(s) for s in args.sizes.split(",") if s.strip()]
    scale_seeds = [int(s) for s in args.scale_seeds.split(",") if s.strip()]
    if len(scale_seeds) != len(sizes):
        raise InputError.for_field("scale-seeds", f"needs one count per size ({len(sizes)})")
    if not orca.available():
        raise InputError(orca.INSTALL_HINT)
    num_seeds = 2 if args.quick else args.seeds
    if args.quick:
        sizes, scale_seeds = sizes[:1], [1]
    out = Path(args.out)
    scen_results, scen_table = scenario_rows(names, num_seeds, args.quick)
    scale_results, scale_table = scale_rows(sizes, scale_seeds, num_seeds, args.quick)
    write_json(out / "results.json", {"scenarios": scen_results, "scale": scale_results})
    write_text(out / "table.md", "## Named scenarios (test seeds)\n\n" + scen_table
               + "\n\n## Random layouts, 8 to 1,024 agents\n\n" + scale_table + "\n")
    print(f"wrote {out / 'results.json'} and {out / 'table.md'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
