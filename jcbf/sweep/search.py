"""Running the grid search and the random-CBF baseline, and ranking the combinations.

Every combination of a grid is played on the same seeds, all P x S episodes in ONE
compiled call (the batched runner of :mod:`jcbf.rollout.runner`: a vmap over parameter
sets of a vmap over seeds, never a Python loop over combinations). Episode ``seed``
starts from ``jax.random.PRNGKey(seed)`` (:func:`jcbf.rollout.episode_keys`), the same
layouts that ``python -m jcbf.rollout --seed`` plays. The random-CBF baseline
(:class:`jcbf.policies.RandomCBF`, policy key ``fold_in(PRNGKey(seed), 1)``) plays the
same seeds.

Memory: the compiled call keeps every episode's full trajectory on the device, about
``P * S * (T + 1) * N * 11`` float32 values (positions, controls, CBF parameters, status,
reached, rewards), plus [P, S, T, N, N + M] pairwise distances while scoring. Measured for
the paper's 100 combinations x 20 seeds on narrow_passage (500 steps, 4 agents, 8
obstacles): XLA output buffers 164 MB, temporaries 518 MB, peak process RSS 1.3 GB on CPU
(``sweep.json`` records ``memory_bytes`` of every run). Shrink the grid or the seeds if
it does not fit.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from jcbf.common.errors import InputError
from jcbf.common.validate import check_int, check_number
from jcbf.config import ControllerConfig
from jcbf.model import env
from jcbf.policies import RANDOM_CBF_PERIOD
from jcbf.rollout.runner import compiled_fixed_cbf_rollouts, compiled_random_cbf_rollouts
from jcbf.rollout.scan import Trajectory, episode_keys, random_policy_keys
from jcbf.scenarios import Scenario

Log = Callable[[str], None]


@dataclasses.dataclass(frozen=True)
class SweepResult:
    """All combinations x seeds of one sweep.

    grid [P, 4] float64 (the parameter sets, played in float32); seeds, S ints;
    metrics: name -> [P, S] NumPy arrays (every key of
    :func:`jcbf.rollout.trajectory_metrics`); trajectories: a
    :class:`jcbf.rollout.scan.Trajectory` with leading axes [P, S] (device arrays);
    params: the EnvParams used; num_steps: the static episode cap; compile_s, run_s:
    seconds to compile the one call and to run it (after compilation); memory_bytes: XLA's
    argument, output and temp buffer sizes of the call (None if the backend does not say).
    """

    grid: np.ndarray
    seeds: tuple[int, ...]
    metrics: dict[str, np.ndarray]
    trajectories: Trajectory
    params: env.EnvParams
    num_steps: int
    compile_s: float
    run_s: float
    memory_bytes: dict[str, int] | None = None

    @property
    def summary(self) -> dict[str, dict[str, np.ndarray]]:
        return sweep_summary(self.metrics)

    def trajectory(self, index: int, seed_index: int = 0) -> Trajectory:
        """One episode: combination `index`, seed `seeds[seed_index]`."""
        return jax.tree.map(lambda x: x[index, seed_index], self.trajectories)


@dataclasses.dataclass(frozen=True)
class RandomResult:
    """The random-CBF baseline on S seeds: metrics name -> [S]; trajectories [S]; period;
    compile_s, run_s as in :class:`SweepResult`."""

    seeds: tuple[int, ...]
    metrics: dict[str, np.ndarray]
    trajectories: Trajectory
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


def _episodes(scenario, seeds, config, max_steps):
    """(seeds as ints, EnvParams, episode length, reset keys [S]) shared by both runners."""
    seeds = tuple(int(s) for s in seeds)
    if not seeds:
        raise ValueError("seeds must not be empty")
    if max_steps is not None:
        check_int("max_steps", max_steps, 1)
    params = env.make_env_params(scenario, config, max_steps=max_steps)
    return seeds, params, int(params.max_steps), episode_keys(seeds)


def run_sweep(scenario: Scenario, grid, seeds: Sequence[int],
              config: ControllerConfig = ControllerConfig(), max_steps: int | None = None,
              *, log: Log | None = None) -> SweepResult:
    """Play every parameter set of `grid` [P, 4] on every seed, in one compiled call.

    Uses :data:`jcbf.rollout.runner.compiled_fixed_cbf_rollouts` with keys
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
        compiled_fixed_cbf_rollouts, (keys, params, jnp.asarray(grid, jnp.float32)),
        {"num_steps": num_steps}, log, what)
    return SweepResult(grid=grid, seeds=seeds,
                       metrics={k: np.asarray(v) for k, v in metrics.items()},
                       trajectories=traj, params=params, num_steps=num_steps,
                       compile_s=compile_s, run_s=run_s, memory_bytes=memory)


