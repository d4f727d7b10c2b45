"""Where the learned shares' pairwise guarantee stops (issue 26): overlaps under imperfect
sensing.

    python experiments/share_safety.py [--scenarios "circle(agents=8,radius=2,seed=0),
        random(agents=8,obstacles=3,seed=0)"] [--nets 3] [--scale 3] [--runs DIR ...]
        [--seeds 20] [--out results/share_safety] [--quick]

The guarantee (docs/safety.md, "Learned shares") assumes that both robots of a pair sense
each other exactly, so that they compute the same split (s_ij + s_ji <= 1). Under noise
each robot computes its share from its own view, and under a delay or a dropped message
its row reads an old or unknown state. This plays, at every perception level of
:data:`LEVELS` (in one compiled program per policy, :func:`jcbf.paper.perception_metrics`):

* ``shares (random weights)``: ``--nets`` share networks with random weights (every leaf
  N(0, scale^2) from its initial value), so that shares range far from 1/2;
* ``shares (trained)``: the runs given with ``--runs`` (APG, gains + share), if any;
* ``reciprocal 1/2``: the fixed CBF (1, 1) under the reciprocal rows, for reference.

Metrics per episode, judged on the true state and radii: overlaps deeper than 1 mm
(agent-steps), the minimum clearance, and episode success. Writes results.json and
table.md in OUT.
"""

from __future__ import annotations

import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from jcbf import paper as ex
from jcbf import policies
from jcbf.cli.common import Parser, cli_main
from jcbf.common.files import write_json, write_text
from jcbf.common.validate import check_int, check_number
from jcbf.config import ControllerConfig, PerceptionConfig, PolicyConfig
from jcbf.model import env, perception
from jcbf.policies import FixedCBF, OnlineCBF
from jcbf.scenarios import get_scenario, scenario_list

SCENARIOS = "circle(agents=8,radius=2,seed=0),random(agents=8,obstacles=3,seed=0)"
LEVELS = (
    ("perfect", PerceptionConfig()),
    ("noise 0.01 m", PerceptionConfig(position_noise=0.01)),
    ("noise 0.03 m", PerceptionConfig(position_noise=0.03)),
    ("delay 1 step", PerceptionConfig(delay=1)),
    ("delay 2 steps", PerceptionConfig(delay=2)),
    ("drop 0.2", PerceptionConfig(drop=0.2)),
    ("noise 0.01 m + delay 2", PerceptionConfig(position_noise=0.01, delay=2)),
)
METRICS = ("deep_collisions", "min_clearance", "episode_success")
SHARE = PolicyConfig(outputs=("gains", "share"))
RECIPROCAL = ControllerConfig(neighbour_model="reciprocal")


def random_share_nets(params, count: int, scale: float, seed: int = 0):
    """`count` share networks, every leaf moved by N(0, scale^2) from its initial value."""
    nets = []
    for k in range(count):
        net = policies.init(jax.random.PRNGKey(seed + k), params, SHARE)
        rng = np.random.default_rng(seed + k)
        leaves, tree = jax.tree.flatten(net)
        nets.append(jax.tree.unflatten(tree, [
            x + jnp.asarray(scale * rng.standard_normal(x.shape), x.dtype) for x in leaves]))
    return nets


def summary(per_policy: list[dict[str, np.ndarray]]) -> list[dict]:
    """Per level and metric: mean ± std over the policies of their episode means."""
    return [ex.level_summary(per_policy, k, METRICS) for k in range(len(LEVELS))]


def one_scenario(name: str, args, seeds, max_steps) -> dict:
    scenario = get_scenario(name)
    params = env.make_env_params(scenario, RECIPROCAL, max_steps=max_steps)
    levels = perception.stack_levels([c for _, c in LEVELS])
    methods = {}
    nets = random_share_nets(params, args.nets, args.scale)
    ex.log(f"{name}: {len(nets)} random-weight share networks x {len(LEVELS)} levels")
    methods["shares (random weights)"] = summary([
        ex.perception_metrics(OnlineCBF(net, params, SHARE, deterministic=True), params,
                              seeds, levels, METRICS) for net in nets])
    runs = [ex.load_run(d) for path in args.runs for d in ex.seed_run_dirs(path, "--runs")]
    if runs:
        ex.log(f"{name}: {len(runs)} trained share runs")
        methods["shares (trained)"] = summary([
            ex.perception_metrics(OnlineCBF(r.net_params, params, r.policy), params, seeds,
                                  levels, METRICS) for r in runs])
    fixed = FixedCBF(jnp.asarray([1.0, 1.0, 1.0, 1.0], jnp.float32))
    methods["reciprocal 1/2"] = summary([ex.perception_metrics(fixed, params, seeds, levels,
                                                               METRICS)])
    return methods


def table(results: dict) -> str:
    lines = []
    for name, methods in results["scenarios"].items():
        header = ["level"] + [f"{m}: deep overlaps / episode" for m in methods] + [
            f"{m}: min clearance (mm)" for m in methods]
        rows = []
        for k, (level, _) in enumerate(LEVELS):
            cells = [level]
            cells += [f"{v[k]['deep_collisions']['mean']:.2f} ± "
                      f"{v[k]['deep_collisions']['std']:.2f}" for v in methods.values()]
            cells += [f"{1e3 * v[k]['min_clearance']['mean']:.3f}" for v in methods.values()]
            rows.append(cells)
        lines += [f"## {name}", "", ex.markdown_table(header, rows), ""]
    return "\n".join(lines)


@cli_main
def main(argv: list[str] | None = None) -> int:
    parser = Parser(prog="python experiments/share_safety.py",
                    description=__doc__.split("\n\n")[0])
    parser.add_argument("--scenarios", default=SCENARIOS)
    parser.add_argument("--nets", type=int, default=3, help="random-weight share networks")
    parser.add_argument("--scale", type=float, default=3.0,
                        help="std of the random moves of their weights")
    parser.add_argument("--runs", nargs="*", default=[],
                        help="trained share runs (run folders or folders of seed<k> runs)")
    parser.add_argument("--seeds", type=int, default=20, help="test episodes 0..S-1")
    parser.add_argument("--out", default="results/share_safety")
    parser.add_argument("--quick", action="store_true", help="smoke test: tiny everything")
    args = parser.parse_args(argv)
    check_int("nets", args.nets, 1)
    check_number("scale", args.scale, 0.0)
    seeds = list(range(2 if args.quick else check_int("seeds", args.seeds, 1)))
    max_steps = 20 if args.quick else None
    if args.quick:
        args.nets = 1
    names = scenario_list(args.scenarios)
    for name in names:
        get_scenario(name)  # a bad name: one line before any work
    results = {"seeds": seeds, "levels": [name for name, _ in LEVELS],
               "nets": args.nets, "scale": args.scale, "scenarios": {}}
    for name in names:
        results["scenarios"][name] = one_scenario(name, args, seeds, max_steps)
    out = Path(args.out)
    write_json(out / "results.json", ex.jsonable(results))
    write_text(out / "table.md", table(results) + "\n")
    print(f"wrote {out / 'results.json'} and {out / 'table.md'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
