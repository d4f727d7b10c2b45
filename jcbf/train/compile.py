"""Ahead-of-time compilation of a trainer's update, cached per process (PPO and APG)."""

from __future__ import annotations

import time

import jax

from jcbf.config import PolicyConfig
from jcbf.model import env
from jcbf.train.state import RunnerState

_EXECUTABLES: dict = {}


def compile_cached(jitted, runner: RunnerState, env_params: env.EnvParams, algo_config,
                   policy_config: PolicyConfig):
    """(executable, compile seconds) of a jitted update ``(runner, env_params,
    algo_config, policy_config)`` (the last two static): PPO's (:mod:`jcbf.train.ppo`) or
    APG's (:mod:`jcbf.train.apg`).

    Ahead-of-time compiled, so a call with anything else (a changed dtype, a weak type,
    another sharding) is an error rather than a silent retrace. Executables are cached
    per process: a resumed run in the same process (tests) does not compile again.
    """
    spec = lambda tree: (jax.tree.structure(tree), tuple(
        (x.shape, x.dtype, getattr(x, "weak_type", False), getattr(x, "sharding", None))
        for x in jax.tree.leaves(tree)))
    cache_key = (jitted, spec(runner), spec(env_params), algo_config, policy_config)
    if cache_key in _EXECUTABLES:
        return _EXECUTABLES[cache_key], 0.0
    t0 = time.perf_counter()
    executable = jitted.lower(runner, env_params, algo_config, policy_config).compile()
    _EXECUTABLES[cache_key] = executable
    return executable, time.perf_counter() - t0
