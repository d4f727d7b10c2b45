"""Fixed CBFs on the reciprocal rows split by priority (issue 26): does an order the pair
agrees on break `narrow_passage`'s jam, without any learning?

    python experiments/priority_shares.py [--scenarios narrow_passage,ordering_passage]
        [--zetas 0.3,1,3] [--sharpness 0,50] [--seeds 20] [--out results/priority_shares]
        [--quick]

Per scenario and sharpness k: every fixed gain (zeta_a, zeta_o) of the grid (eta 1) with
:class:`jcbf.policies.PriorityShareCBF` on the reciprocal rows (priorities drawn at
reset, ``s_ij = sigmoid(k (prio_i - prio_j))``; k = 0 is the reciprocal model), played on
the search seeds 1000..; the best by episode success, then fewer deep collisions, then
agents reaching; that one on the test seeds 0.. (the table). Mean action: nothing here
is sampled.

Writes in OUT: results.json (every grid point on the search seeds, the chosen one's test
episodes), table.md.
"""

from __future__ import annotations

import itertools
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from jcbf import paper as ex
from jcbf.cli.common import Parser, cli_main
from jcbf.common.errors import InputError
from jcbf.common.files import write_json, write_text
from jcbf.config import ControllerConfig
from jcbf.model import env
from jcbf.paper.seeds import split_seeds
from jcbf.policies import PriorityShareCBF
from jcbf.rollout.runner import compiled_episodes
from jcbf.rollout.scan import episode_keys
from jcbf.scenarios import get_scenario, scenario_list

SCENARIOS = ("narrow_passage", "ordering_passage")
METRICS = ("episode_success", "success", "deep_collisions", "spl", "pct_speed")


def play(params, seeds, gains, sharpness, num_steps):
    """Per-episode DESIGN-2 metrics [S] of one PriorityShareCBF on `seeds`."""
    policy = PriorityShareCBF(jnp.asarray(gains, jnp.float32), jnp.asarray(sharpness,
                                                                           jnp.float32))
    _, metrics = jax.device_get(compiled_episodes(episode_keys(seeds), params, policy,
                                                  num_steps))
    return {m: np.asarray(metrics[m], np.float64) for m in METRICS}


def choose(points):
    """Index of the best grid point: episode success, then fewer deep collisions, then
    agents reaching (search-seed means)."""
    return max(range(len(points)), key=lambda i: (points[i]["episode_success"],
                                                  -points[i]["deep_collisions"],
                                                  points[i]["success"]))


def parse_floats(name: str, text: str, low: float, inclusive: bool) -> list[float]:
    try:
        values = [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise InputError.for_field(name, f"must be numbers joined by ',', got {text!r}") from None
    bad = [v for v in values if not np.isfinite(v) or v < low or (v == low and not inclusive)]
    if not values or bad:
        bound = f">= {low:g}" if inclusive else f"> {low:g}"
        raise InputError.for_field(name, f"must be finite numbers {bound}, got {text!r}")
    return values


@cli_main
def main(argv: list[str] | None = None) -> int:
    parser = Parser(prog="python experiments/priority_shares.py",
                    description=__doc__.split("\n\n")[0])
    parser.add_argument("--scenarios", default=",".join(SCENARIOS))
    parser.add_argument("--zetas", default="0.3,1,3", help="grid of zeta_a and of zeta_o")
    parser.add_argument("--sharpness", default="0,50", help="k of the priority split")
    parser.add_argument("--seeds", type=int, default=20)
    parser.add_argument("--out", default="results/priority_shares")
    parser.add_argument("--quick", action="store_true", help="smoke test: tiny everything")
    args = parser.parse_args(argv)
    zetas = parse_floats("zetas", args.zetas, 0.0, inclusive=False)
    sharpness = parse_floats("sharpness", args.sharpness, 0.0, inclusive=True)
    if args.seeds < 1:
        raise InputError.for_field("seeds", "must be >= 1")
    names = scenario_list(args.scenarios)
    search, test = split_seeds(2 if args.quick else args.seeds)
    if args.quick:
        zetas = zetas[:1]
    config = ControllerConfig(neighbour_model="reciprocal", draw_priorities=True)
    results, rows = {}, []
    for name in names:
        scenario = get_scenario(name)
        params = env.make_env_params(scenario, config)
        steps = 20 if args.quick else scenario.max_steps
        results[name] = {}
        for k in sharpness:
            points = []
            for za, zo in itertools.product(zetas, zetas):
                got = play(params, search, (za, zo, 1.0, 1.0), k, steps)
                points.append({"zeta_a": za, "zeta_o": zo,
                               **{m: float(v.mean()) for m, v in got.items()}})
            best = points[choose(points)]
            tested = play(params, test, (best["zeta_a"], best["zeta_o"], 1.0, 1.0), k,
                          steps)
            ex.log(f"{name}, k = {k:g}: best (zeta_a, zeta_o) = ({best['zeta_a']:g}, "
                   f"{best['zeta_o']:g}); test episode success "
                   f"{tested['episode_success'].mean():.2f}, agents reaching "
                   f"{tested['success'].mean():.2f}")
            results[name][f"{k:g}"] = {"search_seeds": search, "test_seeds": test,
                                       "search": points, "best": best,
                                       "test": {m: v.tolist() for m, v in tested.items()}}
            rows.append([name, f"{k:g}", f"({best['zeta_a']:g}, {best['zeta_o']:g})"]
                        + [f"{tested[m].mean():.2f} ± {tested[m].std():.2f}"
                           for m in METRICS])
    header = ["scenario", "sharpness k", "best (zeta_a, zeta_o), eta 1", "episode success",
              "agents reaching", "deep collisions", "SPL", "PCTSpeed"]
    out = Path(args.out)
    write_json(out / "results.json", {"zetas": zetas, "sharpness": sharpness,
                                      "scenarios": results})
    write_text(out / "table.md", ex.markdown_table(header, rows) + "\n")
    print(f"wrote {out / 'results.json'} and {out / 'table.md'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
