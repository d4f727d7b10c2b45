"""Trained runs of an experiment: train a run folder, resume it, or load it as it is."""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path
from typing import Any

import jax

from jcbf.common.errors import InputError
from jcbf.common.files import check_writable
from jcbf.config import ControllerConfig, PolicyConfig, TrainConfig, to_jsonable
from jcbf.runs import (
    CONFIG_FILE,
    checkpoint,
    config_differences,
    load_policy,
    read_run_config,
    write_run_files,
)
from jcbf.scenarios import Scenario
from jcbf.train.loop import train
from jcbf.train.runner import resolve_config


def log(message: str) -> None:
    """One progress line on stderr."""
    print(message, file=sys.stderr, flush=True)


@dataclasses.dataclass(frozen=True)
class TrainedPolicy:
    """A trained policy and where it came from.

    source: "trained" (by this call), "resumed" (an interrupted run of the same config,
    finished by this call) or "loaded" (an existing run folder, used as it is).
    """

    run_dir: Path
    config: TrainConfig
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


def load_run(run_dir: str | Path, field: str | None = "run") -> TrainedPolicy:
    """The newest checkpoint of a run folder written by ``jcbf.train`` (or
    :func:`train_or_load`); InputError, naming `field` (if any), when it is not one."""
    run_dir = Path(run_dir)

    def error(detail: str) -> InputError:
        return (InputError(detail) if field is None
                else InputError.for_field(field, detail, sep=": "))

    if not run_dir.is_dir():
        raise error(f"'{run_dir}' is not a folder")
    try:
        config = read_run_config(run_dir)
        if not (run_dir / checkpoint.CHECKPOINT_DIR).is_dir():
            raise InputError(f"'{run_dir}' has no {checkpoint.CHECKPOINT_DIR}/ folder (not "
                             "a trained run)")
        net_params, policy_config, step = load_policy(run_dir)
    except InputError as err:
        raise error(str(err)) from None
    return TrainedPolicy(run_dir=run_dir, config=config, net_params=net_params,
                         policy=policy_config, step=int(step), source="loaded")


def train_or_load(config: TrainConfig, scenario: Scenario, run_dir: str | Path,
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
    config_path = run_dir / CONFIG_FILE
    resume = False
    if config_path.exists():
        saved = read_run_config(run_dir)
        diff = config_differences(saved, config)
        if diff == ["updates"] and config.updates > saved.updates:
            diff = []  # more updates: extend the run, as `jcbf.train --resume --updates` does
        if diff:
            raise InputError.for_field(
                "run", f"'{run_dir}' holds a run with another config ({', '.join(diff)} "
                "differ); remove it, write to another folder, or give that folder as the "
                "run to use it as it is", sep=": ")
        steps = []
        if (run_dir / checkpoint.CHECKPOINT_DIR).is_dir():
            mngr = checkpoint.manager(run_dir, create=False)
            steps = checkpoint.available_steps(mngr)
            mngr.close()
        if steps and max(steps) >= config.updates:
            log(f"reusing the trained run in {run_dir} (update {max(steps)})")
            return load_run(run_dir, field=None)
        resume = bool(steps)
    check_writable(config_path, "run folder")
    write_run_files(run_dir, config, scenario)
    per_update = resolve_config(config, scenario).env_steps_per_update
    log(f"{'resuming' if resume else 'training'} {config.updates} updates of "
        f"{config.num_envs} x {per_update // config.num_envs} steps "
        f"({config.algo}) on {scenario.name} in "
        f"{run_dir}")
    runner, _ = train(config, scenario, run_dir, resume=resume, progress=progress,
                       evaluate_at_end=False)
    return TrainedPolicy(run_dir=run_dir, config=config,
                         net_params=jax.device_get(runner.net_params), policy=config.policy,
                         step=config.updates, source="resumed" if resume else "trained")


def seed_run_dirs(path: str | Path, flag: str) -> list[Path]:
    """A run folder, or the ``seed<k>`` run folders of a learned row (as the experiments
    write them), in seed order; InputError naming `flag` when it is neither."""
    path = Path(path)
    if (path / "config.json").exists():
        return [path]
    seeds = sorted(p for p in path.glob("seed*") if (p / "config.json").exists())
    if not seeds:
        raise InputError(f"{flag}: '{path}' is neither a run folder nor a folder of "
                         "seed<k> run folders")
    return seeds
