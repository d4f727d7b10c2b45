"""Run folders read back below training (jcbf.runs): the policy's weights from a
checkpoint without building a trainer's state, for both trainers' checkpoints, and the
fallback past a damaged newest checkpoint."""

from __future__ import annotations

import dataclasses

import jax
import numpy as np
import pytest
from conftest import make_scenario, perturbed, write_untrained_run

from jcbf import runs
from jcbf.common.errors import InputError
from jcbf.config import APGConfig, PolicyConfig, TrainConfig
from jcbf.model import env
from jcbf.runs import checkpoint
from jcbf.train.runner import build_runner

TINY = make_scenario([[-1.0, 0.0], [1.0, 0.0]], [[1.0, 0.0], [-1.0, 0.0]], [[0.0, 1.5]],
                     name="tiny")
POLICY = PolicyConfig(hidden=8)


def _same(a, b):
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


def test_ppo_checkpoint_gives_its_weights(tmp_path):
    _, net = write_untrained_run(tmp_path, TINY, POLICY, step=3, num_envs=2)
    loaded, config, step = runs.load_policy(tmp_path)
    assert step == 3 and config == POLICY
    _same(loaded, net)
    with pytest.raises(InputError, match="step"):
        runs.load_policy(tmp_path, step=4)


def test_apg_checkpoint_gives_its_weights(tmp_path):
    """APG's runner holds two optimiser states: the partial restore reads past them."""
    config = dataclasses.replace(
        TrainConfig(), scenario=None, scenario_file="tiny.json", algo="apg",
        apg=APGConfig(num_envs=2, horizon=2, critic_epochs=1, critic_minibatches=1),
        policy=POLICY, updates=2, checkpoint_every=2, eval_episodes=0)
    runs.write_run_files(tmp_path, config, TINY)
    runner = build_runner(config, env.make_env_params(TINY, config.controller))
    runner = runner.replace(net_params=perturbed(jax.device_get(runner.net_params), 2))
    mngr = checkpoint.manager(tmp_path)
    checkpoint.save(mngr, 2, runner)
    mngr.close()
    loaded, _, step = runs.load_policy(tmp_path)
    assert step == 2
    _same(loaded, jax.device_get(runner.net_params))


def test_a_damaged_newest_checkpoint_falls_back_with_a_warning(tmp_path):
    _, older = write_untrained_run(tmp_path, TINY, POLICY, step=2, num_envs=2, seed=1)
    write_untrained_run(tmp_path, TINY, POLICY, step=4, num_envs=2, seed=2)
    newest = tmp_path / checkpoint.CHECKPOINT_DIR / "4"
    for path in newest.rglob("*"):  # every file of the newest checkpoint truncated
        if path.is_file():
            path.write_bytes(b"\0" * 4)
    with pytest.warns(UserWarning, match="unreadable"):
        loaded, _, step = runs.load_policy(tmp_path)
    assert step == 2
    _same(loaded, older)
