"""Slow: PPO really learns on poc (run with `make test-slow`, excluded from `make test`).

The untrained policy outputs theta ~ (1, 1, 1.5, 1.5) for everyone, which already solves
most poc layouts slowly; training must keep (nearly) every episode successful while
reaching the goals markedly sooner, on held-out evaluation seeds.
"""

from __future__ import annotations

import dataclasses

import jax
import numpy as np
import pytest

from jcbf import rollout, train
from jcbf.config import TrainConfig
from jcbf.model import env
from jcbf.scenarios import get_scenario
from jcbf.train import ppo

pytestmark = pytest.mark.slow

SEEDS = range(20)


def _eval(net_params, config, params):
    _, metrics = rollout.online_episodes(net_params, config.policy, params, SEEDS)
    return {k: float(np.mean(v)) for k, v in jax.device_get(metrics).items()}


def test_ppo_learns_poc(tmp_path):
    config = dataclasses.replace(TrainConfig(), updates=60, eval_episodes=0)
    scenario = get_scenario("poc")
    params = env.make_env_params(scenario, config.controller)
    initial = ppo.init_runner(jax.random.PRNGKey(config.seed), params, config.ppo,
                                config.policy)
    before = _eval(initial.net_params, config, params)
    runner, rows = train.train(config, scenario, tmp_path, progress=False)
    after = _eval(jax.device_get(runner.net_params), config, params)
    print("before", before, "\nafter", after)
    assert after["episode_success"] >= 0.95
    assert after["steps_to_goal"] <= 0.95 * before["steps_to_goal"]
    assert after["pct_speed"] >= before["pct_speed"] + 0.02
    # The training log moves the same way: its last whole episodes (sampled actions) are
    # shorter than the untrained network's. (The log has no early whole episodes to
    # compare with: the clocks start staggered and T = 8, so the first whole poc episode
    # ends after about 40 updates.)
    late = np.nanmean([float(r["episode_length"]) for r in rows[-10:]])
    assert late < before["steps_to_goal"]
