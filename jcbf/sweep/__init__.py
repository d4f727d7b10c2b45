"""The fixed-CBF baseline: the best fixed (zeta, eta) by exhaustive grid search (paper, Sec. V).

Every combination of a (zeta, eta) grid is played on the same seeds, all P x S episodes in
ONE compiled call (:func:`jcbf.rollout.fixed_cbf_rollouts`: a vmap over parameter sets of a
vmap over seeds, never a Python loop over combinations); the combination with the highest
mean episode success wins (ties: higher mean SPL, then the lower index, see
:func:`best_index`).

The grid (:func:`parameter_grid`): zeta geometric (``np.geomspace``) over ``--zeta-range``,
eta linear (``np.linspace``) over ``--eta-range``, ``zeta_a = zeta_o = zeta`` and ``eta_a =
eta_o = eta``; rows in zeta-major order, row ``iz * num_eta + ie`` = (zetas[iz], etas[ie]).
The default 10 x 10 grid over [0.1, 10] x [1, 2] is the paper's 100 combinations. An axis
of size 1 needs ``LO == HI`` (its single value), and ``LO == HI`` needs size 1, so a grid
never holds duplicate or silently dropped values.

Seeds are ``first_seed, ..., first_seed + seeds - 1``; episode ``seed`` starts from
``jax.random.PRNGKey(seed)`` (:func:`jcbf.rollout.episode_keys`), the same layouts that
``python -m jcbf.rollout --seed`` plays. With ``--random-baseline`` the random-CBF baseline
(:class:`jcbf.rollout.RandomCBF`, parameters redrawn every 10 steps, policy key
``fold_in(PRNGKey(seed), 1)``) is played on the same seeds too.

Memory: the compiled call keeps every episode's full trajectory on the device, about
``P * S * (T + 1) * N * 11`` float32 values (positions, controls, CBF parameters, status,
reached, rewards), plus [P, S, T, N, N + M] pairwise distances while scoring. Measured for
the paper's 100 combinations x 20 seeds on narrow_passage (500 steps, 4 agents, 8
obstacles): XLA output buffers 164 MB, temporaries 518 MB, peak process RSS 1.3 GB on CPU
(``sweep.json`` records ``memory_bytes`` of every run). Shrink --grid or --seeds if it
does not fit.

CLI::

    python -m jcbf.sweep (--scenario NAME | --scenario-file F) [--zeta-range 0.1 10] \\
        [--eta-range 1 2] [--grid 10 10] [--seeds 20] [--first-seed 0] \\
        [--solver exact|osqp] [--max-steps N] [--random-baseline] --out DIR

writes, in DIR: ``sweep.json`` (mean and std of every metric per combination),
``best.json``, ``best_rollout.npz`` (the best combination's first-seed episode, DESIGN 4),
``heatmap.png``, ``config.json`` and, with --random-baseline, ``random.json``; progress goes
to stderr, and one JSON line (best combination, timings, output paths) last on stdout.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from jcbf import rollout
from jcbf.cli.common import cli_main
from jcbf.common.errors import InputError
from jcbf.common.files import atomic_write, check_writable
from jcbf.config import ETA_RANGE, SOLVERS, ZETA_RANGE, ControllerConfig, SolverConfig, to_jsonable
from jcbf.model import env
from jcbf.rollout import records
from jcbf.scenarios import Scenario, add_scenario_arguments, scenario_from_args, scenario_to_json

DEFAULT_GRID = (10, 10)  # the paper's 100 combinations
DEFAULT_SEEDS = 20  # the paper's "20 random initializations"
SEED_LIMIT = 2**32  # PRNGKey folds larger seeds onto smaller ones

OUTPUT_FILES = {
    "sweep": "sweep.json",
    "best": "best.json",
    "best_rollout": "best_rollout.npz",
    "heatmap": "heatmap.png",
    "config": "config.json",
}
RANDOM_FILE = "random.json"

GRID_ORDER = "zeta-major: row iz * num_eta + ie"
BEST_CRITERION = ("highest mean episode_success, then highest mean spl, then lowest index")

Log = Callable[[str], None]


# ---------------------------------------------------------------------------------------
# The grid
# ---------------------------------------------------------------------------------------


def _check_int(flag: str, value, minimum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < minimum:
        raise InputError(f"{flag} must be an integer >= {minimum}, got {value!r}")
    return int(value)


def _check_range(flag: str, axis: str, value: Sequence[float], size: int, minimum: float,
                 inclusive: bool, size_flag: str) -> tuple[float, float]:
    """(lo, hi) validated: finite, lo above the minimum, lo <= hi, lo == hi iff size 1."""
    bound = f">= {minimum:g}" if inclusive else f"> {minimum:g}"
    allowed = f"two finite numbers LO <= HI with LO {bound}"
    try:
        lo, hi = (float(v) for v in value)
    except (TypeError, ValueError):
        raise InputError(f"{flag} must be {allowed}, got {value!r}") from None
    ok = math.isfinite(lo) and math.isfinite(hi) and (lo >= minimum if inclusive else
                                                      lo > minimum)
    if not ok or lo > hi:
        raise InputError(f"{flag} must be {allowed}, got {lo:g} {hi:g}")
    if size == 1 and lo != hi:
        raise InputError(f"{flag} must have LO == HI for a grid of 1 {axis} value "
                         f"({size_flag} 1), got {lo:g} {hi:g}")
    if size > 1 and lo == hi:
        raise InputError(f"{flag} with LO == HI ({lo:g}) needs a grid of 1 {axis} value "
                         f"({size_flag} 1), got {size}")
    return lo, hi


def grid_axes(zeta_range: Sequence[float] = ZETA_RANGE, eta_range: Sequence[float] = ETA_RANGE,
              num_zeta: int = DEFAULT_GRID[0], num_eta: int = DEFAULT_GRID[1]
              ) -> tuple[np.ndarray, np.ndarray]:
    """The grid's axis values: zetas [num_zeta] geometric over zeta_range, etas [num_eta]
    linear over eta_range (float64, increasing). Bad input raises InputError naming the
    CLI flag (--grid, --zeta-range, --eta-range) and the allowed values."""
    num_zeta = _check_int("--grid (zeta count)", num_zeta, 1)
    num_eta = _check_int("--grid (eta count)", num_eta, 1)
    z_lo, z_hi = _check_range("--zeta-range", "zeta", zeta_range, num_zeta, 0.0, False,
                              "--grid")
    e_lo, e_hi = _check_range("--eta-range", "eta", eta_range, num_eta, 1.0, True, "--grid")
    return np.geomspace(z_lo, z_hi, num_zeta), np.linspace(e_lo, e_hi, num_eta)


def parameter_grid(zeta_range: Sequence[float] = ZETA_RANGE,
                   eta_range: Sequence[float] = ETA_RANGE, num_zeta: int = DEFAULT_GRID[0],
                   num_eta: int = DEFAULT_GRID[1]) -> np.ndarray:
    """CBF parameter sets [P, 4] = (zeta_a, zeta_o, eta_a, eta_o), P = num_zeta * num_eta.

    zeta_a = zeta_o = zetas[iz] (geometric), eta_a = eta_o = etas[ie] (linear), see
    :func:`grid_axes`; zeta-major: row ``iz * num_eta + ie``, so ``values.reshape(num_zeta,
    num_eta)`` of any per-row quantity is indexed [iz, ie]. float64; the defaults give the
    paper's 100 combinations over [0.1, 10] x [1, 2].
    """
    zetas, etas = grid_axes(zeta_range, eta_range, num_zeta, num_eta)
    z, e = np.meshgrid(zetas, etas, indexing="ij")
    z, e = z.reshape(-1), e.reshape(-1)
    return np.stack([z, z, e, e], axis=-1)


def check_seeds(first_seed: int, num_seeds: int) -> list[int]:
    """The seeds [first_seed, first_seed + num_seeds), all in [0, 2**32), or InputError."""
    num_seeds = _check_int("--seeds", num_seeds, 1)
    if isinstance(first_seed, bool) or not isinstance(first_seed, int | np.integer) or \
            not 0 <= first_seed < SEED_LIMIT:
        raise InputError(f"--first-seed must be an integer in [0, 2**32), got {first_seed!r}")
    last = int(first_seed) + num_seeds - 1
    if last >= SEED_LIMIT:
        raise InputError(f"--first-seed + --seeds - 1 must be < 2**32 (seeds are "
                         f"first-seed, first-seed + 1, ...), got {last}")
    return list(range(int(first_seed), last + 1))


# ---------------------------------------------------------------------------------------
# Running and scoring
# ---------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class SweepResult:
    """All combinations x seeds of one sweep.

    grid [P, 4] float64 (the parameter sets, played in float32); seeds, S ints;
    metrics: name -> [P, S] NumPy arrays (every key of
    :func:`jcbf.rollout.trajectory_metrics`); trajectories: a
    :class:`jcbf.rollout.Trajectory` with leading axes [P, S] (device arrays); params: the
    EnvParams used; num_steps: the static episode cap; compile_s, run_s: seconds to
    compile the one call and to run it (after compilation); memory_bytes: XLA's argument,
    output and temp buffer sizes of the call (None if the backend does not say).
    """

    grid: np.ndarray
    seeds: tuple[int, ...]
    metrics: dict[str, np.ndarray]
    trajectories: rollout.Trajectory
    params: env.EnvParams
    num_steps: int
    compile_s: float
    run_s: float
    memory_bytes: dict[str, int] | None = None

    @property
    def summary(self) -> dict[str, dict[str, np.ndarray]]:
        return sweep_summary(self.metrics)

    def trajectory(self, index: int, seed_index: int = 0) -> rollout.Trajectory:
        """One episode: combination `index`, seed `seeds[seed_index]`."""
        return jax.tree.map(lambda x: x[index, seed_index], self.trajectories)


@dataclasses.dataclass(frozen=True)
class RandomResult:
    """The random-CBF baseline on S seeds: metrics name -> [S]; trajectories [S]; period;
    compile_s, run_s as in :class:`SweepResult`."""

    seeds: tuple[int, ...]
    metrics: dict[str, np.ndarray]
    trajectories: rollout.Trajectory
    period: int
    compile_s: float
    run_s: float


def _memory_bytes(compiled) -> dict[str, int] | None:
    """XLA's buffer sizes of a compiled call (argument, output, temp), if it reports them."""
    try:
        stats = compiled.memory_analysis()
    except Exception:  # not every backend implements it
        return None
    if stats is None:
        return None
    names = ("argument", "output", "temp")
    return {n: int(getattr(stats, f"{n}_size_in_bytes", -1)) for n in names}


