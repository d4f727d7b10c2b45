"""Train the GNN CBF-tuning policy with PPO: the host loop around ``ppo.compiled_update``.

Command line::

    python -m jcbf.train (--scenario NAME | --scenario-file F) --out RUN_DIR \
        [--num-envs E] [--num-steps T] [--updates U] [--seed S] [--solver exact|osqp] \
        [--checkpoint-every K] [--eval-episodes N] [--learning-rate LR] \
        [--paper-features] [--no-progress] [--resume]

The run folder holds::

    config.json       the resolved TrainConfig (every default spelled out)
    scenario.json     the training scenario, in the scenario-file schema
    metrics.csv       one row per update (training episodes, losses, throughput)
    tb/               TensorBoard event files (the same scalars)
    checkpoints/      orbax checkpoints of the whole RunnerState, every K updates and last
    learning_curve.png
    eval/             evaluation of the final policy (see jcbf.evaluate)

``--resume`` continues from the newest readable checkpoint with the saved config and
RNG stream, so an interrupted run ends with the same parameters as an uninterrupted one.
Only ``--updates`` (to extend a run) and ``--no-progress`` may differ on resume.

The host loop only moves a dict of scalars per update off the device; everything else
(rollout, GAE, PPO epochs) happens inside the one compiled update.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import io
import json
import math
import sys
import time
from pathlib import Path

import jax
from tqdm import tqdm

from jcbf.cli.common import cli_main
from jcbf.common.errors import InputError
from jcbf.common.files import atomic_write, check_writable
from jcbf.config import SOLVERS, ControllerConfig, SolverConfig, dump_config, to_jsonable
from jcbf.model import env
from jcbf.policies import PolicyConfig
from jcbf.scenarios import (
    Scenario,
    get_scenario,
    load_scenario_file,
    scenario_to_json,
)
from jcbf.train import checkpoint, ppo
from jcbf.train.ppo import PPOConfig

CONFIG_FILE = "config.json"
SCENARIO_FILE = "scenario.json"
METRICS_FILE = "metrics.csv"


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """A whole training run. Defaults: poc on this 2-core CPU in a few minutes."""

    scenario: str | None = "poc"
    scenario_file: str | None = None
    seed: int = 0
    updates: int = 150
    checkpoint_every: int = 10
    keep_checkpoints: int = 3
    eval_episodes: int = 20
    ppo: PPOConfig = dataclasses.field(default_factory=PPOConfig)
    policy: PolicyConfig = dataclasses.field(default_factory=PolicyConfig)
    # The paper's reward plus a collision penalty: without it PPO learns aggressive
    # parameters that shave the discrete-time safety margin (README, Training).
    controller: ControllerConfig = dataclasses.field(
        default_factory=lambda: ControllerConfig(collision_penalty=5.0))

    def __post_init__(self):
        if not 0 <= self.seed < 2**32:
            raise ValueError(f"seed must be in [0, 2**32), got {self.seed}")
        for name in ("updates", "checkpoint_every", "keep_checkpoints"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if self.eval_episodes < 0:
            raise ValueError(f"eval_episodes must be >= 0, got {self.eval_episodes}")


def config_from_dict(data: dict) -> TrainConfig:
    """Inverse of ``to_jsonable`` for TrainConfig (as read back from config.json)."""
    data = dict(data)
    controller = dict(data.pop("controller"))
    controller["solver"] = SolverConfig(**controller["solver"])
    return TrainConfig(ppo=PPOConfig(**data.pop("ppo")), policy=PolicyConfig(**data.pop("policy")),
                       controller=ControllerConfig(**controller), **data)


def read_run_config(run_dir: Path) -> TrainConfig:
    path = run_dir / CONFIG_FILE
    try:
        return config_from_dict(json.loads(path.read_text(encoding="utf-8")))
    except FileNotFoundError:
        raise InputError(f"'{run_dir}' is not a run folder: it has no {CONFIG_FILE}") from None
    except (ValueError, TypeError, KeyError) as err:
        raise InputError(f"unreadable run config '{path}': {err}") from None


def run_scenario(run_dir: Path) -> Scenario:
    """The scenario a run was trained on (its saved scenario.json)."""
    path = run_dir / SCENARIO_FILE
    if not path.exists():
        raise InputError(f"'{run_dir}' is not a run folder: it has no {SCENARIO_FILE}")
    return load_scenario_file(path)


def _write_json(path: Path, text: str, what: str) -> None:
    atomic_write(path, lambda fh: fh.write(text.encode()), what)


class MetricsLog:
    """metrics.csv (one row per update) and TensorBoard scalars.

    On resume from update k, rows after k (written after the checkpoint that is being
    resumed) are dropped first, so the log matches the resumed run exactly.
    """

    def __init__(self, run_dir: Path, resume_from: int, write: bool = True):
        from tensorboardX import SummaryWriter

        self.path = run_dir / METRICS_FILE
        self.write = write
        self.rows: list[dict] = []
        if resume_from > 0 and self.path.exists():
            with self.path.open(newline="") as fh:
                self.rows = [r for r in csv.DictReader(fh) if int(r["update"]) <= resume_from]
        self.writer = None
        if write:
            self._rewrite()
            self.writer = SummaryWriter(str(run_dir / "tb"), purge_step=resume_from or None)

    def _rewrite(self):
        if not self.rows:
            atomic_write(self.path, lambda fh: None, "metrics log")
            return
        buf = io.StringIO()
        writer = csv.DictWriter(buf, fieldnames=list(self.rows[0]))
        writer.writeheader()
        writer.writerows(self.rows)
        atomic_write(self.path, lambda fh: fh.write(buf.getvalue().encode()), "metrics log")

    def append(self, row: dict):
        first = not self.rows
        self.rows.append(row)
        if not self.write:
            return
        if first:
            self._rewrite()
        else:
            with self.path.open("a", newline="") as fh:
                csv.DictWriter(fh, fieldnames=list(self.rows[0])).writerow(row)
        for key, value in row.items():
            if key != "update" and isinstance(value, float) and math.isfinite(value):
                self.writer.add_scalar(f"train/{key}", value, int(row["update"]))

    def close(self):
        if self.writer is not None:
            self.writer.flush()
            self.writer.close()


def build_runner(config: TrainConfig, env_params: env.EnvParams, mesh=None):
    """The initial RunnerState of a config, sharded over the mesh's devices."""
    runner = ppo.init_runner(jax.random.PRNGKey(config.seed), env_params, config.ppo,
                             config.policy)
    return ppo.shard_runner(runner, ppo.env_mesh() if mesh is None else mesh)


