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


def _scores(episode_success, deep_collisions=0.0):
    return {"episode_success": episode_success, "success": episode_success,
            "deep_collisions": deep_collisions, "spl": 0.5, "pct_speed": 0.5}


def test_selection_records_the_best_and_last_checkpoints(tmp_path):
    from jcbf.runs import selection

    _, net = write_untrained_run(tmp_path, TINY, POLICY, step=4, num_envs=2)
    nets = {k: perturbed(net, 10 + k) for k in (1, 2, 3, 4)}
    seeds = selection.selection_seeds(3)
    assert seeds == [1000, 1001, 1002]
    # Step 2 and 3 tie on success; 3 has fewer deep collisions; 4 is worse.
    new = [selection.record(tmp_path, k, s, nets[k], seeds) for k, s in (
        (1, _scores(0.2)), (2, _scores(0.9, 1.0)), (3, _scores(0.9, 0.0)),
        (4, _scores(0.5)))]
    assert new == [True, True, True, False]
    saved = runs.read_selection(tmp_path)
    assert (saved["best"], saved["last"]) == (3, 4)
    assert [e["step"] for e in saved["checkpoints"]] == [1, 2, 3, 4]
    # The best network survives in best_checkpoint/, whatever the rotation deletes.
    loaded, _, step = runs.load_policy(tmp_path, "best")
    assert step == 3
    _same(loaded, nets[3])
    # A resumed run replays from step 2: later entries go, the best is recomputed.
    selection.truncate(tmp_path, 2)
    saved = runs.read_selection(tmp_path)
    assert (saved["best"], saved["last"]) == (2, 2)
    # An equal score later keeps the earlier checkpoint (the first to reach it).
    assert selection.record(tmp_path, 3, _scores(0.9, 1.0), nets[4], seeds) is False
    assert runs.read_selection(tmp_path)["best"] == 2


def test_best_needs_a_selection(tmp_path):
    write_untrained_run(tmp_path, TINY, POLICY, step=2, num_envs=2)
    with pytest.raises(InputError, match="step.*select-episodes"):
        runs.load_policy(tmp_path, "best")


@pytest.mark.parametrize("text, expected", [(None, None), ("last", None), ("best", "best"),
                                            ("12", 12)])
def test_parse_step(text, expected):
    from jcbf.cli.common import parse_step

    assert parse_step(text) == expected


@pytest.mark.parametrize("text", ["0", "newest", "1.5"])
def test_parse_step_refuses(text):
    from jcbf.cli.common import parse_step

    with pytest.raises(InputError, match="--step"):
        parse_step(text)