def _timed_call(jitted, args: tuple, static: dict, log: Log | None, what: str):
    """Compile `jitted` for `args` ahead of time, then run it.

    Returns (outputs, compile_s, run_s, memory bytes or None)."""
    if log:
        log(f"compiling {what}...")
    start = time.perf_counter()
    compiled = jitted.lower(*args, **static).compile()
    compile_s = time.perf_counter() - start
    if log:
        log(f"running {what}...")
    start = time.perf_counter()
    out = jax.block_until_ready(compiled(*args))
    run_s = time.perf_counter() - start
    return out, compile_s, run_s, _memory_bytes(compiled)


def _env_params(scenario: Scenario, config: ControllerConfig, max_steps: int | None):
    if max_steps is not None:
        _check_int("--max-steps", max_steps, 1)
    return env.make_env_params(scenario, config, max_steps=max_steps)


def _episodes(scenario, seeds, config, max_steps):
    """(seeds as ints, EnvParams, episode length, reset keys [S]) shared by both runners."""
    seeds = tuple(int(s) for s in seeds)
    if not seeds:
        raise ValueError("seeds must not be empty")
    params = _env_params(scenario, config, max_steps)
    return seeds, params, int(params.max_steps), rollout.episode_keys(seeds)


def run_sweep(scenario: Scenario, grid, seeds: Sequence[int],
              config: ControllerConfig = ControllerConfig(), max_steps: int | None = None,
              *, log: Log | None = None) -> SweepResult:
    """Play every parameter set of `grid` [P, 4] on every seed, in one compiled call.

    Uses :data:`jcbf.rollout.compiled_fixed_cbf_rollouts` with keys
    ``episode_keys(seeds)``, compiled ahead of time (``lower(...).compile()``) so that
    compile_s and run_s are measured separately. `max_steps` overrides the scenario's
    episode cap. `log`, if given, receives one-line progress messages.
    """
    grid = np.asarray(grid, np.float64)
    if grid.ndim != 2 or grid.shape[1] != 4 or grid.shape[0] == 0:
        raise ValueError(f"grid must have shape [P, 4] with P >= 1, got {grid.shape}")
    seeds, params, num_steps, keys = _episodes(scenario, seeds, config, max_steps)
    what = f"{grid.shape[0]} x {len(seeds)} episodes of up to {num_steps} steps"
    (traj, metrics), compile_s, run_s, memory = _timed_call(
        rollout.compiled_fixed_cbf_rollouts, (keys, params, jnp.asarray(grid, jnp.float32)),
        {"num_steps": num_steps}, log, what)
    return SweepResult(grid=grid, seeds=seeds,
                       metrics={k: np.asarray(v) for k, v in metrics.items()},
                       trajectories=traj, params=params, num_steps=num_steps,
                       compile_s=compile_s, run_s=run_s, memory_bytes=memory)