def _check_devices(config: TrainConfig) -> int:
    num_devices = len(jax.devices())
    if config.ppo.num_envs % num_devices:
        raise InputError(f"--num-envs ({config.ppo.num_envs}) must be divisible by the "
                         f"number of devices ({num_devices})")
    return num_devices


def train(config: TrainConfig, scenario: Scenario, run_dir: Path, resume: bool = False,
          progress: bool = True, evaluate_at_end: bool = True):
    """Run (or resume) training; returns (runner, list of metric rows)."""
    num_devices = _check_devices(config)
    env_params = env.make_env_params(scenario, config.controller)
    runner = build_runner(config, env_params)
    mngr = checkpoint.manager(run_dir, config.keep_checkpoints)
    start = 0
    if resume:
        start, runner = checkpoint.restore_latest(mngr, runner)
    elif checkpoint.available_steps(mngr):  # library callers; the CLI checks earlier
        raise InputError(f"'{run_dir}' already holds checkpoints; pass --resume to "
                         "continue that run or choose a new --out")

    update_fn, compile_s = ppo.compile_update(runner, env_params, config.ppo, config.policy)
    steps_per_update = config.ppo.num_envs * config.ppo.num_steps
    # With several processes (jax.distributed) only the first writes logs and figures;
    # orbax coordinates the checkpoint writes itself.
    primary = jax.process_index() == 0
    log = MetricsLog(run_dir, start, write=primary)
    bar = tqdm(total=config.updates, initial=start, disable=not (progress and primary),
               unit="update", dynamic_ncols=True, file=sys.stderr)
    bar.write(f"compiled the update in {compile_s:.1f} s; "
              f"{steps_per_update} env-steps per update on {num_devices} device(s)")
    try:
        for u in range(start, config.updates):
            t0 = time.perf_counter()
            runner, metrics = update_fn(runner, env_params)
            metrics = jax.device_get(metrics)
            seconds = time.perf_counter() - t0
            row = {"update": u + 1, "env_steps": (u + 1) * steps_per_update,
                   "update_s": round(seconds, 4),
                   "env_steps_per_s": round(steps_per_update / seconds, 1)}
            row.update({k: float(v) for k, v in metrics.items()})
            log.append(row)
            if (u + 1) % config.checkpoint_every == 0 or u + 1 == config.updates:
                checkpoint.save(mngr, u + 1, runner)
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

    from jcbf import evaluate, plot
    if not primary:
        return runner, log.rows
    if log.rows:
        plot.plot_learning_curve(log.rows, run_dir / "learning_curve.png",
                                 title=f"PPO on {scenario.name}")
    if evaluate_at_end and config.eval_episodes > 0:
        net_params = jax.device_get(runner.net_params)  # replicated: a host copy
        evaluate.evaluate_and_write(net_params, config.policy, env_params,
                                    seeds=range(config.eval_episodes), out_dir=run_dir / "eval",
                                    meta={"run": str(run_dir), "update": config.updates,
                                          "scenario": scenario.name})
    return runner, log.rows


