"""Evaluation of a policy: its episodes on given seeds, written as eval.json, rollout
files and figures.

Episode e plays the layout of seed ``seeds[e]`` (:func:`jcbf.rollout.episode_keys`, the
same seeds as ``jcbf.sweep``). The trained online CBF plays its mean parameters unless
``deterministic=False``; it is one GNN shared by all agents, so it runs on scenarios of
any size, not only the one it was trained on. The random-CBF baseline
(:class:`jcbf.policies.RandomCBF`) plays the same seeds with policy keys
:func:`jcbf.rollout.random_policy_keys`. An output folder receives::

    eval.json              policy, mean and std of every metric, per-episode metrics,
                           provenance
    episode_SSS.npz        one rollout file per episode (DESIGN 4)
    episode_SSS.png        trajectories and CBF-parameter traces (the first few episodes)
    episode_SSS.html       with ``html=True``: the episode's self-contained viewer
                           (:func:`jcbf.plot.write_viewer`)

The command line is :mod:`jcbf.cli.evaluate`; a trained run is read back by
:func:`jcbf.runs.load_policy`.
"""

from __future__ import annotations

import time
from pathlib import Path

import jax

from jcbf.common.files import write_json
from jcbf.config import PolicyConfig
from jcbf.model import env
from jcbf.plot import plot_rollout, write_viewer
from jcbf.policies import RANDOM_CBF_PERIOD
from jcbf.rollout import metrics, records
from jcbf.rollout.runner import online_episodes, random_episodes
from jcbf.rollout.scan import to_record

__all__ = ["EVAL_FILE", "HEADLINE_METRICS", "evaluate_and_write", "evaluate_random_and_write",
           "headline_means", "write_evaluation"]

EVAL_FILE = "eval.json"


def write_evaluation(trajs, per_episode, env_params: env.EnvParams, seeds, out_dir: Path,
                     meta: dict | None = None, figures: int = 3,
                     wall_s: float | None = None, html: bool = False,
                     record_keys: dict | None = None) -> dict:
    """Write a batch of episodes (Trajectory [S], metrics dict of [S]) into out_dir.

    eval.json (meta, seeds, wall_s, mean/std of every metric, per-episode metrics), one
    rollout file per episode (``episode_SSS.npz``), with `html` its viewer beside it
    (``episode_SSS.html``), and figures of the first `figures` episodes
    (``episode_SSS.png``); record_keys: DESIGN 4's optional keys added to every record
    (e.g. ``controller``). Returns the eval.json content.
    """
    seeds = [int(s) for s in seeds]
    out_dir = Path(out_dir)
    per_episode = jax.device_get(per_episode)
    for e, seed in enumerate(seeds):
        traj = jax.tree.map(lambda x, e=e: x[e], trajs)
        record = {**to_record(traj, env_params), **(record_keys or {})}
        records.save_rollout(out_dir / f"episode_{seed:03d}.npz", record)
        if html:
            write_viewer(record, out_dir / f"episode_{seed:03d}.html",
                         labels=[f"seed {seed}"])
        if e < figures:
            plot_rollout(record, out_dir / f"episode_{seed:03d}.png",
                              title=f"seed {seed}: success {per_episode['success'][e]:.2f}, "
                                    f"SPL {per_episode['spl'][e]:.2f}")
    result = dict(meta or {})
    result.update(
        seeds=seeds, wall_s=None if wall_s is None else round(wall_s, 3),
        metrics=metrics.summarize(per_episode),
        per_episode=[{k: float(v[e]) for k, v in per_episode.items()}
                     for e in range(len(seeds))],
    )
    write_json(out_dir / EVAL_FILE, result, "eval.json")
    return result


def evaluate_and_write(net_params, policy_config: PolicyConfig, env_params: env.EnvParams,
                       seeds, out_dir: Path, meta: dict | None = None,
                       deterministic: bool = True, figures: int = 3,
                       html: bool = False) -> dict:
    """Run the trained policy's episodes and write eval.json (policy "online"), the
    rollout files (and their viewers, with `html`) and figures into out_dir
    (:func:`write_evaluation`)."""
    seeds = [int(s) for s in seeds]
    t0 = time.perf_counter()
    trajs, per_episode = jax.block_until_ready(
        online_episodes(net_params, policy_config, env_params, seeds, deterministic))
    seconds = time.perf_counter() - t0
    meta = {**(meta or {}), "policy": "online", "deterministic": deterministic}
    return write_evaluation(trajs, per_episode, env_params, seeds, out_dir, meta, figures,
                            seconds, html=html)


def evaluate_random_and_write(env_params: env.EnvParams, seeds, out_dir: Path,
                              meta: dict | None = None, figures: int = 3,
                              period: int = RANDOM_CBF_PERIOD, html: bool = False) -> dict:
    """The random-CBF baseline's episodes (:func:`jcbf.rollout.random_episodes`), written like
    :func:`evaluate_and_write`; eval.json records policy "random", period and policy_key."""
    seeds = [int(s) for s in seeds]
    t0 = time.perf_counter()
    trajs, per_episode = jax.block_until_ready(random_episodes(env_params, seeds, period))
    seconds = time.perf_counter() - t0
    meta = {**(meta or {}), "policy": "random", "period": period,
            "policy_key": "jax.random.fold_in(jax.random.PRNGKey(seed), 1)"}
    return write_evaluation(trajs, per_episode, env_params, seeds, out_dir, meta, figures,
                            seconds, html=html)


# The metrics a CLI prints on its last line (the full set is in eval.json).
HEADLINE_METRICS = ("episode_success", "success", "spl", "pct_speed", "infeasible_rate",
                    "collisions", "deep_collisions")


def headline_means(summary: dict) -> dict[str, float]:
    """{metric: mean} of HEADLINE_METRICS from a metrics.summarize() result."""
    return {k: summary[k]["mean"] for k in HEADLINE_METRICS if k in summary}
