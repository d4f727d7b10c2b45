"""The run folder: its files, and reading a run back (config, scenario, trained policy).

::

    config.json       the resolved TrainConfig (every default spelled out)
    scenario.json     the training scenario, in the scenario-file schema
    metrics.csv       one row per update (training episodes, losses, throughput)
    tb/               TensorBoard event files (the same scalars)
    checkpoints/      orbax checkpoints of the whole RunnerState, every K updates and last
    learning_curve.png
    eval/             evaluation of the final policy (jcbf.evaluate)

The schema lives here, below the training loop, the evaluation CLI and the robot, so
that none of them needs another to read a run (:mod:`jcbf.runs.policy` reads its trained
policy).
"""

from __future__ import annotations

import json
from pathlib import Path

from jcbf.common.errors import InputError
from jcbf.common.files import write_json
from jcbf.config import TrainConfig, to_jsonable, train_config_from_dict
from jcbf.scenarios import Scenario, load_scenario_file, scenario_to_json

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