# ---------------------------------------------------------------------------------------
# Command line


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m jcbf.train",
        description="Train the GNN CBF-tuning policy with PPO (one compiled update).")
    group = parser.add_mutually_exclusive_group()
    group.add_argument("--scenario", metavar="NAME", help="named scenario (default poc)")
    group.add_argument("--scenario-file", metavar="PATH", help="scenario JSON file")
    parser.add_argument("--out", required=True, help="run folder")
    parser.add_argument("--num-envs", type=int, help="parallel environments E (default 64)")
    parser.add_argument("--num-steps", type=int, help="rollout steps per update (default 128)")
    parser.add_argument("--updates", type=int, help="PPO updates in total (default 150)")
    parser.add_argument("--seed", type=int, help="training seed (default 0)")
    parser.add_argument("--solver", choices=SOLVERS, help="QP solver (default exact)")
    parser.add_argument("--checkpoint-every", type=int, help="updates between checkpoints")
    parser.add_argument("--eval-episodes", type=int, help="evaluation episodes at the end")
    parser.add_argument("--learning-rate", type=float, help="Adam learning rate")
    parser.add_argument("--collision-penalty", type=float,
                        help="reward shaping per colliding agent-step (default 5; 0 = paper)")
    parser.add_argument("--paper-features", action="store_true", default=None,
                        help="paper-exact GNN inputs: no ego features, relative states only")
    parser.add_argument("--resume", action="store_true",
                        help="continue the run in --out from its latest checkpoint")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument("--distributed", action="store_true",
                        help="multi-host: call jax.distributed.initialize() first (cluster "
                             "settings from the environment); see README, Training")
    return parser


_FLAG_FIELDS = {  # flag -> (dest, how to place it in a TrainConfig)
    "--num-envs": ("num_envs", "ppo"), "--num-steps": ("num_steps", "ppo"),
    "--learning-rate": ("learning_rate", "ppo"), "--updates": ("updates", None),
    "--seed": ("seed", None), "--checkpoint-every": ("checkpoint_every", None),
    "--eval-episodes": ("eval_episodes", None),
}


def config_from_args(args: argparse.Namespace, base: TrainConfig) -> TrainConfig:
    """`base` with the flags that were given; a flag's value error names the flag."""
    top, ppo_kw = {}, {}
    for dest, where in _FLAG_FIELDS.values():
        value = getattr(args, dest)
        if value is None:
            continue
        (ppo_kw if where == "ppo" else top)[dest] = value
    if args.scenario is not None or args.scenario_file is not None:
        top.update(scenario=args.scenario, scenario_file=args.scenario_file)
    controller = base.controller
    if args.solver is not None:
        controller = dataclasses.replace(controller, solver=SolverConfig(name=args.solver))
    if args.collision_penalty is not None:
        if not (math.isfinite(args.collision_penalty) and args.collision_penalty >= 0):
            raise InputError("--collision-penalty must be a finite number >= 0, "
                             f"got {args.collision_penalty}")
        controller = dataclasses.replace(controller, collision_penalty=args.collision_penalty)
    policy_config = base.policy
    if args.paper_features:
        policy_config = dataclasses.replace(policy_config, ego_features=False)
    try:
        ppo_config = dataclasses.replace(base.ppo, **ppo_kw)
        return dataclasses.replace(base, ppo=ppo_config, policy=policy_config,
                                   controller=controller, **top)
    except ValueError as err:
        flag = next((f for f, (d, _) in _FLAG_FIELDS.items() if str(err).startswith(d)),
                    None)
        raise InputError(f"{flag}: {err}" if flag else str(err)) from None


