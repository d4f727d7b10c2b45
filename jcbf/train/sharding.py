"""Devices: the environment axis of a :class:`~jcbf.train.state.RunnerState` sharded over a
1-D mesh, parameters replicated; the same program runs on one device or many hosts."""

from __future__ import annotations

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from jcbf.train.state import PER_ENV_ALGO_STATE, RunnerState


def env_mesh(devices=None) -> Mesh:
    """A 1-D mesh named "env" over the given (default: all) devices."""
    devices = jax.devices() if devices is None else devices
    return Mesh(np.asarray(devices), ("env",))


def _place(tree, sharding):
    """Host copies of `tree`'s leaves laid out by `sharding`, built shard by shard from
    the (identical) host value, so it also works when the mesh spans several processes."""
    def one(x):
        host = np.asarray(x)
        return jax.make_array_from_callback(host.shape, sharding, lambda index: host[index])

    return jax.tree.map(one, tree)


def shard_runner(runner: RunnerState, mesh: Mesh) -> RunnerState:
    """Place the environment axis of env_state/stats across the mesh; replicate the rest.

    num_envs must be divisible by the number of devices.
    """
    split = NamedSharding(mesh, PartitionSpec("env"))
    replicated = NamedSharding(mesh, PartitionSpec())
    return runner.replace(
        net_params=_place(runner.net_params, replicated),
        opt_state=_place(runner.opt_state, replicated),
        env_state=_place(runner.env_state, split),
        stats=_place(runner.stats, split),
        key=_place(runner.key, replicated),
        update=_place(runner.update, replicated),
        algo_state={k: _place(v, split if k in PER_ENV_ALGO_STATE else replicated)
                    for k, v in runner.algo_state.items()},
    )
