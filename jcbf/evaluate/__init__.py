"""Evaluate a trained CBF-tuning policy: rollout files, eval.json, figures.

Command line::

    python -m jcbf.evaluate [--policy online|random] [--checkpoint RUN_DIR] \
        (--scenario NAME | --scenario-file F) [--episodes 20] [--first-seed 0] [--step K] \
        [--stochastic] [--solver exact|osqp] --out DIR

Episode e plays the layout of seed ``first_seed + e`` (:func:`jcbf.rollout.episode_keys`,
the same seeds as ``jcbf.sweep``). ``--policy online`` (the default) needs
``--checkpoint`` and plays the trained policy, with its mean parameters unless
``--stochastic``; the policy is one GNN shared by all agents, so it runs on scenarios of
any size, not only the one it was trained on. ``--policy random`` plays the random-CBF
baseline (:class:`jcbf.rollout.RandomCBF`, parameters redrawn every 10 steps, policy keys
:func:`jcbf.rollout.random_policy_keys` of the seeds, as ``jcbf.sweep --random-baseline``);
it needs no checkpoint, and with one takes only the run's controller settings (solver,
reward shaping) from it. DIR receives:

    eval.json              policy, mean and std of every metric, per-episode metrics,
                           provenance
    episode_SSS.npz        one rollout file per episode (DESIGN 4)
    episode_SSS.png        trajectories and CBF-parameter traces (first --figures episodes)
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

import jax

from jcbf import plot, rollout
from jcbf import policies as policy
from jcbf.cli.common import cli_main
from jcbf.common.errors import InputError
from jcbf.common.files import atomic_write, check_writable
from jcbf.config import SOLVERS, ControllerConfig, SolverConfig, to_jsonable
from jcbf.model import env
from jcbf.policies import PolicyConfig
from jcbf.rollout import metrics, records
from jcbf.scenarios import add_scenario_arguments, scenario_from_args
from jcbf.train import checkpoint


def _policy_rollouts(keys, env_params, online: policy.OnlineCBF, num_steps: int):
    def one(key):
        traj = rollout.rollout(key, env_params, online, num_steps)
        return traj, rollout.trajectory_metrics(traj, env_params)

    return jax.vmap(one)(keys)


compiled_policy_rollouts = jax.jit(_policy_rollouts, static_argnames="num_steps")

POLICIES = ("online", "random")


def policy_rollouts(net_params, policy_config: PolicyConfig, env_params: env.EnvParams,
                    seeds, deterministic: bool = True):
    """Episodes of the trained policy for the given seeds, in one compiled call.

    Returns (Trajectory [S], metrics dict of [S] arrays); the episodes are max_steps long
    (frozen after done), trimmed when written.
    """
    online = policy.OnlineCBF(net_params=net_params, env_params=env_params,
                              config=policy_config, deterministic=deterministic)
    keys = rollout.episode_keys(seeds)
    return compiled_policy_rollouts(keys, env_params, online, int(env_params.max_steps))


def random_rollouts(env_params: env.EnvParams, seeds,
                    period: int = rollout.RANDOM_CBF_PERIOD):
    """Episodes of the random-CBF baseline for the given seeds, in one compiled call.

    Episode keys :func:`jcbf.rollout.episode_keys`, policy keys
    :func:`jcbf.rollout.random_policy_keys` (the same episodes as
    :func:`jcbf.sweep.run_random_baseline`). Returns (Trajectory [S], metrics dict of [S]).
    """
    seeds = [int(s) for s in seeds]
    return rollout.compiled_random_cbf_rollouts(
        rollout.episode_keys(seeds), rollout.random_policy_keys(seeds), env_params,
        num_steps=int(env_params.max_steps), period=period)


def write_evaluation(trajs, per_episode, env_params: env.EnvParams, seeds, out_dir: Path,
                     meta: dict | None = None, figures: int = 3,
                     wall_s: float | None = None) -> dict:
    """Write a batch of episodes (Trajectory [S], metrics dict of [S]) into out_dir.

    eval.json (meta, seeds, wall_s, mean/std of every metric, per-episode metrics), one
    rollout file per episode (``episode_SSS.npz``) and figures of the first `figures`
    episodes (``episode_SSS.png``). Returns the eval.json content.
    """
    seeds = [int(s) for s in seeds]
    out_dir = Path(out_dir)
    per_episode = jax.device_get(per_episode)
    for e, seed in enumerate(seeds):
        traj = jax.tree.map(lambda x, e=e: x[e], trajs)
        record = rollout.to_record(traj, env_params)
        records.save_rollout(out_dir / f"episode_{seed:03d}.npz", record)
        if e < figures:
            plot.plot_rollout(record, out_dir / f"episode_{seed:03d}.png",
                              title=f"seed {seed}: success {per_episode['success'][e]:.2f}, "
                                    f"SPL {per_episode['spl'][e]:.2f}")
    result = dict(meta or {})
    result.update(
        seeds=seeds, wall_s=None if wall_s is None else round(wall_s, 3),
        metrics=metrics.summarize(per_episode),
        per_episode=[{k: float(v[e]) for k, v in per_episode.items()}
                     for e in range(len(seeds))],
    )
    text = json.dumps(result, indent=2, sort_keys=True)
    atomic_write(out_dir / "eval.json", lambda fh: fh.write(text.encode()), "eval.json")
    return result


def evaluate_and_write(net_params, policy_config: PolicyConfig, env_params: env.EnvParams,
                       seeds, out_dir: Path, meta: dict | None = None,
                       deterministic: bool = True, figures: int = 3) -> dict:
    """Run the trained policy's episodes and write eval.json (policy "online"), the
    rollout files and figures into out_dir (:func:`write_evaluation`)."""
    seeds = [int(s) for s in seeds]
    t0 = time.perf_counter()
    trajs, per_episode = jax.block_until_ready(
        policy_rollouts(net_params, policy_config, env_params, seeds, deterministic))
    seconds = time.perf_counter() - t0
    meta = {**(meta or {}), "policy": "online", "deterministic": deterministic}
    return write_evaluation(trajs, per_episode, env_params, seeds, out_dir, meta, figures,
                            seconds)


def evaluate_random_and_write(env_params: env.EnvParams, seeds, out_dir: Path,
                              meta: dict | None = None, figures: int = 3,
                              period: int = rollout.RANDOM_CBF_PERIOD) -> dict:
    """The random-CBF baseline's episodes (:func:`random_rollouts`), written like
    :func:`evaluate_and_write`; eval.json records policy "random", period and policy_key."""
    seeds = [int(s) for s in seeds]
    t0 = time.perf_counter()
    trajs, per_episode = jax.block_until_ready(random_rollouts(env_params, seeds, period))
    seconds = time.perf_counter() - t0
    meta = {**(meta or {}), "policy": "random", "period": period,
            "policy_key": "jax.random.fold_in(jax.random.PRNGKey(seed), 1)"}
    return write_evaluation(trajs, per_episode, env_params, seeds, out_dir, meta, figures,
                            seconds)


def load_policy(run_dir: Path, step: int | None = None):
    """(net_params, policy_config, step) from a run folder's checkpoint (default newest)."""
    from jcbf import train
    config = train.read_run_config(run_dir)
    scenario = train.run_scenario(run_dir)
    env_params = env.make_env_params(scenario, config.controller)
    target = train.build_runner(config, env_params)
    ckpt_dir = run_dir / checkpoint.CHECKPOINT_DIR
    if not ckpt_dir.is_dir():
        raise InputError(f"--checkpoint: '{run_dir}' has no {checkpoint.CHECKPOINT_DIR}/ folder")
    mngr = checkpoint.manager(run_dir, create=False)
    try:
        if step is None:
            step, runner = checkpoint.restore_latest(mngr, target)
        else:
            if step not in checkpoint.available_steps(mngr):
                raise InputError(f"--step {step}: no such checkpoint; available: "
                                 f"{checkpoint.available_steps(mngr)}")
            step, runner = checkpoint.restore_step(mngr, step, target)
    finally:
        mngr.close()
    return runner.net_params, config.policy, step


