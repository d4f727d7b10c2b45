"""A robot that survives real sensing (issue 27): the online CBF trained under the
sensing it is deployed with, against the fixed CBF with its best margin, on one table.

    python experiments/sensing.py [--runs results/sensing/margin] [--scenario generalization]
        [--deploy noise=0.01,delay=2] [--margins 0,0.01,0.02,0.05,0.1,0.15] [--seeds 20]
        [--search-first-seed 1000] [--out results/sensing] [--quick]

The runs (``--runs``: a folder of ``seed<k>`` run folders, or one run) are trained by
``python -m jcbf.train --scenario generalization --perception noise=0.01,delay=2
--policy-outputs gains,margin --seed k`` (``make sensing`` trains the three seeds).

Methods, each on the test seeds 0..S-1, at the deployed sensing (``--deploy``) and at
perfect sensing (its own noise-free success, the goal's denominator):

* ``online``: every training seed's last checkpoint, mean action (with its learned
  margin, if the run's head has one); mean ± std across training seeds;
* ``online + floor``: the same policies with a fixed floor added to the margin
  (PerceptionConfig.margin, in every agent's own rows), chosen as the fixed CBF's margin
  is, over ``--margins`` on the search seeds at the deployed sensing (the mean over the
  training seeds scores each floor);
* ``fixed``: the best collision-free fixed CBF of the 10 x 10 grid (searched with perfect
  sensing on the search seeds 1000..), then its best margin: every margin of
  ``--margins`` plays the search seeds at the deployed sensing, and the margin with no
  collision deeper than 1 mm and the highest episode success wins (the smallest such
  margin on ties); the test seeds never choose anything.

* ``orca`` (``--orca on``, the default with pyrvo): ORCA's parameters searched at perfect
  sensing on the search seeds (as in docs/failures/orca), then its margin as the fixed
  CBF's; every agent computes its ORCA velocity from its own sensed view
  (:func:`jcbf.baselines.orca.orca_episode`).

Collisions are judged on the true state and radii.

Writes in OUT: results.json (every method x sensing: means, std, per-episode values;
the margin search), table.md.
"""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path

import numpy as np

from jcbf import paper as ex
from jcbf import sweep
from jcbf.baselines import orca
from jcbf.cli.common import Parser, cli_main, parse_perception
from jcbf.common.errors import InputError
from jcbf.common.files import write_json, write_text
from jcbf.common.validate import check_int
from jcbf.config import PerceptionConfig
from jcbf.model import env, perception
from jcbf.policies import FixedCBF, OnlineCBF
from jcbf.scenarios import NAMED_SCENARIOS, get_scenario

METRICS = ("episode_success", "success", "deep_collisions", "collisions", "spl",
           "min_clearance")
MARGINS = (0.0, 0.01, 0.02, 0.05, 0.1, 0.15)
QUICK = {"seeds": 2, "grid": (2, 2), "max_steps": 20}


def run_dirs(path: Path) -> list[Path]:
    return ex.seed_run_dirs(path, "--runs")


@dataclasses.dataclass(frozen=True)
class ORCAMethod:
    """ORCA with these parameters, played at perception levels by
    :func:`jcbf.baselines.orca.orca_episodes` (each agent acts on its own sensed view)."""

    config: orca.ORCAConfig


def play(policy, params, seeds, levels) -> dict[str, np.ndarray]:
    """metric -> [L, S] of one policy at every level of `levels` (a list of
    PerceptionConfig): CBF policies in one compiled program, ORCA level by level."""
    if isinstance(policy, ORCAMethod):
        played = [orca.orca_episodes(params, seeds, policy.config, perception=level)[1]
                  for level in levels]
        return {m: np.stack([np.asarray(p[m], np.float64) for p in played])
                for m in METRICS}
    return ex.perception_metrics(policy, params, seeds, perception.stack_levels(levels),
                                 METRICS)


def summary(per_policy: list[dict[str, np.ndarray]], level: int) -> dict:
    """For each metric: mean ± std across policies of their episode means at `level`,
    and the per-policy means (:func:`jcbf.paper.level_summary`)."""
    return ex.level_summary(per_policy, level, METRICS)


def choose_margin(scores: list[dict]) -> int | None:
    """Index of the margin with no deep collision on the search seeds and the highest
    episode success (the first, i.e. smallest, on ties); None if every one collides."""
    ok = [k for k, s in enumerate(scores) if s["deep_collisions"] == 0.0]
    if not ok:
        return None
    return max(ok, key=lambda k: (scores[k]["episode_success"], -k))


