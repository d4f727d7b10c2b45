"""Training: PPO (default) or APG of the GNN CBF-tuning policy, one compiled update, a
thin host loop.

* :mod:`~jcbf.train.state`: RunnerState, Transition, episode statistics, the optimiser;
* :mod:`~jcbf.train.collect`: experience collection with auto-reset;
* :mod:`~jcbf.train.losses`: GAE and the clipped PPO losses (pure functions);
* :mod:`~jcbf.train.update`: the one jitted update, compiled ahead of time;
* :mod:`~jcbf.train.apg`: analytic policy gradients through env.step and the QP
  (``TrainConfig.algo = "apg"``), its update compiled the same way;
* :mod:`~jcbf.train.sharding`: the environment axis over devices;
* :mod:`~jcbf.train.checkpoint`: orbax checkpoints with a damaged-checkpoint fallback;
* :mod:`~jcbf.train.logging`: metrics.csv and TensorBoard;
* :mod:`~jcbf.train.run_folder`: the run folder's files; reading a run back;
* :mod:`~jcbf.train.loop`: the host loop, :func:`train`.

Configs: :class:`jcbf.config.PPOConfig`, :class:`jcbf.config.APGConfig`,
:class:`jcbf.config.TrainConfig`.
"""

from jcbf.train.collect import collect, episode_summary
from jcbf.train.loop import check_devices, train
from jcbf.train.losses import (
    clipped_policy_loss,
    clipped_value_loss,
    compute_gae,
    gae_inputs,
    normalize_advantages,
    ppo_loss,
)
from jcbf.train.run_folder import (
    CONFIG_FILE,
    METRICS_FILE,
    SCENARIO_FILE,
    build_runner,
    config_differences,
    has_checkpoints,
    load_policy,
    read_run_config,
    run_scenario,
    write_run_files,
)
from jcbf.train.sharding import env_mesh, shard_runner
from jcbf.train.state import (
    EpisodeStats,
    RunnerState,
    Transition,
    init_runner,
    make_optimizer,
    zero_stats,
)
from jcbf.train.update import compile_update, compiled_update, update

__all__ = [
    "CONFIG_FILE", "METRICS_FILE", "SCENARIO_FILE", "EpisodeStats", "RunnerState",
    "Transition", "build_runner", "check_devices", "clipped_policy_loss", "clipped_value_loss",
    "collect", "compile_update", "compiled_update", "compute_gae", "config_differences",
    "gae_inputs",
    "env_mesh", "episode_summary", "has_checkpoints", "init_runner", "load_policy",
    "make_optimizer", "normalize_advantages", "ppo_loss", "read_run_config", "run_scenario",
    "shard_runner", "train", "update", "write_run_files", "zero_stats",
]