def run_random_baseline(scenario: Scenario, seeds: Sequence[int],
                        config: ControllerConfig = ControllerConfig(),
                        max_steps: int | None = None, period: int = rollout.RANDOM_CBF_PERIOD,
                        *, log: Log | None = None) -> RandomResult:
    """The random-CBF baseline on `seeds`: the same layouts as :func:`run_sweep`, policy
    keys :func:`jcbf.rollout.random_policy_keys` (``fold_in(PRNGKey(seed), 1)``)."""
    seeds, params, num_steps, keys = _episodes(scenario, seeds, config, max_steps)
    policy_keys = rollout.random_policy_keys(seeds)
    what = f"{len(seeds)} random-CBF episodes of up to {num_steps} steps"
    (traj, metrics), compile_s, run_s, _ = _timed_call(
        rollout.compiled_random_cbf_rollouts, (keys, policy_keys, params),
        {"num_steps": num_steps, "period": period}, log, what)
    return RandomResult(seeds=seeds, metrics={k: np.asarray(v) for k, v in metrics.items()},
                        trajectories=traj, period=period, compile_s=compile_s, run_s=run_s)


def sweep_summary(metrics: Mapping[str, np.ndarray]) -> dict[str, dict[str, np.ndarray]]:
    """Per-combination mean and (population) std over seeds.

    metrics: name -> [P, S]. Returns ``{name: {"mean": [P], "std": [P]}}`` (float64), the
    per-combination counterpart of :func:`jcbf.rollout.metrics.summarize`.
    """
    out = {}
    for name, values in metrics.items():
        arr = np.asarray(values, np.float64)
        if arr.ndim != 2 or arr.shape[1] == 0:
            raise ValueError(f"metric '{name}' must have shape [P, S] with S >= 1, "
                             f"got {arr.shape}")
        out[name] = {"mean": arr.mean(axis=1), "std": arr.std(axis=1)}
    return out


