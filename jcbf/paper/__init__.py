"""The pieces the paper's experiment scripts share (``experiments/poc.py``, Fig. 2;
``experiments/feasibility.py``, Fig. 4; ``experiments/generalization.py``, Fig. 5;
``experiments/summary.py``; ``make experiments``).

The scripts stay thin (argparse plus calls into this module and the library):

* **scale**: :class:`Scale` (training size, seeds, grid, episode cap) with the CPU-friendly
  defaults :data:`CPU_SCALE` and the smoke-test ones :data:`QUICK_SCALE` (``--quick``);
  :func:`add_scale_arguments` / :func:`resolve_scale` put them on a command line;
* **runs**: :func:`train_or_load` trains a run folder (the layout of ``python -m
  jcbf.train``), resumes it when it is an interrupted run of the same config, or loads it
  when it is complete; :func:`load_run` loads any run folder as it is (``--run``);
* **methods on shared seeds**: :func:`evaluate_online`, :func:`evaluate_fixed` (several
  fixed parameter sets in one compiled call), :func:`evaluate_random`,
  :func:`evaluation_from_sweep`; each gives an :class:`Evaluation` (per-episode metrics and
  trajectories of the same seeds, hence the same layouts), written as an eval folder by
  :func:`write_evaluation` (the format of ``python -m jcbf.evaluate``);
* **reports**: :func:`method_results` (results.json), :func:`markdown_table`,
  :func:`metric_table_rows`, :func:`trace_extremes` (Fig. 2's min/max parameters),
  :func:`write_overall_summary` (results/summary.md).

Every method of one experiment uses the controller settings of the run being evaluated
(solver, reward shaping; the reward only enters the ``return`` metric), so the fixed and
random baselines play exactly the layouts and the dynamics the online policy plays.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
import textwrap
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import jax
import numpy as np

from jcbf import evaluate, rollout, sweep, train
from jcbf.common.errors import InputError
from jcbf.common.files import atomic_write, check_writable
from jcbf.config import CBF_PARAM_NAMES, ControllerConfig, dump_config, to_jsonable
from jcbf.model import env
from jcbf.policies import PolicyConfig
from jcbf.rollout import metrics
from jcbf.scenarios import Scenario, scenario_to_json
from jcbf.train import checkpoint
from jcbf.train.ppo import PPOConfig

SEED_LIMIT = 2**32

# Metrics of the Markdown tables, in order (DESIGN 2); labels as the paper names them.
TABLE_METRICS = ("episode_success", "success", "spl", "pct_speed", "collisions",
                 "min_clearance", "infeasible_rate", "steps_to_goal")
METRIC_LABELS = {"spl": "SPL", "pct_speed": "PCTSpeed", "min_clearance": "min_clearance (m)"}

# The experiments of `make experiments`, in the order of results/summary.md.
EXPERIMENTS = ("poc", "feasibility", "generalization")
SUMMARY_FILE = "summary.md"
RESULTS_FILE = "results.json"
CONFIG_FILE = "config.json"


def log(message: str) -> None:
    """One progress line on stderr."""
    print(message, file=sys.stderr, flush=True)


# ---------------------------------------------------------------------------------------
# Scale
# ---------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class Scale:
    """How big an experiment is.

    updates, num_envs, num_steps: PPO training (updates of num_envs x num_steps
    environment steps); seeds: evaluation episodes per method (seeds 0..seeds-1 unless a
    script says otherwise); grid: (zeta, eta) values of the fixed-CBF grid search;
    max_steps: episode cap of every evaluation episode (None: the scenario's own).
    """

    updates: int = train.TrainConfig.updates
    num_envs: int = PPOConfig.num_envs
    num_steps: int = PPOConfig.num_steps
    seeds: int = sweep.DEFAULT_SEEDS
    grid: tuple[int, int] = sweep.DEFAULT_GRID
    max_steps: int | None = None


# The defaults: the paper's 20 seeds and 10 x 10 grid, and the CPU training of
# jcbf.train (60 updates of 64 x 128 steps, a few minutes per run on 2 cores).
CPU_SCALE = Scale()
# --quick: a smoke test, seconds of compute after compilation.
QUICK_SCALE = Scale(updates=2, num_envs=4, num_steps=8, seeds=2, grid=(2, 2), max_steps=20)

def scale_epilog(grid: bool) -> str:
    """The --help epilog describing the scales (with or without --grid)."""
    c, q = CPU_SCALE, QUICK_SCALE
    cg = f" --grid {c.grid[0]} {c.grid[1]}" if grid else ""
    qg = f" --grid {q.grid[0]} {q.grid[1]}" if grid else ""
    paragraphs = [
        f"defaults (CPU-friendly, a few minutes per trained run on 2 cores): --updates "
        f"{c.updates} --num-envs {c.num_envs} --num-steps {c.num_steps} --seeds {c.seeds}{cg};"
        " episodes as long as the scenario's max_steps.",
        f"--quick (smoke test): --updates {q.updates} --num-envs {q.num_envs} --num-steps "
        f"{q.num_steps} --seeds {q.seeds}{qg} --max-steps {q.max_steps}; explicit flags "
        "override it.",
        "paper scale: the 20 seeds" + (" and the 10 x 10 grid over [0.1, 10] x [1, 2]"
                                       if grid else "")
        + " are already the paper's, and the defaults; the paper gives no training budget, "
        "so for a stronger policy train longer (--updates) on more environments (--num-envs "
        "4096 or more on a GPU).",
    ]
    body = "\n".join(textwrap.fill(t, 88, initial_indent="  ", subsequent_indent="    ")
                     for t in paragraphs)
    return "scale:\n" + body + "\n"


class ExperimentParser(argparse.ArgumentParser):
    """Usage errors become InputError, hence one line on stderr and exit 2 via cli_main."""

    def __init__(self, *args, **kwargs):
        kwargs.setdefault("formatter_class", argparse.RawDescriptionHelpFormatter)
        super().__init__(*args, **kwargs)

    def error(self, message):
        raise InputError(message)


def add_scale_arguments(parser: argparse.ArgumentParser, *, default_out: str,
                        grid: bool = False, seeds_help: str | None = None) -> None:
    """--quick, --updates, --num-envs, --num-steps, --seed, --seeds, [--grid],
    --max-steps, --out and --no-progress."""
    c, q = CPU_SCALE, QUICK_SCALE
    parser.add_argument("--quick", action="store_true",
                        help="tiny smoke-test defaults (see 'scale' below)")
    parser.add_argument("--updates", type=int, default=None,
                        help=f"PPO updates per trained run (default {c.updates}; "
                             f"--quick {q.updates})")
    parser.add_argument("--num-envs", type=int, default=None,
                        help=f"parallel training environments (default {c.num_envs}; "
                             f"--quick {q.num_envs})")
    parser.add_argument("--num-steps", type=int, default=None,
                        help=f"rollout steps per update (default {c.num_steps}; "
                             f"--quick {q.num_steps})")
    parser.add_argument("--seed", type=int, default=0, help="training seed (default 0)")
    parser.add_argument("--seeds", type=int, default=None,
                        help=seeds_help or f"evaluation episodes per method, seeds 0..S-1 "
                                           f"(default {c.seeds}; --quick {q.seeds})")
    if grid:
        parser.add_argument("--grid", type=int, nargs=2, metavar=("NZ", "NE"), default=None,
                            help=f"fixed-CBF grid: zeta and eta values (default {c.grid[0]} "
                                 f"{c.grid[1]}, the paper's 100; --quick {q.grid[0]} "
                                 f"{q.grid[1]})")
    parser.add_argument("--max-steps", type=int, default=None,
                        help="episode cap of the evaluation episodes (default: the "
                             f"scenario's; --quick {q.max_steps})")
    parser.add_argument("--out", default=default_out,
                        help=f"output folder (default {default_out})")
    parser.add_argument("--no-progress", action="store_true", help="no training progress bar")


def _positive(flag: str, value) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 1:
        raise InputError(f"{flag} must be an integer >= 1, got {value!r}")
    return int(value)


def resolve_scale(args: argparse.Namespace) -> Scale:
    """The Scale of parsed :func:`add_scale_arguments` flags: the --quick or CPU defaults,
    overridden by every flag given; validated (InputError naming the flag)."""
    base = QUICK_SCALE if getattr(args, "quick", False) else CPU_SCALE
    values = {}
    for flag, name in (("--updates", "updates"), ("--num-envs", "num_envs"),
                       ("--num-steps", "num_steps"), ("--seeds", "seeds")):
        value = getattr(args, name, None)
        values[name] = getattr(base, name) if value is None else _positive(flag, value)
    grid = getattr(args, "grid", None)
    if grid is None:
        values["grid"] = base.grid
    else:
        values["grid"] = (_positive("--grid (zeta count)", grid[0]),
                          _positive("--grid (eta count)", grid[1]))
    max_steps = getattr(args, "max_steps", None)
    values["max_steps"] = base.max_steps if max_steps is None else _positive("--max-steps",
                                                                             max_steps)
    if not 0 <= getattr(args, "seed", 0) < SEED_LIMIT:
        raise InputError(f"--seed must be in [0, 2**32), got {args.seed}")
    return Scale(**values)


def seed_range(first: int, count: int, first_flag: str = "--first-seed",
               count_flag: str = "--seeds") -> list[int]:
    """Seeds first..first+count-1, all in [0, 2**32), or InputError naming the flags."""
    count = _positive(count_flag, count)
    if isinstance(first, bool) or not isinstance(first, int | np.integer) or \
            not 0 <= first < SEED_LIMIT:
        raise InputError(f"{first_flag} must be an integer in [0, 2**32), got {first!r}")
    if first + count > SEED_LIMIT:
        raise InputError(f"{first_flag} + {count_flag} - 1 must be < 2**32, got "
                         f"{first + count - 1}")
    return list(range(int(first), int(first) + count))


def train_config(scenario: str, scale: Scale, seed: int = 0) -> train.TrainConfig:
    """The TrainConfig of an experiment's run: jcbf.train's defaults (reward shaping
    included) with the scale's updates / num_envs / num_steps, no evaluation at the end
    (the experiment evaluates)."""
    try:
        ppo = dataclasses.replace(PPOConfig(), num_envs=scale.num_envs,
                                  num_steps=scale.num_steps)
    except ValueError as err:
        raise InputError(f"--num-envs/--num-steps: {err}") from None
    try:
        return dataclasses.replace(train.TrainConfig(), scenario=scenario, scenario_file=None,
                                   seed=seed, updates=scale.updates, eval_episodes=0, ppo=ppo)
    except ValueError as err:
        raise InputError(str(err)) from None


# ---------------------------------------------------------------------------------------
# Runs
# ---------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class TrainedPolicy:
    """A trained policy and where it came from.

    source: "trained" (by this call), "resumed" (an interrupted run of the same config,
    finished by this call) or "loaded" (an existing run folder, used as it is).
    """

    run_dir: Path
    config: train.TrainConfig
    net_params: Any
    policy: PolicyConfig
    step: int
    source: str

    @property
    def controller(self) -> ControllerConfig:
        return self.config.controller

    def describe(self) -> dict[str, Any]:
        """JSON-ready provenance: run folder, checkpoint step, source, training config."""
        return {"run": str(self.run_dir), "step": self.step, "source": self.source,
                "train_config": to_jsonable(self.config)}


def load_run(run_dir: str | Path, flag: str = "--run") -> TrainedPolicy:
    """The newest checkpoint of a run folder written by ``jcbf.train`` (or
    :func:`train_or_load`); InputError, naming `flag`, when it is not one."""
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise InputError(f"{flag}: '{run_dir}' is not a folder")
    try:
        config = train.read_run_config(run_dir)
        if not (run_dir / checkpoint.CHECKPOINT_DIR).is_dir():
            raise InputError(f"'{run_dir}' has no {checkpoint.CHECKPOINT_DIR}/ folder (not "
                             "a trained run)")
        net_params, policy_config, step = evaluate.load_policy(run_dir)
    except InputError as err:
        raise InputError(f"{flag}: {err}") from None
    return TrainedPolicy(run_dir=run_dir, config=config, net_params=net_params,
                         policy=policy_config, step=int(step), source="loaded")


# One definition, shared with jcbf.train's resume check.
config_differences = train.config_differences


def write_text(path: Path, text: str, what: str) -> Path:
    return atomic_write(path, lambda fh: fh.write(text.encode("utf-8")), what)


def train_or_load(config: train.TrainConfig, scenario: Scenario, run_dir: str | Path,
                  progress: bool = True) -> TrainedPolicy:
    """The policy of `config` trained on `scenario` in `run_dir`, training only what is
    missing.

    * no run in `run_dir`: train it (config.json and scenario.json first, as ``python -m
      jcbf.train`` writes them, so the folder is a run folder for ``--run`` and
      ``jcbf.evaluate``);
    * a run of the same config with a checkpoint at ``config.updates``: load it;
    * a run of the same config with fewer updates (interrupted), or of the same config but
      for fewer ``updates`` (extended): resume and finish it;
    * a run of another config: InputError naming the differing fields.
    """
    run_dir = Path(run_dir)
    config_path = run_dir / train.CONFIG_FILE
    resume = False
    if config_path.exists():
        saved = train.read_run_config(run_dir)
        diff = config_differences(saved, config)
        if diff == ["updates"] and config.updates > saved.updates:
            diff = []  # more updates: extend the run, as `jcbf.train --resume --updates` does
        if diff:
            raise InputError(f"'{run_dir}' holds a run with another config ({', '.join(diff)} "
                             f"differ); remove it, choose another --out, or pass --run "
                             f"{run_dir} to use it as it is")
        steps = []
        if (run_dir / checkpoint.CHECKPOINT_DIR).is_dir():
            mngr = checkpoint.manager(run_dir, create=False)
            steps = checkpoint.available_steps(mngr)
            mngr.close()
        if steps and max(steps) >= config.updates:
            log(f"reusing the trained run in {run_dir} (update {max(steps)})")
            return load_run(run_dir, flag="run folder")
        resume = bool(steps)
    check_writable(config_path, "run folder")
    write_text(run_dir / train.SCENARIO_FILE,
               json.dumps(scenario_to_json(scenario), indent=2), "scenario file")
    write_text(config_path, dump_config(config), "run config")
    log(f"{'resuming' if resume else 'training'} {config.updates} updates of "
        f"{config.ppo.num_envs} x {config.ppo.num_steps} steps on {scenario.name} in "
        f"{run_dir}")
    runner, _ = train.train(config, scenario, run_dir, resume=resume, progress=progress,
                            evaluate_at_end=False)
    return TrainedPolicy(run_dir=run_dir, config=config,
                         net_params=jax.device_get(runner.net_params), policy=config.policy,
                         step=config.updates, source="resumed" if resume else "trained")


# ---------------------------------------------------------------------------------------
# Methods on shared seeds
# ---------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class Evaluation:
    """One method's episodes on a list of seeds.

    method: its name in results and file names ("online", "fixed_min", ...); policy:
    "online", "fixed" or "random"; metrics: name -> [S] per-episode values (DESIGN 2);
    trajectories: rollout.Trajectory with leading axis [S] (untrimmed); env_params: of the
    episodes; cbf_params: the fixed (zeta_a, zeta_o, eta_a, eta_o), else None.
    """

    method: str
    policy: str
    seeds: tuple[int, ...]
    metrics: dict[str, np.ndarray]
    trajectories: rollout.Trajectory
    env_params: env.EnvParams
    cbf_params: tuple[float, ...] | None = None
    wall_s: float | None = None

    @property
    def summary(self) -> dict[str, dict[str, float]]:
        """Mean and std over the seeds of every metric (:func:`jcbf.rollout.metrics.summarize`)."""
        return metrics.summarize(self.metrics)

    def record(self, seed: int) -> dict[str, np.ndarray]:
        """The DESIGN-4 record of the episode of `seed`."""
        index = self.seeds.index(int(seed))
        return rollout.to_record(jax.tree.map(lambda x: x[index], self.trajectories),
                                 self.env_params)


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
        evaluate.policy_rollouts(policy.net_params, policy.policy, params, seeds))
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
    result = sweep.run_sweep(scenario, grid, seeds, controller, max_steps)
    return {name: evaluation_from_sweep(result, p, name) for p, name in enumerate(names)}


def evaluation_from_sweep(result: sweep.SweepResult, index: int,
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
    """The random-CBF baseline on `seeds` (:func:`jcbf.evaluate.random_rollouts`)."""
    seeds = tuple(int(s) for s in seeds)
    params = experiment_env_params(scenario, controller, max_steps)
    start = time.perf_counter()
    trajs, per_episode = jax.block_until_ready(evaluate.random_rollouts(params, seeds))
    return Evaluation(method=method, policy="random", seeds=seeds,
                      metrics=_numpy_metrics(per_episode), trajectories=trajs,
                      env_params=params, wall_s=time.perf_counter() - start)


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
        meta.update(period=rollout.RANDOM_CBF_PERIOD,
                    policy_key="jax.random.fold_in(jax.random.PRNGKey(seed), 1)")
    return evaluate.write_evaluation(ev.trajectories, ev.metrics, ev.env_params, ev.seeds,
                                     Path(out_dir), meta, figures, ev.wall_s)


# ---------------------------------------------------------------------------------------
# Reports
# ---------------------------------------------------------------------------------------


def trace_extremes(record: Mapping[str, np.ndarray], agent: int
                   ) -> tuple[np.ndarray, np.ndarray]:
    """Per-parameter minimum and maximum [4] of one agent's CBF-parameter trace.

    Over the steps before the agent reached its goal (the trace that
    :func:`jcbf.plot.plot_rollout` draws: afterwards the parameters are not used), or over
    the whole episode if it never moved. Raises InputError (naming --agent) for an agent
    that is not in the record.
    """
    params = np.asarray(record["cbf_params"], np.float64)  # [T, N, 4]
    n = params.shape[1]
    if isinstance(agent, bool) or not isinstance(agent, int | np.integer) or \
            not 0 <= agent < n:
        raise InputError(f"--agent must be an agent index in [0, {n - 1}], got {agent!r}")
    if params.shape[0] == 0:
        raise ValueError("the episode has no steps")
    active = ~np.asarray(record["reached"], bool)[:-1, agent]
    trace = params[active, agent] if active.any() else params[:, agent]
    return trace.min(axis=0), trace.max(axis=0)


def _finite(x) -> float | None:
    x = float(x)
    return x if math.isfinite(x) else None


def jsonable(data):
    """Nested data with NumPy scalars/arrays as lists and floats, non-finite as None."""
    if isinstance(data, Mapping):
        return {str(k): jsonable(v) for k, v in data.items()}
    if isinstance(data, list | tuple):
        return [jsonable(v) for v in data]
    if isinstance(data, np.ndarray):
        return jsonable(data.tolist())
    if isinstance(data, bool | np.bool_):
        return bool(data)
    if isinstance(data, int | np.integer):
        return int(data)
    if isinstance(data, float | np.floating):
        return _finite(data)
    if isinstance(data, Path):
        return str(data)
    return data


def write_json(path: str | Path, data: Any, what: str = "file") -> Path:
    text = json.dumps(jsonable(data), indent=2, sort_keys=True, allow_nan=False) + "\n"
    return write_text(Path(path), text, what)


def method_results(evaluations: Sequence[Evaluation]) -> dict[str, dict[str, Any]]:
    """results.json's "methods": per method its policy, cbf_params, seeds, mean/std of
    every metric and the per-episode values (metric -> [S])."""
    out = {}
    for ev in evaluations:
        out[ev.method] = {
            "policy": ev.policy,
            "cbf_params": None if ev.cbf_params is None else list(ev.cbf_params),
            "seeds": list(ev.seeds),
            "metrics": ev.summary,
            "per_episode": {k: np.asarray(v, np.float64).tolist()
                            for k, v in ev.metrics.items()},
        }
    return out


def format_mean_std(stat: Mapping[str, float | None]) -> str:
    """'mean ± std' with 3 and 2 significant digits ('n/a' for a missing value)."""
    mean, std = stat.get("mean"), stat.get("std")
    if mean is None or not math.isfinite(mean):
        return "n/a"
    if std is None or not math.isfinite(std):
        return f"{mean:.3g}"
    return f"{mean:.3g} ± {std:.2g}"


def format_cbf_params(theta: Sequence[float] | None) -> str:
    """'(zeta_a, zeta_o, eta_a, eta_o)' to 3 digits, or '-' when None (online, random)."""
    if theta is None:
        return "-"
    return "(" + ", ".join(f"{float(v):.3g}" for v in theta) + ")"


def metric_label(name: str) -> str:
    return METRIC_LABELS.get(name, name)


def markdown_table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    """A GitHub Markdown table; '|' inside cells is escaped."""
    if any(len(r) != len(header) for r in rows):
        raise ValueError("every row must have one cell per header column")
    esc = lambda c: str(c).replace("|", "\\|")
    lines = ["| " + " | ".join(esc(h) for h in header) + " |",
             "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(esc(c) for c in row) + " |" for row in rows]
    return "\n".join(lines) + "\n"


def metric_table_rows(summary: Mapping[str, Mapping[str, float | None]],
                      columns: Sequence[str] = TABLE_METRICS) -> list[str]:
    """The 'mean ± std' cells of one summary for the given metric columns."""
    return [format_mean_std(summary.get(c, {})) for c in columns]


def methods_table(evaluations: Sequence[Evaluation], columns: Sequence[str] = TABLE_METRICS,
                  labels: Mapping[str, str] | None = None) -> str:
    """One row per method: method, CBF parameters (fixed ones), mean ± std of `columns`."""
    labels = labels or {}
    header = ["method", "CBF parameters (" + ", ".join(CBF_PARAM_NAMES) + ")"]
    header += [metric_label(c) for c in columns]
    rows = [[labels.get(ev.method, ev.method), format_cbf_params(ev.cbf_params)]
            + metric_table_rows(ev.summary, columns) for ev in evaluations]
    return markdown_table(header, rows)


def describe_policy(policy: TrainedPolicy) -> str:
    """One sentence on where the online policy came from (for summary.md)."""
    c = policy.config
    how = {"trained": "trained here", "resumed": "trained here (resumed)",
           "loaded": f"loaded from `{policy.run_dir}`"}[policy.source]
    return (f"Online policy: {how}, {c.updates} PPO updates of {c.ppo.num_envs} x "
            f"{c.ppo.num_steps} steps on `{c.scenario or c.scenario_file}` (training seed "
            f"{c.seed}), checkpoint {policy.step}.")


def write_overall_summary(results_dir: str | Path,
                          experiments: Sequence[str] = EXPERIMENTS) -> Path:
    """results/summary.md: the summary.md of every experiment, in order, under one title
    (an experiment that has none is listed as not run)."""
    results_dir = Path(results_dir)
    parts = ["# Experiments\n",
             "Written by `make experiments` (`experiments/summary.py`); every table is mean ± "
             "std over the seeds named in its section. Each section is "
             "`results/<experiment>/summary.md`.\n"]
    for name in experiments:
        path = results_dir / name / SUMMARY_FILE
        if path.is_file():
            parts.append(path.read_text(encoding="utf-8").strip() + "\n")
        else:
            parts.append(f"## {name}\n\nNot run: no `{path}`.\n")
    return write_text(results_dir / SUMMARY_FILE, "\n".join(parts), "summary")


__all__ = [
    "CPU_SCALE", "EXPERIMENTS", "Evaluation", "ExperimentParser", "QUICK_SCALE", "Scale",
    "TABLE_METRICS", "TrainedPolicy", "add_scale_arguments", "config_differences",
    "describe_policy",
    "evaluate_fixed", "evaluate_online", "evaluate_random", "evaluation_from_sweep",
    "format_cbf_params", "format_mean_std", "load_run", "markdown_table", "method_results",
    "methods_table", "metric_table_rows", "resolve_scale", "scale_epilog", "seed_range",
    "trace_extremes", "train_config", "train_or_load", "write_evaluation", "write_json",
    "write_text",
    "write_overall_summary",
]
