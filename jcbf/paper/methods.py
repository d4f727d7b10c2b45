"""The methods of an experiment on shared seeds: the online CBF, fixed CBFs (several in
one compiled call), the random-CBF baseline, a sweep's combination. Each gives an
:class:`Evaluation` (per-episode metrics and trajectories of the same seeds, hence the
same layouts), written as an eval folder in the format of ``python -m jcbf.evaluate``.

Every method of one experiment uses the controller settings of the run being evaluated
(solver, reward shaping; the reward only enters the ``return`` metric), so the fixed and
random baselines play exactly the layouts and the dynamics the online policy plays.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Mapping, Sequence
from pathlib import Path

import jax
import numpy as np

from jcbf.baselines import orca
from jcbf.config import ControllerConfig
from jcbf.evaluate import write_evaluation as write_evaluation_folder
from jcbf.model import env
from jcbf.paper.runs import TrainedPolicy
from jcbf.policies import RANDOM_CBF_PERIOD
from jcbf.rollout import metrics
from jcbf.rollout.runner import compiled_perception_episodes, online_episodes, random_episodes
from jcbf.rollout.scan import Trajectory, episode_keys, to_record
from jcbf.scenarios import Scenario
from jcbf.sweep import SweepResult, run_sweep


@dataclasses.dataclass(frozen=True)
class Evaluation:
    """One method's episodes on a list of seeds.

    method: its name in results and file names ("online", "fixed_min", ...); policy:
    "online", "fixed" or "random"; metrics: name -> [S] per-episode values (DESIGN 2);
    trajectories: Trajectory with leading axis [S] (untrimmed); env_params: of the
    episodes; cbf_params: the fixed (zeta_a, zeta_o, eta_a, eta_o), else None; orca:
    ORCA's parameters for policy "orca".
    """

    method: str
    policy: str
    seeds: tuple[int, ...]
    metrics: dict[str, np.ndarray]
    trajectories: Trajectory
    env_params: env.EnvParams
    cbf_params: tuple[float, ...] | None = None
    wall_s: float | None = None
    orca: dict | None = None  # ORCA's searched parameters, for policy "orca"

    @property
    def summary(self) -> dict[str, dict[str, float]]:
        """Mean and std over the seeds of every metric (:func:`jcbf.rollout.metrics.summarize`)."""
        return metrics.summarize(self.metrics)

    def record(self, seed: int) -> dict[str, np.ndarray]:
        """The DESIGN-4 record of the episode of `seed`."""
        index = self.seeds.index(int(seed))
        record = to_record(jax.tree.map(lambda x: x[index], self.trajectories),
                           self.env_params)
        if self.policy == "orca":
            record["controller"] = np.asarray(orca.CONTROLLER)
        return record


def experiment_env_params(scenario: Scenario, controller: ControllerConfig,
                          max_steps: int | None = None) -> env.EnvParams:
    return env.make_env_params(scenario, controller, max_steps=max_steps)


def _numpy_metrics(batch) -> dict[str, np.ndarray]:
    return {k: np.asarray(v) for k, v in jax.device_get(batch).items()}


def evaluate_online(policy: TrainedPolicy, scenario: Scenario, seeds: Sequence[int],
                    max_steps: int | None = None, method: str = "online") -> Evaluation:
    """The trained policy (mean parameters) on `seeds`, in one compiled call."""
    seeds = tuple(int(s) for s in seeds)
    params = experiment_env_params(scenario, policy.controller, max_steps)
    start = time.perf_counter()
    trajs, per_episode = jax.block_until_ready(
        online_episodes(policy.net_params, policy.policy, params, seeds))
    return Evaluation(method=method, policy="online", seeds=seeds,
                      metrics=_numpy_metrics(per_episode), trajectories=trajs,
                      env_params=params, wall_s=time.perf_counter() - start)


def evaluate_fixed(scenario: Scenario, cbf_params: Mapping[str, Sequence[float]],
                   seeds: Sequence[int], controller: ControllerConfig = ControllerConfig(),
                   max_steps: int | None = None) -> dict[str, Evaluation]:
    """Fixed CBFs, method name -> (zeta_a, zeta_o, eta_a, eta_o), on `seeds`: all of them
    in one compiled call (:func:`jcbf.sweep.run_sweep` on those parameter sets)."""
    names = list(cbf_params)
    if not names:
        raise ValueError("cbf_params must name at least one parameter set")
    grid = np.stack([np.asarray(cbf_params[n], np.float64).reshape(4) for n in names])
    result = run_sweep(scenario, grid, seeds, controller, max_steps)
    return {name: evaluation_from_sweep(result, p, name) for p, name in enumerate(names)}


def evaluation_from_sweep(result: SweepResult, index: int,
                          method: str = "best_fixed") -> Evaluation:
    """Combination `index` of a sweep, as an Evaluation on the sweep's seeds."""
    share = result.run_s / max(len(result.grid), 1)  # of the one compiled call
    return Evaluation(
        method=method, policy="fixed", seeds=tuple(result.seeds),
        metrics={k: np.asarray(v[index]) for k, v in result.metrics.items()},
        trajectories=jax.tree.map(lambda x: x[index], result.trajectories),
        env_params=result.params,
        cbf_params=tuple(float(v) for v in result.grid[index]), wall_s=share)


