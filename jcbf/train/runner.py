"""The initial runner of a training config, whichever its algorithm."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import jax

from jcbf.common.errors import InputError
from jcbf.config import PolicyConfig, TrainConfig
from jcbf.model import env
from jcbf.runs.files import CONFIG_FILE
from jcbf.runs.policy import load_policy
from jcbf.train.apg.update import init_apg_runner
from jcbf.train.es.update import init_es_runner, resolve_horizon
from jcbf.train.ppo.collect import warm_up
from jcbf.train.ppo.state import init_runner
from jcbf.train.sharding import env_mesh, shard_runner


def resolve_config(config: TrainConfig, scenario) -> TrainConfig:
    """`config` with what depends on the scenario filled in: ES's horizon (None: the
    scenario's max_steps, :func:`jcbf.train.es.resolve_horizon`). Other configs are
    returned as they are."""
    if config.algo != "es":
        return config
    return dataclasses.replace(config, es=resolve_horizon(
        config.es, env.training_env_params(scenario, config.controller)))


def build_runner(config: TrainConfig, env_params: env.EnvParams, mesh=None,
                 warm: bool = True):
    """The initial RunnerState of a config, sharded over the mesh's devices.

    `warm` (a fresh run; a resumed run, whose state comes from its checkpoint, passes
    False) also applies what only a run's start does: the network of
    ``config.init_from`` (:func:`initial_network`) and PPO's phase warm-up when
    ``config.ppo.warmup`` (played under that network)."""
    if config.algo == "apg":  # the APG trainer has its own optimisers
        runner = init_apg_runner(jax.random.PRNGKey(config.seed), env_params, config.apg,
                                 config.policy)
    elif config.algo == "es":
        runner = init_es_runner(jax.random.PRNGKey(config.seed), env_params, config.es,
                                config.policy)
    else:
        runner = init_runner(jax.random.PRNGKey(config.seed), env_params, config.ppo,
                             config.policy)
    if warm and config.init_from is not None:
        net_params, _ = initial_network(config, runner.net_params)
        # Adam's state holds no parameter values (its moments start at zero), so the
        # fresh optimiser state built for the fresh network serves the loaded one.
        runner = runner.replace(net_params=net_params)
    runner = shard_runner(runner, env_mesh() if mesh is None else mesh)
    if warm and config.algo == "ppo" and config.ppo.warmup:
        runner = warm_up(runner, env_params, config.ppo, config.policy)
    return runner


def initial_network(config: TrainConfig, fresh=None):
    """(net_params, step) of ``config.init_from``'s checkpoint ``config.init_step`` (the
    step a number, whichever way it was named), checked against `fresh` when given (the
    network a fresh run would build: same tree, shapes and dtypes). InputError naming
    ``init_from`` when the run's PolicyConfig differs."""
    source = Path(config.init_from)
    if not (source / CONFIG_FILE).is_file():
        raise InputError.for_field("init_from", f"'{source}' is not a run folder (no "
                                   f"{CONFIG_FILE})")
    step = None if config.init_step == "last" else config.init_step
    try:
        net_params, policy_config, step = load_policy(source, step)
    except InputError as err:  # "step" is the loader's name for what is init_step here
        raise (err.renamed("init_step") if err.field == "step" else err) from None
    adds_shares = adds_share_output(policy_config, config.policy)
    if policy_config != config.policy and not adds_shares:
        differ = [f.name for f in dataclasses.fields(policy_config)
                  if getattr(policy_config, f.name) != getattr(config.policy, f.name)]
        raise InputError.for_field(
            "init_from", f"'{config.init_from}' was trained with another policy (its "
            f"PolicyConfig differs in {', '.join(differ)}); fine-tuning needs the same one, "
            "or the same one with the 'share' output added")
    if fresh is None:
        return net_params, step
    if adds_shares:
        # The source has no share group: every group it has is loaded, and the shares
        # start at the fresh network's (every share ~1/2: the reciprocal rows the source
        # was trained on, jcbf.policies.shares).
        if set(net_params["params"]) != set(fresh["params"]) - {"share"}:
            raise InputError.for_field("init_from", f"'{config.init_from}' holds a network "
                                       "of other groups than this run's")
        net_params = {**net_params, "params": {**fresh["params"], **net_params["params"]}}
    same = jax.tree.map(lambda a, b: (a.shape, a.dtype) == (b.shape, b.dtype),
                        net_params, fresh)
    if not all(jax.tree.leaves(same)):  # the same PolicyConfig builds the same network
        raise InputError.for_field("init_from", f"'{config.init_from}' holds a network "
                                   "of other shapes than this run's")
    return net_params, step


def adds_share_output(source: PolicyConfig, target: PolicyConfig) -> bool:
    """Whether `target` is `source` with the "share" output added (and nothing else
    changed but the shares' own priority gain): a fine-tune that learns shares from a run
    trained without them (PPO cannot train shares; ES and APG can)."""
    if "share" in source.outputs or "share" not in target.outputs:
        return False
    without = tuple(o for o in target.outputs if o != "share")
    return dataclasses.replace(target, outputs=without,
                               share_priority_gain=source.share_priority_gain) == source


def resolve_init_step(config: TrainConfig) -> TrainConfig:
    """`config` with ``init_step`` the number of the checkpoint it names ("best" and
    "last" resolved now, so that the saved config rebuilds the same start even if the
    source run goes on); `config` itself when it starts fresh."""
    if config.init_from is None:
        return config
    return dataclasses.replace(config, init_step=int(initial_network(config)[1]))
