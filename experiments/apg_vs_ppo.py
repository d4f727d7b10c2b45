"""Training through the QP (issue 16): APG against PPO on held-out seeds, per wall-clock
minute of training on this machine.

    python experiments/apg_vs_ppo.py [--scenarios poc,narrow_passage] [--train-seeds 0,1,2]
        [--ppo-updates 80] [--apg-updates 60] [--curve-every 5] [--seeds 20]
        [--horizons 4,8,16,32,64] [--out results/apg] [--quick]

For every scenario and training seed, PPO (jcbf.train's defaults: 1,024 x 8 steps per
update) and APG (``--algo apg``: 256 environments x H = 32 steps, the same 8,192
env-steps per update) train into ``OUT/<scenario>/<algo>/seed<k>`` (complete runs are
reused), checkpointing every ``--curve-every`` updates. Each checkpoint's mean action
plays the held-out test seeds 0..S-1 (no choice is made on them: every checkpoint is
reported), giving success, episode success, SPL and PCTSpeed against the training
minutes up to it (metrics.csv's update times: the update only, compile excluded) and
against env-steps.

Reported per scenario: PPO's final held-out success and PCTSpeed (mean over training
seeds); for APG the first checkpoint at which the mean over training seeds reaches both,
in minutes, against PPO's total minutes (the issue's goal: at most one third); the
env-steps to 0.9 episode success per seed for both; and, from APG's metrics.csv, the
mean rates of agent-steps where the gradient carries no information (infeasible QP,
frozen at the goal, class-K clamp at h <= 0, degenerate active sets) and the gradient
norm. Separately, the gradient norm of the window objective at initialisation against H
(``--horizons``), over 64 environments and 8 draws each.

Writes in OUT: results.json, table.md, <scenario>_curves.png.
"""

from __future__ import annotations

import csv
import dataclasses
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from jcbf import paper as ex
from jcbf.cli.common import Parser, cli_main
from jcbf.common.errors import InputError
from jcbf.common.files import write_json, write_text
from jcbf.common.validate import check_int
from jcbf.config import APGConfig, PolicyConfig, PPOConfig, TrainConfig
from jcbf.model import env
from jcbf.plot.style import new_figure, save_png
from jcbf.runs import METRICS_FILE
from jcbf.scenarios import get_scenario, scenario_list
from jcbf.train.apg import update as apg

SCENARIOS = ("poc", "narrow_passage")
ALGOS = ("ppo", "apg")
RATES = ("infeasible_rate", "frozen_rate", "clamped_rate", "corner_rate", "weak_rate",
         "grad_norm")
QUICK = {"ppo_updates": 2, "apg_updates": 2, "curve_every": 1, "seeds": 2,
         "train_seeds": (0,), "horizons": (2, 4), "max_steps": 20,
         "ppo": PPOConfig(num_envs=8, num_steps=8, epochs=1, minibatches=2),
         "apg": APGConfig(num_envs=8, horizon=4, critic_epochs=1, critic_minibatches=2)}


def train_config(name: str, algo: str, seed: int, updates: int, curve_every: int,
                 ppo: PPOConfig, apg_config: APGConfig) -> TrainConfig:
    config = TrainConfig(scenario=name, seed=seed, updates=updates, eval_episodes=0,
                         algo=algo, ppo=ppo, apg=apg_config)
    return ex.learned.curve_checkpoints(config, curve_every)


def training_rates(run_dir: Path) -> dict[str, float]:
    """Means over the run's updates of the APG diagnostic columns of metrics.csv."""
    with open(run_dir / METRICS_FILE, newline="") as f:
        rows = list(csv.DictReader(f))
    return {k: float(np.mean([float(r[k]) for r in rows])) for k in RATES if k in rows[0]}


def mean_curve(curves: list[list[dict]]) -> list[dict]:
    """Point-wise mean over training seeds (the same checkpoints in every seed)."""
    out = []
    for points in zip(*curves, strict=True):
        point = {"update": points[0]["update"], "env_steps": points[0]["env_steps"]}
        for k in ("minutes", *ex.learned.CURVE_METRICS):
            point[k] = float(np.mean([p[k] for p in points]))
        out.append(point)
    return out


def first_reaching(curve: list[dict], success: float, pct_speed: float) -> dict | None:
    for point in curve:
        if point["success"] >= success and point["pct_speed"] >= pct_speed:
            return point
    return None