def best_index(summary: Mapping[str, Mapping[str, Any]]) -> int:
    """Index of the best combination in a :func:`sweep_summary`.

    Highest mean ``episode_success``; ties (exactly equal means) go to the higher mean
    ``spl``, then to the lower index. NaN means rank below every number.
    """
    success = np.asarray(summary["episode_success"]["mean"], np.float64).reshape(-1)
    spl = np.asarray(summary["spl"]["mean"], np.float64).reshape(-1)
    if success.shape != spl.shape or success.size == 0:
        raise ValueError(f"episode_success and spl means must be equal, non-empty [P], got "
                         f"{success.shape} and {spl.shape}")
    success = np.where(np.isnan(success), -np.inf, success)
    spl = np.where(np.isnan(spl), -np.inf, spl)
    # lexsort: the last key is the primary one; ascending, so negate to prefer high values.
    order = np.lexsort((np.arange(success.size), -spl, -success))
    return int(order[0])


def _json_float(x) -> float | None:
    x = float(x)
    return x if math.isfinite(x) else None


def sweep_entries(grid: np.ndarray, summary: Mapping[str, Mapping[str, np.ndarray]]
                  ) -> list[dict[str, Any]]:
    """One JSON-ready entry per combination: index, zeta, eta, cbf_params [4], mean, std
    (metric -> float; a non-finite value becomes null)."""
    entries = []
    for p, theta in enumerate(np.asarray(grid, np.float64)):
        entries.append({
            "index": p,
            "zeta": float(theta[0]),
            "eta": float(theta[2]),
            "cbf_params": [float(v) for v in theta],
            "mean": {k: _json_float(v["mean"][p]) for k, v in summary.items()},
            "std": {k: _json_float(v["std"][p]) for k, v in summary.items()},
        })
    return entries