def run_random_baseline(scenario: Scenario, seeds: Sequence[int],
                        config: ControllerConfig = ControllerConfig(),
                        max_steps: int | None = None, period: int = RANDOM_CBF_PERIOD,
                        *, log: Log | None = None) -> RandomResult:
    """The random-CBF baseline on `seeds`: the same layouts as :func:`run_sweep`, policy
    keys :func:`jcbf.rollout.random_policy_keys` (``fold_in(PRNGKey(seed), 1)``)."""
    seeds, params, num_steps, keys = _episodes(scenario, seeds, config, max_steps)
    policy_keys = random_policy_keys(seeds)
    what = f"{len(seeds)} random-CBF episodes of up to {num_steps} steps"
    (traj, metrics), compile_s, run_s, _ = _timed_call(
        compiled_random_cbf_rollouts, (keys, policy_keys, params),
        {"num_steps": num_steps, "period": period}, log, what)
    return RandomResult(seeds=seeds, metrics={k: np.asarray(v) for k, v in metrics.items()},
                        trajectories=traj, period=period, compile_s=compile_s, run_s=run_s)


# How a sweep picks its best combination (RANKS): "collision-free" (among the combinations
# none of whose episodes overlaps deeper than the tolerance) or "success" (among all).
RANKS = ("collision-free", "success")
# Overlaps shallower than this (m) are the integration error of one discrete step at the
# CBF boundary, not a collision (as for metrics.DEEP_COLLISION_DEPTH).
COLLISION_TOLERANCE = 1e-3


def sweep_summary(metrics: Mapping[str, np.ndarray]) -> dict[str, dict[str, np.ndarray]]:
    """Per-combination mean, (population) std and minimum over seeds.

    metrics: name -> [P, S]. Returns ``{name: {"mean": [P], "std": [P], "min": [P]}}``
    (float64), the per-combination counterpart of :func:`jcbf.rollout.metrics.summarize`;
    the minimum of ``min_clearance`` is the deepest overlap of any episode (negated).
    """
    out = {}
    for name, values in metrics.items():
        arr = np.asarray(values, np.float64)
        if arr.ndim != 2 or arr.shape[1] == 0:
            raise ValueError(f"metric '{name}' must have shape [P, S] with S >= 1, "
                             f"got {arr.shape}")
        out[name] = {"mean": arr.mean(axis=1), "std": arr.std(axis=1), "min": arr.min(axis=1)}
    return out


def check_rank(rank: str, tolerance: float) -> None:
    """ValueError naming ``rank`` or ``collision_tolerance`` (a length in m, >= 0)."""
    if rank not in RANKS:
        raise InputError.for_field("rank", f"must be one of {RANKS}, got {rank!r}")
    check_number("collision_tolerance", tolerance, minimum=0.0)


def collision_free(summary: Mapping[str, Mapping[str, Any]],
                   tolerance: float = COLLISION_TOLERANCE) -> np.ndarray:
    """[P] bool: no episode of the combination overlaps deeper than `tolerance` (m), i.e.
    the minimum over seeds of ``min_clearance`` is >= -tolerance (NaN counts as not)."""
    worst = np.asarray(summary["min_clearance"]["min"], np.float64).reshape(-1)
    return np.nan_to_num(worst, nan=-np.inf) >= -tolerance


def best_index(summary: Mapping[str, Mapping[str, Any]], rank: str = "success",
               tolerance: float = COLLISION_TOLERANCE) -> int | None:
    """Index of the best combination in a :func:`sweep_summary`, by `rank` (RANKS).

    Highest mean ``episode_success``; ties (exactly equal means) go to the higher mean
    ``spl``, then to the lower index. NaN means rank below every number. With
    ``rank="collision-free"`` only the :func:`collision_free` combinations compete, and
    None is returned when there is none.
    """
    check_rank(rank, tolerance)
    success = np.asarray(summary["episode_success"]["mean"], np.float64).reshape(-1)
    spl = np.asarray(summary["spl"]["mean"], np.float64).reshape(-1)
    if success.shape != spl.shape or success.size == 0:
        raise ValueError(f"episode_success and spl means must be equal, non-empty [P], got "
                         f"{success.shape} and {spl.shape}")
    eligible = (collision_free(summary, tolerance) if rank == "collision-free"
                else np.ones(success.shape, bool))
    if eligible.shape != success.shape:
        raise ValueError(f"min_clearance must have the shape of the means {success.shape}, "
                         f"got {eligible.shape}")
    if not eligible.any():
        return None
    success = np.where(np.isnan(success), -np.inf, success)
    spl = np.where(np.isnan(spl), -np.inf, spl)
    # lexsort: the last key is the primary one; ascending, so negate to prefer high values.
    order = np.lexsort((np.arange(success.size), -spl, -success, ~eligible))
    return int(order[0])
