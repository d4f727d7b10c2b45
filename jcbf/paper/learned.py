"""A learned row of an experiment: the online CBF trained with several training seeds,
its learning curve on the search seeds, and its test evaluations (mean and sampled
action).

Per training seed ``k`` the run folder is ``ROOT/seed<k>`` (trained, finished or reused
by :func:`jcbf.paper.runs.train_or_load`), checkpointed every ``curve_every`` updates
with every checkpoint kept, so the learning curve is measured after training by playing
each checkpoint's mean action on the *search* seeds: held-out layouts, never the
training episodes and never the test seeds. Its clock is the training wall time of the
updates up to that checkpoint (``metrics.csv``'s ``update_s``; compilation excluded).

Tables report, per metric, the mean +- std across training seeds of the per-seed means
over the test episodes (:func:`across_seeds`); the JSON keeps every episode.
"""

from __future__ import annotations

import csv
import dataclasses
import math
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import jax
import numpy as np

from jcbf.config import TrainConfig
from jcbf.paper.methods import Evaluation, evaluate_online, experiment_env_params
from jcbf.paper.runs import TrainedPolicy, log, train_or_load
from jcbf.paper.scale import Scale, train_config
from jcbf.plot import plot_quality_curves
from jcbf.rollout.runner import online_episodes
from jcbf.runs import METRICS_FILE, checkpoint, load_policies, load_policy
from jcbf.scenarios import Scenario
from jcbf.train.runner import resolve_config

# The paper's "all agents reach their destinations", as a rate over held-out episodes.
QUALITY = 0.9
# The learning curve's columns: metric -> its mean over the search episodes.
CURVE_METRICS = ("episode_success", "success", "spl", "pct_speed", "deep_collisions")