# The metrics a CLI prints on its last line (the full set is in eval.json).
HEADLINE_METRICS = ("episode_success", "success", "spl", "pct_speed", "infeasible_rate",
                    "collisions")


def headline_means(summary: dict) -> dict[str, float]:
    """{metric: mean} of HEADLINE_METRICS from a metrics.summarize() result."""
    return {k: summary[k]["mean"] for k in HEADLINE_METRICS if k in summary}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m jcbf.evaluate",
        description="Evaluate a trained policy (or the random-CBF baseline): rollout files, "
                    "eval.json and figures.")
    parser.add_argument("--policy", choices=POLICIES, default="online",
                        help="online (default): the trained policy of --checkpoint; random: "
                             "the random-CBF baseline (parameters redrawn every "
                             f"{rollout.RANDOM_CBF_PERIOD} steps, no checkpoint needed)")
    parser.add_argument("--checkpoint", metavar="RUN_DIR", default=None,
                        help="run folder written by jcbf.train (required with --policy "
                             "online; with --policy random only its controller settings "
                             "are used)")
    add_scenario_arguments(parser)
    parser.add_argument("--episodes", type=int, default=20, help="episodes (>= 1)")
    parser.add_argument("--first-seed", type=int, default=0, help="seed of the first episode")
    parser.add_argument("--step", type=int, default=None, help="checkpoint step (default newest)")
    parser.add_argument("--stochastic", action="store_true",
                        help="sample the CBF parameters instead of using the policy mean")
    parser.add_argument("--solver", choices=SOLVERS, default=None,
                        help="QP solver (default: the one the run was trained with)")
    parser.add_argument("--figures", type=int, default=3, help="episodes to draw (>= 0)")
    parser.add_argument("--out", required=True, help="output folder")
    return parser