def write_sweep(result: SweepResult, out: str | Path, *, scenario_name: str, zetas, etas,
                zeta_range: Sequence[float] = ZETA_RANGE, eta_range: Sequence[float] = ETA_RANGE,
                solver: str = "exact") -> tuple[list[dict[str, Any]], int]:
    """Write a grid sweep's outputs into `out`: sweep.json, best.json, best_rollout.npz (the
    best combination's first-seed episode) and heatmap.png.

    `result` must come from :func:`run_sweep` on ``parameter_grid(zeta_range, eta_range,
    len(zetas), len(etas))`` (zetas, etas from :func:`grid_axes`). Returns (the entries of
    :func:`sweep_entries`, the best index of :func:`best_index`).
    """
    from jcbf.plot.sweep import plot_sweep_heatmap

    out = Path(out)
    zetas, etas = np.asarray(zetas, np.float64), np.asarray(etas, np.float64)
    num_zeta, num_eta = zetas.size, etas.size
    if result.grid.shape[0] != num_zeta * num_eta:
        raise ValueError(f"the sweep has {result.grid.shape[0]} combinations, the axes "
                         f"{num_zeta} x {num_eta}")
    seeds = list(result.seeds)
    summary = result.summary
    entries = sweep_entries(result.grid, summary)
    best = best_index(summary)
    sweep = {
        "scenario": scenario_name,
        "seeds": seeds,
        "grid": [num_zeta, num_eta],
        "grid_order": GRID_ORDER,
        "zeta_range": [float(v) for v in zeta_range],
        "eta_range": [float(v) for v in eta_range],
        "zetas": zetas.tolist(),
        "etas": etas.tolist(),
        "solver": solver,
        "max_steps": result.num_steps,
        "compile_s": result.compile_s,
        "run_s": result.run_s,
        "episodes": result.grid.shape[0] * len(seeds),
        "memory_bytes": result.memory_bytes,
        "metrics": sorted(summary),
        "best_index": best,
        "results": entries,
    }
    _write_json(out / OUTPUT_FILES["sweep"], sweep, "sweep file")
    best_entry = {**entries[best], "criterion": BEST_CRITERION, "scenario": scenario_name,
                  "seeds": seeds, "rollout_seed": seeds[0]}
    _write_json(out / OUTPUT_FILES["best"], best_entry, "best file")
    records.save_rollout(out / OUTPUT_FILES["best_rollout"],
                         rollout.to_record(result.trajectory(best, 0), result.params))
    iz, ie = divmod(best, num_eta)
    plot_sweep_heatmap(
        zetas, etas, summary["episode_success"]["mean"].reshape(num_zeta, num_eta),
        summary["spl"]["mean"].reshape(num_zeta, num_eta), out / OUTPUT_FILES["heatmap"],
        best=(iz, ie),
        title=f"{scenario_name}: fixed CBF grid search, {len(seeds)} seeds ({solver})")
    return entries, best