def _flatten(tree: dict, prefix: str = "") -> dict:
    """{"ppo": {"num_envs": 4}} -> {"ppo.num_envs": 4}."""
    out = {}
    for key, value in tree.items():
        if isinstance(value, dict):
            out.update(_flatten(value, f"{prefix}{key}."))
        else:
            out[f"{prefix}{key}"] = value
    return out


def config_differences(a: TrainConfig, b: TrainConfig) -> list[str]:
    """Dotted names of the fields in which two TrainConfigs differ (e.g. 'ppo.num_envs')."""
    fa, fb = _flatten(to_jsonable(a)), _flatten(to_jsonable(b))
    return sorted(k for k in fa.keys() | fb.keys() if fa.get(k) != fb.get(k))


def _check_resume_flags(args: argparse.Namespace, saved: TrainConfig) -> TrainConfig:
    """On resume only --updates may change; any other differing flag is an error."""
    wanted = config_from_args(args, saved)
    allowed = dataclasses.replace(saved, updates=wanted.updates)
    if wanted != allowed:
        diff = [k for k in config_differences(saved, wanted) if k != "updates"]
        raise InputError(f"--resume uses the run's saved config; these flags differ from it: "
                         f"{', '.join(diff)} (start a new --out to change them)")
    return wanted


def _has_checkpoints(run_dir: Path) -> bool:
    if not (run_dir / checkpoint.CHECKPOINT_DIR).is_dir():
        return False
    return bool(checkpoint.available_steps(checkpoint.manager(run_dir, create=False)))


@cli_main
def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.distributed:
        jax.distributed.initialize()
    run_dir = Path(args.out)
    if args.resume:
        if not (run_dir / CONFIG_FILE).exists():
            raise InputError(f"--resume: nothing to resume in '{run_dir}' (no {CONFIG_FILE})")
        config = _check_resume_flags(args, read_run_config(run_dir))
        _check_devices(config)
        scenario = run_scenario(run_dir)
        if not _has_checkpoints(run_dir):
            raise InputError(f"--resume: '{run_dir}' has no checkpoint yet")
    else:
        config = config_from_args(args, TrainConfig())
        scenario = get_scenario(config.scenario if config.scenario_file is None else None,
                                config.scenario_file)
        _check_devices(config)
        check_writable(run_dir / CONFIG_FILE, "run folder")
        if _has_checkpoints(run_dir):  # refuse before overwriting that run's config
            raise InputError(f"'{run_dir}' already holds checkpoints; pass --resume to "
                             "continue that run or choose a new --out")
        _write_json(run_dir / SCENARIO_FILE, json.dumps(scenario_to_json(scenario), indent=2),
                    "scenario file")
    _write_json(run_dir / CONFIG_FILE, dump_config(config), "run config")

    t0 = time.perf_counter()
    _, rows = train(config, scenario, run_dir, resume=args.resume,
                    progress=not args.no_progress)
    last = rows[-1] if rows else {}
    summary = {"run": str(run_dir), "updates": config.updates,
               "wall_s": round(time.perf_counter() - t0, 1),
               "env_steps": last.get("env_steps"),
               "last_episode_success": last.get("episode_success"),
               "last_episode_return": last.get("episode_return")}
    eval_path = run_dir / "eval" / "eval.json"
    if eval_path.exists():
        from jcbf.evaluate import headline_means

        summary["eval"] = headline_means(json.loads(eval_path.read_text())["metrics"])
    print(json.dumps(summary, sort_keys=True))
    return 0


if __name__ == "__main__":
    sys.exit(main())