def evaluate_random(scenario: Scenario, seeds: Sequence[int],
                    controller: ControllerConfig = ControllerConfig(),
                    max_steps: int | None = None, method: str = "random") -> Evaluation:
    """The random-CBF baseline on `seeds` (:func:`jcbf.rollout.random_episodes`)."""
    seeds = tuple(int(s) for s in seeds)
    params = experiment_env_params(scenario, controller, max_steps)
    start = time.perf_counter()
    trajs, per_episode = jax.block_until_ready(random_episodes(params, seeds))
    return Evaluation(method=method, policy="random", seeds=seeds,
                      metrics=_numpy_metrics(per_episode), trajectories=trajs,
                      env_params=params, wall_s=time.perf_counter() - start)


def evaluate_orca(scenario: Scenario, search_seeds: Sequence[int], test_seeds: Sequence[int],
                  max_steps: int | None = None, log=None) -> Evaluation | None:
    """ORCA (:mod:`jcbf.baselines.orca`) searched on `search_seeds` (collision-free first,
    like the fixed CBF) and played on `test_seeds`, as method ``orca``; None, with one
    line through `log`, when the optional extra pyrvo is not installed."""
    if not orca.available():
        if log is not None:
            log(f"skipping the ORCA row: {orca.INSTALL_HINT}")
        return None
    params = experiment_env_params(scenario, ControllerConfig(), max_steps)
    best, _ = orca.search(params, search_seeds)
    start = time.perf_counter()
    trajs, per_episode = orca.orca_episodes(params, [int(s) for s in test_seeds], best)
    if log is not None:
        log(f"{scenario.name}: ORCA searched on {len(search_seeds)} seeds: "
            f"{dataclasses.asdict(best)}")
    return Evaluation(method="orca", policy="orca", seeds=tuple(int(s) for s in test_seeds),
                      metrics=per_episode, trajectories=trajs, env_params=params,
                      wall_s=time.perf_counter() - start, orca=dataclasses.asdict(best))


def write_evaluation(ev: Evaluation, out_dir: str | Path, meta: Mapping | None = None,
                     figures: int = 0) -> dict:
    """An eval folder for one method (eval.json, episode_SSS.npz, the format of
    ``python -m jcbf.evaluate``); eval.json also records method, policy and cbf_params."""
    meta = {**(meta or {}), "method": ev.method, "policy": ev.policy,
            "cbf_params": None if ev.cbf_params is None else list(ev.cbf_params),
            "max_steps": int(ev.env_params.max_steps)}
    if ev.policy == "online":
        meta["deterministic"] = True  # the policy's mean parameters
    if ev.policy == "random":
        meta.update(period=RANDOM_CBF_PERIOD,
                    policy_key="jax.random.fold_in(jax.random.PRNGKey(seed), 1)")
    record_keys = None
    if ev.policy == "orca":
        meta["orca"] = ev.orca
        record_keys = {"controller": orca.CONTROLLER}
    return write_evaluation_folder(ev.trajectories, ev.metrics, ev.env_params, ev.seeds,
                                   Path(out_dir), meta, figures, ev.wall_s,
                                   record_keys=record_keys)


def level_summary(per_policy: Sequence[Mapping[str, np.ndarray]], level: int,
                  metrics: Sequence[str]) -> dict[str, dict]:
    """For each metric: the mean ± std (ddof 1; 0 for one policy) across policies (e.g.
    training seeds) of their episode means at perception `level`, and the per-policy
    means; per_policy: :func:`perception_metrics` of each policy ([L, S] per metric)."""
    out = {}
    for m in metrics:
        means = np.array([p[m][level].mean() for p in per_policy])
        out[m] = {"mean": float(means.mean()),
                  "std": float(means.std(ddof=1)) if len(means) > 1 else 0.0,
                  "per_policy": means.tolist()}
    return out


def perception_metrics(policy, params: env.EnvParams, seeds: Sequence[int], levels,
                       keep: Sequence[str] | None = None) -> dict[str, np.ndarray]:
    """metric -> [L, S] (float64) of one policy on the seeds at every perception level
    of `levels` (stacked :class:`jcbf.model.perception.PerceptionParams`), in one
    compiled program; `keep`: the metrics to return (default all)."""
    _, per_episode = compiled_perception_episodes(episode_keys(seeds), params, policy,
                                                  int(params.max_steps), levels)
    return {k: np.asarray(v, np.float64) for k, v in jax.device_get(per_episode).items()
            if keep is None or k in keep}
