"""The initial runner of a training config, whichever its algorithm."""

from __future__ import annotations

import jax

from jcbf.config import TrainConfig
from jcbf.model import env
from jcbf.train.apg.update import init_apg_runner
from jcbf.train.ppo.collect import warm_up
from jcbf.train.ppo.state import init_runner
from jcbf.train.sharding import env_mesh, shard_runner


def build_runner(config: TrainConfig, env_params: env.EnvParams, mesh=None,
                 warm: bool = True):
    """The initial RunnerState of a config, sharded over the mesh's devices (PPO's with
    its phase warm-up when ``config.ppo.warmup`` and `warm`; a resumed run, whose state
    comes from its checkpoint, skips it)."""
    if config.algo == "apg":  # the APG trainer has its own optimisers
        runner = init_apg_runner(jax.random.PRNGKey(config.seed), env_params, config.apg,
                                 config.policy)
    else:
        runner = init_runner(jax.random.PRNGKey(config.seed), env_params, config.ppo,
                             config.policy)
    runner = shard_runner(runner, env_mesh() if mesh is None else mesh)
    if warm and config.algo == "ppo" and config.ppo.warmup:
        runner = warm_up(runner, env_params, config.ppo, config.policy)
    return runner