def gradient_norms(name: str, horizons, draws: int = 8, num_envs: int = 64) -> list[dict]:
    """|grad J| of the window objective at initialisation, per H (median and quartiles
    over `draws` random starts of `num_envs` environments)."""
    scenario = get_scenario(name)
    params = env.make_env_params(scenario, TrainConfig().controller)
    policy_config = PolicyConfig()
    out = []
    for h in horizons:
        config = APGConfig(num_envs=num_envs, horizon=h, critic_minibatches=1)

        @jax.jit
        def norm(key, config=config):
            runner = apg.init_apg_runner(key, params, config, policy_config)
            actor, critic = apg.split_params(runner.net_params)
            g = jax.grad(lambda a: apg._window(a, critic, runner, params, config,
                                               policy_config, key)[0])(actor)
            return jnp.sqrt(sum(jnp.sum(x * x) for x in jax.tree.leaves(g)))

        start = time.perf_counter()
        values = [float(norm(jax.random.PRNGKey(d))) for d in range(draws)]
        q1, med, q3 = np.percentile(values, [25, 50, 75])
        out.append({"horizon": h, "median": med, "q1": q1, "q3": q3, "values": values,
                    "seconds": time.perf_counter() - start})
        ex.log(f"  H = {h}: |grad| median {med:.3g} (IQR {q1:.3g}-{q3:.3g})")
    return out


def one_scenario(name: str, args, scale: dict, root: Path) -> dict:
    scenario = get_scenario(name)
    test_seeds = scale["test_seeds"]
    result = {"algos": {}}
    for algo in ALGOS:
        updates = scale[f"{algo}_updates"]
        curves, quality, runs, rates = [], [], [], []
        for seed in scale["train_seeds"]:
            config = train_config(name, algo, seed, updates, scale["curve_every"],
                                  scale["ppo"], scale["apg"])
            trained = ex.train_or_load(config, scenario, root / name / algo / f"seed{seed}",
                                       progress=False)
            curve = ex.learned.learning_curve(trained, scenario, test_seeds,
                                              scale["max_steps"])
            curves.append(curve)
            quality.append(ex.learned.time_to_quality(curve))
            runs.append(trained.describe())
            if algo == "apg":
                rates.append(training_rates(trained.run_dir))
            last = curve[-1]
            ex.log(f"{name} {algo} seed {seed}: {last['minutes']:.2f} min, held-out "
                   f"success {last['success']:.3f}, pct_speed {last['pct_speed']:.3f}")
        result["algos"][algo] = {
            "curves": curves, "mean_curve": mean_curve(curves), "time_to_quality": quality,
            "runs": runs,
            "training_rates": ({k: float(np.mean([r[k] for r in rates])) for k in rates[0]}
                               if rates else None)}
    ppo_final = result["algos"]["ppo"]["mean_curve"][-1]
    reach = first_reaching(result["algos"]["apg"]["mean_curve"], ppo_final["success"],
                           ppo_final["pct_speed"])
    result["goal"] = {
        "ppo_final": ppo_final, "apg_reaching": reach,
        "ratio": None if reach is None else reach["minutes"] / ppo_final["minutes"],
        "met": reach is not None and reach["minutes"] <= ppo_final["minutes"] / 3.0}
    return result


def _mean_std(values) -> str:
    std = float(np.std(values, ddof=1)) if len(values) > 1 else 0.0
    return f"{np.mean(values):.3f} ± {std:.3f}"


def table(results: dict) -> str:
    lines = ["| scenario | algo | minutes | env-steps | held-out success | episode success | "
             "SPL | PCTSpeed | to 0.9 episode success (env-steps) |",
             "|---|---|---|---|---|---|---|---|---|"]
    for name, r in results["scenarios"].items():
        for algo, a in r["algos"].items():
            finals = [c[-1] for c in a["curves"]]
            cell = lambda k, finals=finals: _mean_std([p[k] for p in finals])
            steps = [q["env_steps"] if q["reached"] else None for q in a["time_to_quality"]]
            reached = ", ".join("-" if s is None else f"{s:,}" for s in steps)
            lines.append(f"| {name} | {algo} | {cell('minutes')} | "
                         f"{finals[0]['env_steps']:,} | {cell('success')} | "
                         f"{cell('episode_success')} | {cell('spl')} | {cell('pct_speed')} | "
                         f"{reached} |")
    lines.append("")
    for name, r in results["scenarios"].items():
        g = r["goal"]
        if g["apg_reaching"] is None:
            text = "APG never reached PPO's final success and PCTSpeed"
        else:
            text = (f"APG reached PPO's final success {g['ppo_final']['success']:.3f} and "
                    f"PCTSpeed {g['ppo_final']['pct_speed']:.3f} at update "
                    f"{g['apg_reaching']['update']}, {g['apg_reaching']['minutes']:.2f} min "
                    f"vs PPO's {g['ppo_final']['minutes']:.2f} min (ratio {g['ratio']:.2f})")
        lines.append(f"- {name}: {text}; goal (<= 1/3): {'met' if g['met'] else 'not met'}")
        rates = r["algos"]["apg"]["training_rates"]
        if rates:
            lines.append("  APG training, mean per agent-step: " + ", ".join(
                f"{k} {v:.3g}" for k, v in rates.items()))
    if results.get("gradient_norms"):
        lines.append("\n| H | median grad norm | IQR |\n|---|---|---|")
        for g in results["gradient_norms"]:
            lines.append(f"| {g['horizon']} | {g['median']:.3g} | {g['q1']:.3g}-{g['q3']:.3g} |")
    return "\n".join(lines)


