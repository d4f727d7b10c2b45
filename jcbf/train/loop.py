"""The training loop: the host side around the one compiled PPO update.

The host only moves a dict of scalars per update off the device; everything else
(collection, GAE, PPO epochs or the APG window) happens inside the update
(:func:`jcbf.train.ppo.update.update`, :func:`jcbf.train.apg.update.apg_update`). It shows
a progress bar, appends ``metrics.csv`` and TensorBoard scalars, checkpoints every K
updates and at the end (with ``select_episodes``, each checkpoint also plays the selection
seeds and the run records its best and last, :mod:`jcbf.runs.selection`), and finally
draws the learning curve and evaluates the policy (:mod:`jcbf.evaluate`) into the run
folder (:mod:`jcbf.runs`).

``resume=True`` continues from the newest readable checkpoint with the saved config and
RNG stream, so an interrupted run ends with the same parameters as an uninterrupted one.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
from tqdm import tqdm

from jcbf.common.errors import InputError
from jcbf.config import TrainConfig
from jcbf.evaluate import evaluate_and_write
from jcbf.model import env
from jcbf.plot import plot_learning_curve
from jcbf.runs import checkpoint, selection
from jcbf.runs.files import EVAL_DIR, LEARNING_CURVE_FILE
from jcbf.scenarios import Scenario
from jcbf.train.apg.update import compile_apg_update
from jcbf.train.es.update import compile_es_update
from jcbf.train.logging import MetricsLog
from jcbf.train.ppo import anchor
from jcbf.train.ppo.state import anchor_enabled
from jcbf.train.ppo.update import compile_update
from jcbf.train.runner import build_runner, resolve_config


def check_devices(config: TrainConfig) -> int:
    """The number of devices, which must divide the environments (field ``num_envs``)."""
    num_devices = len(jax.devices())
    if config.num_envs % num_devices:
        raise InputError.for_field("num_envs", f"({config.num_envs}) must be divisible "
                                   f"by the number of devices ({num_devices})")
    return num_devices


def _select(run_dir: Path, step: int, runner, config: TrainConfig, env_params,
            seeds: list[int], bar):
    """Play checkpoint `step` on the selection seeds and record it (jcbf.runs.selection);
    returns the runner to save: with PPO's anchor options (jcbf.train.ppo.anchor), its
    anchor and pending rollback updated from the scores."""
    net_params = jax.device_get(runner.net_params)
    scores = selection.play_checkpoint(net_params, config.policy, env_params, seeds)
    is_new = selection.record(run_dir, step, scores, net_params, seeds)
    if is_new:
        bar.write(f"update {step}: new best on {len(seeds)} selection seeds (episode "
                  f"success {scores['episode_success']:.2f}, deep collisions "
                  f"{scores['deep_collisions']:.2f})")
    if config.algo != "ppo" or not anchor_enabled(config.ppo):
        return runner
    saved = selection.read_selection(run_dir)
    best = next(e for e in saved["checkpoints"] if int(e["step"]) == int(saved["best"]))
    runner = anchor.after_selection(runner, scores, best, is_new, config.ppo)
    if float(runner.algo_state["rollback"]):
        bar.write(f"update {step}: episode success {scores['episode_success']:.2f} is more "
                  f"than {config.ppo.rollback_margin:g} below the best's "
                  f"({best['episode_success']:.2f}, update {best['step']}): training goes "
                  "on from the best checkpoint")
    return runner


def train(config: TrainConfig, scenario: Scenario, run_dir: Path, resume: bool = False,
          progress: bool = True, evaluate_at_end: bool = True):
    """Run (or resume) training; returns (runner, list of metric rows)."""
    config = resolve_config(config, scenario)  # ES: its episodes' length
    num_devices = check_devices(config)
    if (config.algo == "ppo" and anchor_enabled(config.ppo)
            and jax.process_count() > 1):
        raise InputError.for_field(
            "ppo.anchor_coef" if config.ppo.anchor_coef > 0 else "ppo.rollback_margin",
            "needs a single process: only the first process plays the selection seeds")
    env_params = env.training_env_params(scenario, config.controller)
    # What the updates play: the scenario's episodes, or their first train_max_steps
    # steps (a leaf of the params, so the same compiled update); selection and the final
    # evaluation play env_params' full episodes.
    train_params = (env_params if config.train_max_steps is None else env_params.replace(
        max_steps=jnp.asarray(config.train_max_steps, env_params.max_steps.dtype)))
    runner = build_runner(config, train_params, warm=not resume)
    mngr = checkpoint.manager(run_dir, config.keep_checkpoints)
    start = 0
    if resume:
        start, runner = checkpoint.restore_latest(mngr, runner)
        if config.algo == "ppo":  # the rollback the saved checkpoint asked for
            runner = anchor.apply_rollback(runner, config.ppo)
    elif checkpoint.available_steps(mngr):  # library callers; the CLI checks earlier
        raise InputError(f"'{run_dir}' already holds checkpoints; resume it (resume=True) "
                         "or choose a new run_dir")

    if config.algo == "apg":
        update_fn, compile_s = compile_apg_update(runner, train_params, config.apg,
                                                  config.policy)
    elif config.algo == "es":
        update_fn, compile_s = compile_es_update(runner, train_params, config.es,
                                                 config.policy)
    else:
        update_fn, compile_s = compile_update(runner, train_params, config.ppo,
                                              config.policy)
    steps_per_update = config.env_steps_per_update
    # With several processes (jax.distributed) only the first writes logs and figures;
    # orbax coordinates the checkpoint writes itself.
    primary = jax.process_index() == 0
    log = MetricsLog(run_dir, start, write=primary)
    select_seeds = selection.selection_seeds(config.select_episodes)
    if select_seeds and primary:
        selection.truncate(run_dir, start)
    bar = tqdm(total=config.updates, initial=start, disable=not (progress and primary),
               unit="update", dynamic_ncols=True, file=sys.stderr)
    bar.write(f"compiled the update in {compile_s:.1f} s; "
              f"{steps_per_update} env-steps per update on {num_devices} device(s)")
    try:
        for u in range(start, config.updates):
            t0 = time.perf_counter()
            runner, metrics = update_fn(runner, train_params)
            metrics = jax.device_get(metrics)
            seconds = time.perf_counter() - t0
            row = {"update": u + 1, "env_steps": (u + 1) * steps_per_update,
                   "update_s": round(seconds, 4),
                   "env_steps_per_s": round(steps_per_update / seconds, 1)}
            row.update({k: float(v) for k, v in metrics.items()})
            log.append(row)
            if (u + 1) % config.checkpoint_every == 0 or u + 1 == config.updates:
                # Scored before it is saved: the anchor options save what the scores
                # decided (the network saved is the one scored either way).
                if select_seeds and primary:
                    runner = _select(run_dir, u + 1, runner, config, env_params,
                                     select_seeds, bar)
                checkpoint.save(mngr, u + 1, runner)
                if config.algo == "ppo":
                    runner = anchor.apply_rollback(runner, config.ppo)
            bar.set_postfix(sps=f"{row['env_steps_per_s']:.0f}",
                            ret=f"{row['episode_return']:.1f}",
                            succ=f"{row['episode_success']:.2f}",
                            infeas=f"{row['infeasible_rate']:.3f}",
                            coll=f"{row['collision_rate']:.3f}")
            bar.update(1)
    finally:
        bar.close()
        log.close()
        mngr.close()

    if not primary:
        return runner, log.rows
    if log.rows:
        plot_learning_curve(log.rows, run_dir / LEARNING_CURVE_FILE,
                                 title=f"{config.algo.upper()} on {scenario.name}")
    if evaluate_at_end and config.eval_episodes > 0:
        net_params = jax.device_get(runner.net_params)  # replicated: a host copy
        evaluate_and_write(net_params, config.policy, env_params,
                           seeds=range(config.eval_episodes), out_dir=run_dir / EVAL_DIR,
                           meta={"run": str(run_dir), "update": config.updates,
                                 "scenario": scenario.name})
    return runner, log.rows