def margin_row(policies, params, deploy: PerceptionConfig, margins, search_seeds,
               test_seeds) -> dict:
    """One method's best margin and its test: every margin of `margins` added (to every
    agent's own rows) at the deployed sensing on the search seeds, scored by the mean over
    `policies` (training seeds) and chosen by :func:`choose_margin`; then the chosen one
    on the test seeds, deployed and at perfect sensing. Keys margin_search, margin, and
    deployed / perfect (summaries across policies) when a margin qualifies."""
    with_margin = [dataclasses.replace(deploy, margin=float(m)) for m in margins]
    searched = [play(policy, params, search_seeds, with_margin) for policy in policies]
    scores = [{m: float(np.mean([s[m][k].mean() for s in searched])) for m in METRICS}
              for k in range(len(margins))]
    chosen = choose_margin(scores)
    entry = {"margin_search": [{"margin": float(m), **s} for m, s in
                               zip(margins, scores, strict=True)],
             "margin": None if chosen is None else float(margins[chosen])}
    if chosen is not None:
        margin = entry["margin"]
        levels = [dataclasses.replace(deploy, margin=margin), PerceptionConfig(margin=margin)]
        ex.log(f"margin {margin:g} m on the test seeds")
        played = [play(policy, params, test_seeds, levels) for policy in policies]
        entry.update(deployed=summary(played, 0), perfect=summary(played, 1))
    return entry


def experiment(runs: Path, scenario_name: str, deploy: PerceptionConfig, margins,
               test_seeds, search_seeds, grid, max_steps, with_orca: bool = False,
               orca_grid=None) -> dict:
    scenario = get_scenario(scenario_name)
    policies = [ex.load_run(d, field="runs") for d in run_dirs(runs)]
    controller = policies[0].controller
    params = env.make_env_params(scenario, controller, max_steps=max_steps)
    both = [deploy, PerceptionConfig()]
    ex.log(f"online: {len(policies)} training seeds at the deployed and perfect sensing")
    online = [play(OnlineCBF(net_params=p.net_params, env_params=params, config=p.policy),
                   params, test_seeds, both) for p in policies]
    results = {"online": {"runs": [str(p.run_dir) for p in policies],
                          "trained_under": [dataclasses.asdict(c) for c in
                                            policies[0].config.ppo.perception],
                          "policy_outputs": list(policies[0].policy.outputs),
                          "deployed": summary(online, 0), "perfect": summary(online, 1)}}

    ex.log(f"online + floor: {len(margins)} floors on the search seeds")
    nets = [OnlineCBF(net_params=p.net_params, env_params=params, config=p.policy)
            for p in policies]
    entry = margin_row(nets, params, deploy, margins, search_seeds, test_seeds)
    entry.update(runs=results["online"]["runs"],
                 policy_outputs=results["online"]["policy_outputs"])
    if "deployed" in entry:
        entry["noise_free"] = results["online"]["perfect"]
    results["online_floor"] = entry

    if with_orca:
        # ORCA's own parameters searched at perfect sensing on the search seeds
        # (docs/failures/orca's search), then its margin as the fixed CBF's.
        orca_grid = orca.search_grid(float(params.sigma)) if orca_grid is None else orca_grid
        ex.log(f"orca: {len(orca_grid)} parameter sets on the search seeds")
        config, _ = orca.search(params, search_seeds, orca_grid)
        ex.log(f"orca time horizon {config.time_horizon:g} s, noise {config.noise:g} m/s: "
               f"{len(margins)} margins on the search seeds")
        results["orca"] = {"orca_config": dataclasses.asdict(config),
                           **margin_row([ORCAMethod(config)], params, deploy, margins,
                                        search_seeds, test_seeds)}

    result, by_rank = ex.fixed.search_grid(scenario, grid, search_seeds, controller,
                                           max_steps)
    index = by_rank["collision-free"]
    if index is None:
        results["fixed"] = {"cbf_params": None}
        return results
    theta = np.asarray(result.grid[index], np.float32)
    ex.log(f"fixed {ex.format_cbf_params(theta)}: {len(margins)} margins on the search seeds")
    entry = {"cbf_params": theta.tolist(),
             **margin_row([FixedCBF(theta)], params, deploy, margins, search_seeds,
                          test_seeds)}
    results["fixed"] = entry
    return results