def plot(name: str, result: dict, out: Path) -> Path:
    fig = new_figure((10, 3.6))
    axes = fig.subplots(1, 2)
    for algo, a in result["algos"].items():
        for k, curve in enumerate(a["curves"]):
            minutes = [p["minutes"] for p in curve]
            for ax, metric in zip(axes, ("success", "pct_speed"), strict=True):
                ax.plot(minutes, [p[metric] for p in curve], marker=".",
                        color="C0" if algo == "ppo" else "C1", alpha=0.8,
                        label=algo if k == 0 else None)
    for ax, title in zip(axes, ("held-out success", "held-out PCTSpeed"), strict=True):
        ax.set_xlabel("training minutes (2-core CPU)")
        ax.set_title(f"{name}: {title}")
    axes[0].legend()
    return save_png(fig, out)


@cli_main
def main(argv: list[str] | None = None) -> int:
    parser = Parser(prog="python experiments/apg_vs_ppo.py",
                    description=__doc__.split("\n\n")[0])
    parser.add_argument("--scenarios", default=",".join(SCENARIOS))
    parser.add_argument("--train-seeds", default="0,1,2")
    parser.add_argument("--ppo-updates", type=int, default=80)
    parser.add_argument("--apg-updates", type=int, default=60)
    parser.add_argument("--curve-every", type=int, default=5)
    parser.add_argument("--seeds", type=int, default=20, help="held-out test seeds 0..S-1")
    parser.add_argument("--horizons", default="4,8,16,32,64")
    parser.add_argument("--out", default="results/apg")
    parser.add_argument("--gradients", choices=("also", "only", "skip"), default="also",
                        help="the gradient norm against H: with the comparison (also), "
                             "alone (only: it needs no quiet machine, the timings do) or not")
    parser.add_argument("--quick", action="store_true", help="smoke test: tiny everything")
    args = parser.parse_args(argv)
    names = scenario_list(args.scenarios)
    for n in names:
        get_scenario(n)  # one-line error for an unknown name
    try:
        train_seeds = tuple(int(v) for v in args.train_seeds.split(",") if v.strip())
        horizons = tuple(int(v) for v in args.horizons.split(",") if v.strip())
    except ValueError:
        raise InputError("--train-seeds and --horizons: comma-separated integers") from None
    if args.quick:
        scale = dict(QUICK)
    else:
        scale = {"ppo_updates": check_int("--ppo-updates", args.ppo_updates, 1),
                 "apg_updates": check_int("--apg-updates", args.apg_updates, 1),
                 "curve_every": check_int("--curve-every", args.curve_every, 1),
                 "seeds": check_int("--seeds", args.seeds, 1), "train_seeds": train_seeds,
                 "horizons": horizons, "max_steps": None, "ppo": PPOConfig(),
                 "apg": APGConfig()}
    _, scale["test_seeds"] = ex.split_seeds(scale["seeds"])
    out = Path(args.out)
    results = {"test_seeds": scale["test_seeds"], "train_seeds": list(scale["train_seeds"]),
               "ppo": dataclasses.asdict(scale["ppo"]), "apg": dataclasses.asdict(scale["apg"]),
               "scenarios": {}}
    for name in names if args.gradients != "only" else ():
        results["scenarios"][name] = one_scenario(name, args, scale, out)
        plot(name, results["scenarios"][name], out / f"{name}_curves.png")
        write_json(out / "results.json", results, "results.json")
        write_text(out / "table.md", table(results), "table.md")
    if args.gradients != "skip":
        ex.log(f"gradient norm against the horizon ({names[0]}, initialisation) ...")
        results["gradient_norms"] = gradient_norms(names[0], scale["horizons"],
                                                   draws=2 if args.quick else 8,
                                                   num_envs=4 if args.quick else 64)
        write_json(out / ("gradients.json" if args.gradients == "only" else "results.json"),
                   results, "results.json")
    write_text(out / "table.md", table(results), "table.md")
    print(table(results))
    return 0


if __name__ == "__main__":
    sys.exit(main())
