"""Run folders, below training, evaluation and deployment.

* :mod:`~jcbf.runs.files`: the run folder's files (config, scenario, metrics), reading a
  run's config and scenario back;
* :mod:`~jcbf.runs.checkpoint`: orbax checkpoints of the whole runner, atomic, with a
  damaged-checkpoint fallback;
* :mod:`~jcbf.runs.policy`: a trained policy's network from a checkpoint, without a
  trainer's state (what evaluation, the robot and its export read);
* :mod:`~jcbf.runs.selection`: the best and last checkpoints on held-out selection
  seeds (``selection.json``, ``best_checkpoint/``; ``--step best|last|N``).
"""

from jcbf.runs.checkpoint import CHECKPOINT_DIR, has_checkpoints
from jcbf.runs.files import (
    CONFIG_FILE,
    EVAL_DIR,
    LEARNING_CURVE_FILE,
    METRICS_FILE,
    SCENARIO_FILE,
    config_differences,
    read_run_config,
    run_scenario,
    write_run_files,
)
from jcbf.runs.policy import load_policies, load_policy
from jcbf.runs.selection import SELECTION_FILE, read_selection

__all__ = [
    "CHECKPOINT_DIR", "CONFIG_FILE", "EVAL_DIR", "LEARNING_CURVE_FILE", "METRICS_FILE",
    "SCENARIO_FILE", "SELECTION_FILE", "config_differences", "has_checkpoints",
    "load_policies", "load_policy", "read_run_config", "read_selection",
    "run_scenario", "write_run_files",
]
