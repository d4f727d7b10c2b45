"""The run folder: its files, and reading a run back (config, scenario, trained policy).

::

    config.json       the resolved TrainConfig (every default spelled out)
    scenario.json     the training scenario, in the scenario-file schema
    metrics.csv       one row per update (training episodes, losses, throughput)
    tb/               TensorBoard event files (the same scalars)
    checkpoints/      orbax checkpoints of the whole RunnerState, every K updates and last
    learning_curve.png
    eval/             evaluation of the final policy (jcbf.evaluate)

The schema lives here, below both the training loop and the evaluation CLI, so that
neither needs the other to read a run.
"""

from __future__ import annotations

import json
from pathlib import Path

import jax

from jcbf.common.errors import InputError
from jcbf.common.files import write_json
from jcbf.config import TrainConfig, to_jsonable, train_config_from_dict
from jcbf.model import env
from jcbf.scenarios import Scenario, load_scenario_file, scenario_to_json
from jcbf.train import checkpoint
from jcbf.train.sharding import env_mesh, shard_runner
from jcbf.train.state import init_runner

CONFIG_FILE = "config.json"
SCENARIO_FILE = "scenario.json"
METRICS_FILE = "metrics.csv"
EVAL_DIR = "eval"
LEARNING_CURVE_FILE = "learning_curve.png"


def write_run_files(run_dir: Path, config: TrainConfig, scenario: Scenario | None = None
                    ) -> None:
    """config.json (and scenario.json when given), atomically."""
    if scenario is not None:
        write_json(run_dir / SCENARIO_FILE, scenario_to_json(scenario), "scenario file",
                   sort_keys=False)
    write_json(run_dir / CONFIG_FILE, to_jsonable(config), "run config")


def read_run_config(run_dir: Path) -> TrainConfig:
    """The TrainConfig a run was started with (its config.json)."""
    path = run_dir / CONFIG_FILE
    try:
        return train_config_from_dict(json.loads(path.read_text(encoding="utf-8")))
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


def build_runner(config: TrainConfig, env_params: env.EnvParams, mesh=None):
    """The initial RunnerState of a config, sharded over the mesh's devices."""
    if config.algo == "apg":
        from jcbf.train.apg import init_apg_runner  # the APG trainer's own optimisers

        runner = init_apg_runner(jax.random.PRNGKey(config.seed), env_params, config.apg,
                                 config.policy)
    else:
        runner = init_runner(jax.random.PRNGKey(config.seed), env_params, config.ppo,
                             config.policy)
    return shard_runner(runner, env_mesh() if mesh is None else mesh)


def has_checkpoints(run_dir: Path) -> bool:
    """Whether the run folder holds at least one checkpoint."""
    if not (run_dir / checkpoint.CHECKPOINT_DIR).is_dir():
        return False
    return bool(checkpoint.available_steps(checkpoint.manager(run_dir, create=False)))


def load_policy(run_dir: Path, step: int | None = None):
    """(net_params, policy_config, step) from a run folder's checkpoint (default newest).

    Errors name the field ``step`` (the checkpoint asked for) or the run folder."""
    loading = load_policies(run_dir, [step])
    try:
        return next(loading)
    finally:
        loading.close()  # closes the checkpoint manager now, not at garbage collection


def load_policies(run_dir: Path, steps):
    """:func:`load_policy` of each of `steps` (None: the newest), one after the other,
    building the restore target (the config's initial runner) once for all of them."""
    config = read_run_config(run_dir)
    scenario = run_scenario(run_dir)
    env_params = env.make_env_params(scenario, config.controller)
    target = build_runner(config, env_params)
    ckpt_dir = run_dir / checkpoint.CHECKPOINT_DIR
    if not ckpt_dir.is_dir():
        raise InputError(f"'{run_dir}' has no {checkpoint.CHECKPOINT_DIR}/ folder")
    mngr = checkpoint.manager(run_dir, create=False)
    try:
        for step in steps:
            if step is None:
                step, runner = checkpoint.restore_latest(mngr, target)
            else:
                if step not in checkpoint.available_steps(mngr):
                    raise InputError.for_field("step", f"{step}: no such checkpoint; "
                                               f"available: {checkpoint.available_steps(mngr)}")
                step, runner = checkpoint.restore_step(mngr, step, target)
            yield runner.net_params, config.policy, step
    finally:
        mngr.close()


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