def _controller(run_dir: Path | None, solver: str | None):
    """The run's controller config (or the default one), with --solver applied."""
    from jcbf import train
    config = ControllerConfig() if run_dir is None else train.read_run_config(run_dir).controller
    if solver is not None:
        config = dataclasses.replace(config, solver=SolverConfig(name=solver))
    return config


@cli_main
def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.episodes < 1:
        raise InputError(f"--episodes must be >= 1, got {args.episodes}")
    if not (0 <= args.first_seed and args.first_seed + args.episodes <= 2**32):
        raise InputError(f"--first-seed must be in [0, 2**32 - episodes), got {args.first_seed}")
    if args.figures < 0:
        raise InputError(f"--figures must be >= 0, got {args.figures}")
    if args.policy == "online" and args.checkpoint is None:
        raise InputError("--checkpoint RUN_DIR is required with --policy online")
    if args.policy == "random":
        given = [flag for flag, value in (("--step", args.step is not None),
                                          ("--stochastic", args.stochastic)) if value]
        if given:
            raise InputError(f"{', '.join(given)} cannot be used with --policy random "
                             "(it draws its own parameters)")
    run_dir = None if args.checkpoint is None else Path(args.checkpoint)
    scenario = scenario_from_args(args)
    out_dir = Path(args.out)
    check_writable(out_dir / "eval.json", "output folder")
    seeds = range(args.first_seed, args.first_seed + args.episodes)
    meta = {"checkpoint": None if run_dir is None else str(run_dir), "scenario": scenario.name}
    if args.policy == "online":
        net_params, policy_config, step = load_policy(run_dir, args.step)
        config = _controller(run_dir, args.solver)
        env_params = env.make_env_params(scenario, config)
        result = evaluate_and_write(
            net_params, policy_config, env_params, seeds, out_dir,
            meta={**meta, "step": step, "controller": to_jsonable(config)},
            deterministic=not args.stochastic, figures=args.figures)
    else:
        step = None
        config = _controller(run_dir, args.solver)
        env_params = env.make_env_params(scenario, config)
        result = evaluate_random_and_write(
            env_params, seeds, out_dir, meta={**meta, "controller": to_jsonable(config)},
            figures=args.figures)
    summary = headline_means(result["metrics"])
    summary.update(out=str(out_dir), step=step, episodes=args.episodes, policy=args.policy,
                   wall_s=result["wall_s"])
    print(json.dumps(summary, sort_keys=True))
    return 0


if __name__ == "__main__":
    sys.exit(main())