def table(results: dict, deploy_text: str) -> str:
    def cell(entry, where, metric, fmt="{:.2f}"):
        if where not in entry:
            return "-"
        value = entry[where][metric]
        text = fmt.format(value["mean"])
        return text + (" ± " + fmt.format(value["std"]) if len(value["per_policy"]) > 1
                       else "")

    online, fixed = results["online"], results["fixed"]
    floor = results.get("online_floor", {})
    rows = [("online CBF, trained under the deployed sensing "
             f"(outputs {', '.join(online['policy_outputs'])})", online)]
    if floor:
        value = floor["margin"]
        text = "none collision-free" if value is None else f"{value:g} m"
        rows.append((f"the same + a fixed floor of {text} (chosen on the search seeds)",
                     floor))
    if fixed.get("cbf_params") is not None:
        margin = fixed["margin"]
        rows.append((f"fixed CBF {tuple(round(v, 3) for v in fixed['cbf_params'])}, best "
                     f"margin {'none collision-free' if margin is None else f'{margin:g} m'}",
                     fixed))
    searched_orca = results.get("orca", {})
    if searched_orca:
        c, margin = searched_orca["orca_config"], searched_orca["margin"]
        rows.append((f"ORCA (time horizon {c['time_horizon']:g} s, noise {c['noise']:g} m/s, "
                     f"searched), best margin "
                     f"{'none collision-free' if margin is None else f'{margin:g} m'}",
                     searched_orca))
    lines = [f"Deployed sensing: `{deploy_text}`. Test seeds "
             f"{results['test_seeds'][0]}..{results['test_seeds'][-1]}.\n",
             "| method | episode success, deployed | deep collisions / episode, deployed | "
             "SPL, deployed | min clearance (m), deployed | episode success, perfect "
             "sensing | ratio deployed / perfect |", "|---|---|---|---|---|---|---|"]
    for label, entry in rows:
        ratio = "-"
        if "deployed" in entry:
            # The denominator: the policy's own noise-free success (for the floor row, the
            # same policies without the floor: the stricter of the two).
            free = entry.get("noise_free", entry["perfect"])
            per_d = np.array(entry["deployed"]["episode_success"]["per_policy"])
            per_p = np.array(free["episode_success"]["per_policy"])
            ratio = (f"{per_d.mean() / per_p.mean():.2f}" if per_p.mean() > 0 else "-")
        lines.append(f"| {label} | {cell(entry, 'deployed', 'episode_success')} | "
                     f"{cell(entry, 'deployed', 'deep_collisions')} | "
                     f"{cell(entry, 'deployed', 'spl')} | "
                     f"{cell(entry, 'deployed', 'min_clearance', '{:.3f}')} | "
                     f"{cell(entry, 'perfect', 'episode_success')} | {ratio} |")
    for what, entry in (("The fixed CBF's margin", fixed), ("The online CBF's floor", floor),
                        ("ORCA's margin", searched_orca)):
        if entry.get("margin_search"):
            lines += ["", f"{what} search (search seeds, deployed sensing):", "",
                      "| margin (m) | episode success | deep collisions / episode |",
                      "|---|---|---|"]
            lines += [f"| {s['margin']:g} | {s['episode_success']:.2f} | "
                      f"{s['deep_collisions']:.2f} |" for s in entry["margin_search"]]
    return "\n".join(lines) + "\n"


@cli_main
def main(argv: list[str] | None = None) -> int:
    parser = Parser(prog="python experiments/sensing.py",
                    description=__doc__.split("\n\n")[0])
    parser.add_argument("--runs", default="results/sensing/margin")
    parser.add_argument("--scenario", default="generalization")
    parser.add_argument("--deploy", default="noise=0.01,delay=2",
                        help="the sensing deployed with (jcbf.train --perception syntax)")
    parser.add_argument("--margins", default=",".join(f"{m:g}" for m in MARGINS))
    parser.add_argument("--seeds", type=int, default=20,
                        help="test seeds 0..S-1 and search seeds 1000.. (default 20)")
    parser.add_argument("--search-first-seed", type=int, default=ex.SEARCH_FIRST_SEED)
    parser.add_argument("--orca", choices=("on", "off"), default="on" if orca.available()
                        else "off", help="ORCA's row, each agent acting on its sensed view "
                        "(default on when pyrvo is installed)")
    parser.add_argument("--out", default="results/sensing")
    parser.add_argument("--quick", action="store_true",
                        help="smoke test: 2 seeds, a 2 x 2 grid, 20-step episodes")
    args = parser.parse_args(argv)
    if args.scenario not in NAMED_SCENARIOS:
        raise InputError(f"--scenario: unknown scenario {args.scenario!r}")
    deploy = parse_perception(args.deploy, "--deploy")
    if len(deploy) != 1:
        raise InputError("--deploy: give one perception level")
    try:
        margins = tuple(float(m) for m in args.margins.split(","))
    except ValueError:
        raise InputError(f"--margins: must be numbers separated by commas, got "
                         f"{args.margins!r}") from None
    if any(not np.isfinite(m) or m < 0 for m in margins):
        raise InputError(f"--margins: must be finite and >= 0, got {args.margins!r}")
    run_dirs(Path(args.runs))  # refuse a missing run before any work
    with_orca = args.orca == "on"
    if with_orca and not orca.available():
        raise InputError(f"--orca on: {orca.INSTALL_HINT}")
    seeds = QUICK["seeds"] if args.quick else check_int("--seeds", args.seeds, 1)
    search_seeds, test_seeds = ex.split_seeds(seeds, search_first=args.search_first_seed)
    grid = QUICK["grid"] if args.quick else sweep.DEFAULT_GRID
    max_steps = QUICK["max_steps"] if args.quick else None
    results = {"scenario": args.scenario, "deploy": args.deploy, "test_seeds": test_seeds,
               "search_seeds": search_seeds, "margins": list(margins),
               **experiment(Path(args.runs), args.scenario, deploy[0], margins, test_seeds,
                            search_seeds, grid, max_steps, with_orca,
                            orca.search_grid()[:2] if args.quick else None)}
    out = Path(args.out)
    write_json(out / "results.json", results, "results")
    write_text(out / "table.md", table(results, args.deploy), "table")
    print(table(results, args.deploy))
    return 0


if __name__ == "__main__":
    sys.exit(main())
