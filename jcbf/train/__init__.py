"""Training: PPO (default), APG or ES of the GNN CBF-tuning policy, one compiled update, a
thin host loop. One folder per algorithm, the shared pieces beside them:

* :mod:`~jcbf.train.ppo`: PPO (collection, losses, update);
* :mod:`~jcbf.train.apg`: analytic policy gradients (``TrainConfig.algo = "apg"``);
* :mod:`~jcbf.train.es`: evolution strategies on the mean action (``algo = "es"``);
* :mod:`~jcbf.train.state`: the RunnerState both carry and checkpoint;
* :mod:`~jcbf.train.episodes`: episode statistics, auto-reset, the logged summary;
* :mod:`~jcbf.train.returns`: GAE;
* :mod:`~jcbf.train.compile`: ahead-of-time compilation, cached per process;
* :mod:`~jcbf.train.runner`: the initial runner of a config;
* :mod:`~jcbf.train.sharding`: the environment axis over devices;
* :mod:`~jcbf.train.logging`: metrics.csv and TensorBoard;
* :mod:`~jcbf.train.loop`: the host loop, :func:`train`.

The run folder and its checkpoints are :mod:`jcbf.runs` (below training). Configs:
:class:`jcbf.config.PPOConfig`, :class:`jcbf.config.APGConfig`, :class:`jcbf.config.ESConfig`,
:class:`jcbf.config.TrainConfig`.
"""

from jcbf.train.episodes import EpisodeStats, episode_summary, zero_stats
from jcbf.train.loop import check_devices, train
from jcbf.train.returns import compute_gae
from jcbf.train.runner import build_runner, resolve_config
from jcbf.train.sharding import env_mesh, shard_runner
from jcbf.train.state import RunnerState

__all__ = [
    "EpisodeStats", "RunnerState", "build_runner", "check_devices", "compute_gae",
    "env_mesh", "episode_summary", "resolve_config", "shard_runner", "train",
    "zero_stats",
]