def curve_checkpoints(config: TrainConfig, curve_every: int) -> TrainConfig:
    """`config` checkpointed every `curve_every` updates, keeping every checkpoint (the
    learning curve evaluates each)."""
    every = max(1, min(int(curve_every), config.updates))
    return dataclasses.replace(config, checkpoint_every=every,
                               keep_checkpoints=config.updates // every + 1)


def update_minutes(run_dir: Path) -> dict[int, float]:
    """update -> training minutes up to and including it (metrics.csv's update_s)."""
    with open(Path(run_dir) / METRICS_FILE, newline="") as f:
        rows = list(csv.DictReader(f))
    total, out = 0.0, {}
    for row in rows:
        total += float(row["update_s"])
        out[int(row["update"])] = total / 60.0
    return out


def learning_curve(policy: TrainedPolicy, scenario: Scenario, seeds: Sequence[int],
                   max_steps: int | None = None) -> list[dict[str, float]]:
    """One point per kept checkpoint of the run (update 0: the initialised network is not
    stored, so the curve starts at the first checkpoint): update, env_steps, minutes and
    the mean over `seeds` of :data:`CURVE_METRICS`, mean action, in one compiled program
    (the same shapes for every checkpoint)."""
    mngr = checkpoint.manager(policy.run_dir, create=False)
    steps = checkpoint.available_steps(mngr)
    mngr.close()
    minutes = update_minutes(policy.run_dir)
    params = experiment_env_params(scenario, policy.controller, max_steps)
    per_update = resolve_config(policy.config, scenario).env_steps_per_update
    curve = []
    for net_params, policy_config, step in load_policies(policy.run_dir, steps):
        _, per_episode = online_episodes(net_params, policy_config, params, seeds)
        per_episode = jax.device_get(per_episode)
        point = {"update": int(step), "env_steps": int(step) * per_update,
                 "minutes": minutes.get(int(step), math.nan)}
        point.update({m: float(np.mean(per_episode[m])) for m in CURVE_METRICS})
        curve.append(point)
    return curve


def time_to_quality(curve: Sequence[dict[str, float]], threshold: float = QUALITY,
                    max_deep_collisions: float = 0.1) -> dict[str, Any]:
    """The first curve point whose episode success is >= `threshold` with fewer than
    `max_deep_collisions` collisions deeper than 1 mm per episode: {"reached": True,
    "update", "env_steps", "minutes"}; else {"reached": False, "best_episode_success",
    "best_update"} (the best point seen)."""
    for point in curve:
        if (point["episode_success"] >= threshold
                and point["deep_collisions"] < max_deep_collisions):
            return {"reached": True, "threshold": threshold, "update": point["update"],
                    "env_steps": point["env_steps"], "minutes": point["minutes"]}
    if not curve:
        return {"reached": False, "threshold": threshold, "best_episode_success": None,
                "best_update": None}
    best = max(curve, key=lambda p: (p["episode_success"], -p["update"]))
    return {"reached": False, "threshold": threshold,
            "best_episode_success": best["episode_success"], "best_update": best["update"]}


def format_time_to_quality(entries: Sequence[dict[str, Any]]) -> str:
    """'3/3 seeds: 4.1, 5.0, 6.2 min' or '0/3 seeds (best 0.45)' for a table cell."""
    reached = [e for e in entries if e["reached"]]
    text = f"{len(reached)}/{len(entries)} seeds"
    if reached:
        text += ": " + ", ".join(f"{e['minutes']:.1f}" for e in reached) + " min"
    missed = [e["best_episode_success"] for e in entries if not e["reached"]
              and e["best_episode_success"] is not None]
    if missed:
        text += f" (others' best {max(missed):.2f})" if reached else \
            f" (best {max(missed):.2f})"
    return text


@dataclasses.dataclass(frozen=True)
class LearnedRow:
    """The online CBF trained with several seeds: per training seed its policy, learning
    curve (search seeds), time to :data:`QUALITY`, and test evaluations with the mean
    action (``mean``) and with sampled actions (``sampled``)."""

    train_seeds: tuple[int, ...]
    policies: tuple[TrainedPolicy, ...]
    curves: tuple[list[dict[str, float]], ...]
    quality: tuple[dict[str, Any], ...]
    mean: tuple[Evaluation, ...]
    sampled: tuple[Evaluation, ...]

    def summary(self, which: str = "mean") -> dict[str, dict[str, float]]:
        """:func:`across_seeds` of the mean (``which="mean"``) or sampled evaluations."""
        return across_seeds(getattr(self, which))

    def results(self) -> dict[str, Any]:
        """JSON-ready: the across-seed summaries and, per training seed, its run, curve,
        time to quality and every test episode's metrics."""
        return {
            "train_seeds": list(self.train_seeds), "quality_threshold": QUALITY,
            "mean_action": self.summary("mean"), "sampled": self.summary("sampled"),
            "per_seed": [{
                "train_seed": seed, **policy.describe(), "learning_curve": curve,
                "time_to_quality": quality,
                "test": {"mean_action": _per_episode(mean), "sampled": _per_episode(sampled)},
            } for seed, policy, curve, quality, mean, sampled in zip(
                self.train_seeds, self.policies, self.curves, self.quality, self.mean,
                self.sampled, strict=True)],
        }


def _per_episode(ev: Evaluation) -> dict[str, Any]:
    return {"seeds": list(ev.seeds), "metrics": ev.summary,
            "per_episode": {k: np.asarray(v, np.float64).tolist()
                            for k, v in ev.metrics.items()}}


def across_seeds(evaluations: Sequence[Evaluation]) -> dict[str, dict[str, float]]:
    """metric -> {"mean", "std", "per_seed"}: the mean and sample std (ddof 1; 0 for one
    seed) across training seeds of each seed's mean over its test episodes."""
    out = {}
    for name in evaluations[0].metrics:
        means = np.array([float(np.mean(ev.metrics[name])) for ev in evaluations])
        std = float(means.std(ddof=1)) if len(means) > 1 else 0.0
        out[name] = {"mean": float(means.mean()), "std": std,
                     "per_seed": means.tolist()}
    return out


def train_learned_row(config_for_seed: Callable[[int], TrainConfig], scenario: Scenario,
                      root: str | Path, train_seeds: Sequence[int],
                      search_seeds: Sequence[int], test_seeds: Sequence[int], *,
                      curve_every: int, max_steps: int | None = None,
                      progress: bool = True) -> LearnedRow:
    """Train (or reuse) ``root/seed<k>`` for every training seed k with
    ``curve_checkpoints(config_for_seed(k), curve_every)``, then :func:`evaluate_learned`."""
    root = Path(root)
    policies = [train_or_load(curve_checkpoints(config_for_seed(int(seed)), curve_every),
                              scenario, root / f"seed{seed}", progress=progress)
                for seed in train_seeds]
    return evaluate_learned(policies, scenario, search_seeds, test_seeds, max_steps)


def evaluate_learned(policies: Sequence[TrainedPolicy], scenario: Scenario,
                     search_seeds: Sequence[int], test_seeds: Sequence[int],
                     max_steps: int | None = None) -> LearnedRow:
    """The learned row of trained `policies` (one per training seed): each one's learning
    curve on `search_seeds` and its final policy on `test_seeds`, mean and sampled."""
    curves, quality, mean, sampled = [], [], [], []
    for policy in policies:
        log(f"{scenario.name}, training seed {policy.config.seed}: learning curve on "
            f"{len(search_seeds)} search seeds, test on {len(test_seeds)} seeds...")
        curve = learning_curve(policy, scenario, search_seeds, max_steps)
        curves.append(curve)
        quality.append(time_to_quality(curve))
        mean.append(evaluate_online(policy, scenario, test_seeds, max_steps, method="online"))
        sampled.append(evaluate_sampled(policy, scenario, test_seeds, max_steps))
    return LearnedRow(tuple(p.config.seed for p in policies), tuple(policies), tuple(curves),
                      tuple(quality), tuple(mean), tuple(sampled))


def learned_row(name: str, scenario: Scenario, scale: Scale, root: str | Path,
                search_seeds: Sequence[int], test_seeds: Sequence[int],
                given: TrainedPolicy | None = None, progress: bool = True) -> LearnedRow:
    """An experiment's learned row on scenario `name`: the given run as its one training
    seed, or else :func:`train_learned_row` of the scale's training seeds into `root`
    (:func:`jcbf.paper.scale.train_config` of each)."""
    if given is not None:
        return evaluate_learned([given], scenario, search_seeds, test_seeds, scale.max_steps)
    return train_learned_row(lambda seed: train_config(name, scale, seed), scenario, root,
                             scale.train_seeds, search_seeds, test_seeds,
                             curve_every=scale.curve_every, max_steps=scale.max_steps,
                             progress=progress)


def plot_curves(row: LearnedRow, out_path: str | Path, title: str) -> Path:
    """The row's learning curves, one line per training seed, with the QUALITY line."""
    return plot_quality_curves({f"training seed {s}": c for s, c in
                                zip(row.train_seeds, row.curves, strict=True)},
                               out_path, threshold=QUALITY, title=title)


def evaluate_sampled(policy: TrainedPolicy, scenario: Scenario, seeds: Sequence[int],
                     max_steps: int | None = None) -> Evaluation:
    """The trained policy with sampled actions (each seed's policy key from the seed, as
    :func:`jcbf.rollout.scan.rollout` splits it), on `seeds`."""
    seeds = tuple(int(s) for s in seeds)
    params = experiment_env_params(scenario, policy.controller, max_steps)
    trajs, per_episode = jax.block_until_ready(online_episodes(
        policy.net_params, policy.policy, params, seeds, deterministic=False))
    return Evaluation(method="online_sampled", policy="online", seeds=seeds,
                      metrics={k: np.asarray(v) for k, v in jax.device_get(per_episode).items()},
                      trajectories=trajs, env_params=params)


def discounted_team_returns(rewards: np.ndarray, gamma: float) -> np.ndarray:
    """The team return ``sum_t gamma^t sum_i r_t,i`` of each episode, rewards [S, T, N]
    (the rollout's per-step rewards, 0 after the episode ends) -> [S]. gamma = 1 gives
    the undiscounted return."""
    rewards = np.asarray(rewards, np.float64)
    discounts = float(gamma) ** np.arange(rewards.shape[1])
    return np.einsum("stn,t->s", rewards, discounts)


# What the objective check reports per checkpoint and action mode.
OBJECTIVE_METRICS = ("discounted_return", "return", "episode_success", "success",
                     "deep_collisions")


def objective_curve(policy: TrainedPolicy, scenario: Scenario, seeds: Sequence[int],
                    gamma: float, max_steps: int | None = None) -> list[dict[str, Any]]:
    """Per kept checkpoint of the run, on `seeds`, with the mean action (``mean``) and with
    sampled actions (``sampled``, what PPO's objective averages over): the gamma-discounted
    team return of the run's own reward (its controller: the training shaping included,
    before PPO's constant ``reward_scale``), the undiscounted one, episode success,
    success and deep collisions, each the mean over the seeds."""
    mngr = checkpoint.manager(policy.run_dir, create=False)
    steps = checkpoint.available_steps(mngr)
    mngr.close()
    params = experiment_env_params(scenario, policy.controller, max_steps)
    points = []
    for net_params, policy_config, step in load_policies(policy.run_dir, steps):
        point: dict[str, Any] = {"update": int(step)}
        for mode, deterministic in (("mean", True), ("sampled", False)):
            trajs, per_episode = jax.device_get(online_episodes(
                net_params, policy_config, params, seeds, deterministic=deterministic))
            point[mode] = {
                "discounted_return": float(np.mean(discounted_team_returns(
                    trajs.rewards, gamma))),
                "return": float(np.mean(discounted_team_returns(trajs.rewards, 1.0))),
                **{m: float(np.mean(per_episode[m])) for m in OBJECTIVE_METRICS[2:]}}
        points.append(point)
    return points


def checkpoint_policy(policy: TrainedPolicy, step: int) -> TrainedPolicy:
    """`policy`'s run at checkpoint `step` (e.g. the best one on the search seeds)."""
    net_params, policy_config, step = load_policy(policy.run_dir, int(step))
    return dataclasses.replace(policy, net_params=net_params, policy=policy_config,
                               step=int(step))