# ---------------------------------------------------------------------------------------
# CLI
# ---------------------------------------------------------------------------------------


class _Parser(argparse.ArgumentParser):
    """Usage errors become InputError, hence one line on stderr and exit 2 via cli_main."""

    def error(self, message):
        raise InputError(message)


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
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
    parser.add_argument("--random-baseline", action="store_true",
                        help="also play the random-CBF baseline (parameters redrawn every "
                             f"{rollout.RANDOM_CBF_PERIOD} steps) on the same seeds: "
                             f"{RANDOM_FILE}")
    parser.add_argument("--out", required=True, metavar="DIR", help="output folder")
    return parser


def _log(message: str) -> None:
    print(message, file=sys.stderr, flush=True)


def _write_json(path: Path, data: Any, what: str) -> Path:
    text = json.dumps(data, indent=2, sort_keys=True, allow_nan=False) + "\n"
    return atomic_write(path, lambda fh: fh.write(text.encode("utf-8")), what)


def _summary_json(metrics: Mapping[str, np.ndarray]) -> dict[str, dict[str, float | None]]:
    flat = {k: np.asarray(v, np.float64).reshape(-1) for k, v in metrics.items()}
    return {"mean": {k: _json_float(v.mean()) for k, v in flat.items()},
            "std": {k: _json_float(v.std()) for k, v in flat.items()}}


@cli_main
def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    num_zeta, num_eta = args.grid
    zetas, etas = grid_axes(args.zeta_range, args.eta_range, num_zeta, num_eta)
    grid = parameter_grid(args.zeta_range, args.eta_range, num_zeta, num_eta)
    seeds = check_seeds(args.first_seed, args.seeds)
    if args.max_steps is not None:
        _check_int("--max-steps", args.max_steps, 1)
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise InputError(f"--out '{out}' exists and is not a folder")
    check_writable(out / OUTPUT_FILES["sweep"], "sweep output (--out)")
    scenario = scenario_from_args(args)
    config = ControllerConfig(solver=SolverConfig(name=args.solver))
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
        "best_criterion": BEST_CRITERION,
    }
    _write_json(paths["config"], resolved, "config file")

    result = run_sweep(scenario, grid, seeds, config, args.max_steps, log=_log)
    episodes = len(grid) * len(seeds)
    _log(f"done: {episodes} episodes, compile {result.compile_s:.1f} s, "
         f"run {result.run_s:.1f} s")
    entries, best = write_sweep(result, out, scenario_name=scenario.name, zetas=zetas,
                                etas=etas, zeta_range=args.zeta_range,
                                eta_range=args.eta_range, solver=args.solver)

    printed = {
        "best": {k: entries[best][k] for k in ("index", "zeta", "eta", "cbf_params")},
        "best_episode_success": entries[best]["mean"]["episode_success"],
        "best_spl": entries[best]["mean"]["spl"],
        "compile_s": round(result.compile_s, 3),
        "run_s": round(result.run_s, 3),
        "episodes": episodes,
        "outputs": {name: str(path) for name, path in paths.items()},
    }
    if args.random_baseline:
        rand = run_random_baseline(scenario, seeds, config, args.max_steps, log=_log)
        random_path = out / RANDOM_FILE
        _write_json(random_path, {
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
            **_summary_json(rand.metrics),
        }, "random-baseline file")
        printed["outputs"]["random"] = str(random_path)
        printed["random_compile_s"] = round(rand.compile_s, 3)
        printed["random_run_s"] = round(rand.run_s, 3)
    print(json.dumps(printed, sort_keys=True))
    return 0


if __name__ == "__main__":
    sys.exit(main())
