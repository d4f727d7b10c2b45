"""Keeping the selected checkpoint (jcbf.train.ppo.anchor): the Gaussian KL against hand
values, the penalty's gradient, the anchor and rollback bookkeeping against scripted
selection scores, and a resume across a rollback that is bit-identical."""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import make_scenario

from jcbf import policies, train
from jcbf.common.errors import InputError
from jcbf.config import PolicyConfig, PPOConfig, TrainConfig
from jcbf.model import env
from jcbf.runs import checkpoint, selection
from jcbf.train.ppo import anchor
from jcbf.train.ppo.update import compile_update

SCENARIO = make_scenario([[-0.7, 0.5], [0.7, -0.5]], [[0.7, 0.5], [-0.7, -0.5]],
                         [[0.0, 0.0]], max_steps=5, perturb=0.1)
BASE = PPOConfig(num_envs=4, num_steps=8, epochs=2, minibatches=2)
POLICY_CONFIG = PolicyConfig(hidden=16)


def test_gaussian_kl_hand_values():
    # KL(N(0, 1) || N(1, 2^2)) = log 2 + (1 + 1) / 8 - 1/2 per component.
    one = math.log(2.0) + 2.0 / 8.0 - 0.5
    kl = policies.kl_divergence(jnp.zeros(4), jnp.zeros(4), jnp.ones(4),
                                jnp.full(4, math.log(2.0)))
    assert float(kl) == pytest.approx(4 * one, rel=1e-6)
    # Zero against itself, positive otherwise, and not symmetric.
    mean, log_std = jnp.array([0.3, -1.0, 2.0, 0.0]), jnp.array([-0.5, 0.1, 0.0, -2.0])
    assert float(policies.kl_divergence(mean, log_std, mean, log_std)) == pytest.approx(
        0.0, abs=1e-7)
    back = policies.kl_divergence(jnp.ones(4), jnp.full(4, math.log(2.0)), jnp.zeros(4),
                                  jnp.zeros(4))
    assert float(back) == pytest.approx(4 * (-math.log(2.0) + 5.0 / 2.0 - 0.5), rel=1e-6)


def test_gaussian_kl_matches_monte_carlo():
    key = jax.random.PRNGKey(0)
    mean_p, log_std_p = jnp.array([0.2, -0.4, 1.0, 0.0]), jnp.array([-0.5, -0.2, 0.3, 0.0])
    mean_q, log_std_q = jnp.array([0.0, 0.1, 0.5, -0.3]), jnp.array([-0.3, -0.6, 0.0, 0.2])
    z = mean_p + jnp.exp(log_std_p) * jax.random.normal(key, (200_000, 4))
    sample = jnp.mean(policies.log_prob_raw(z, mean_p, log_std_p)
                      - policies.log_prob_raw(z, mean_q, log_std_q))
    exact = policies.kl_divergence(mean_p, log_std_p, mean_q, log_std_q)
    assert float(sample) == pytest.approx(float(exact), rel=0.02)


def test_penalty_is_the_masked_mean_and_pulls_towards_the_anchor():
    out = policies.PolicyOutput(mean=jnp.array([[[1.0, 0, 0, 0]], [[3.0, 0, 0, 0]]]),
                                log_std=jnp.zeros((2, 1, 4)), value=jnp.zeros((2, 1)),
                                team_value=jnp.zeros(2))
    anchor_out = (jnp.zeros((2, 1, 4)), jnp.zeros((2, 1, 4)), jnp.float32(1.0))
    mask = jnp.array([[True], [False]])  # the second agent-step does not count
    penalty, kl = anchor.anchor_penalty(out, anchor_out, mask, coef=2.0)
    assert float(kl) == pytest.approx(0.5)  # (1 - 0)^2 / 2
    assert float(penalty) == pytest.approx(1.0)
    grad = jax.grad(lambda m: anchor.anchor_penalty(out.replace(mean=m), anchor_out, mask,
                                                    2.0)[0])(out.mean)
    np.testing.assert_allclose(grad, [[[2.0, 0, 0, 0]], [[0.0, 0, 0, 0]]])
    # Weight 0 (no checkpoint selected yet): no penalty, no gradient.
    off = anchor_out[:2] + (jnp.float32(0.0),)
    assert float(anchor.anchor_penalty(out, off, mask, 2.0)[0]) == 0.0


def _config(**ppo):
    return dataclasses.replace(
        TrainConfig(), scenario=None, scenario_file="tiny.json", updates=4,
        checkpoint_every=1, keep_checkpoints=10, eval_episodes=0, select_episodes=1,
        policy=POLICY_CONFIG,
        ppo=dataclasses.replace(BASE, **ppo))


def test_options_need_selection_and_ppo():
    with pytest.raises(InputError, match="ppo.anchor_coef.*select_episodes"):
        dataclasses.replace(_config(anchor_coef=1.0), select_episodes=0)
    with pytest.raises(InputError, match="ppo.rollback_margin.*algo 'ppo'"):
        dataclasses.replace(_config(rollback_margin=0.1), algo="apg")
    with pytest.raises(InputError, match="rollback_margin"):
        PPOConfig(rollback_margin=1.5)
    with pytest.raises(InputError, match="anchor_coef"):
        PPOConfig(anchor_coef=-1.0)


def _scripted(monkeypatch, successes):
    """Selection scores that follow `successes` call by call (not played)."""
    calls = iter(successes)

    def play(net_params, policy_config, env_params, seeds):
        return {"episode_success": next(calls), "success": 0.5, "deep_collisions": 0.0,
                "spl": 0.5, "pct_speed": 0.5}

    monkeypatch.setattr(selection, "play_checkpoint", play)


def _saved(run_dir, template, step):
    mngr = checkpoint.manager(run_dir, 10)
    try:
        return checkpoint.restore_step(mngr, step, template)[1]
    finally:
        mngr.close()


def test_rollback_goes_on_from_the_best_and_resumes_bit_identically(tmp_path, monkeypatch):
    config = _config(anchor_coef=1.0, rollback_margin=0.1)
    # Update 1 the best (0.5); 2 falls 0.5 below it (rollback); 3 within the margin; 4
    # falls again (rollback, after the last save).
    _scripted(monkeypatch, [0.5, 0.0, 0.45, 0.0])
    straight, rows = train.train(config, SCENARIO, tmp_path / "straight", progress=False)
    assert all(np.isfinite(r["anchor_kl"]) for r in rows)
    saved = [_saved(tmp_path / "straight", straight, step) for step in (1, 2, 3, 4)]
    net = lambda runner: jax.tree.leaves(runner.net_params)
    same = lambda a, b: all(np.array_equal(x, y) for x, y in zip(net(a), net(b),
                                                                 strict=True))
    # The best became the anchor; every saved checkpoint holds the network it scored.
    for runner in saved:
        assert float(runner.algo_state["anchor_weight"]) == 1.0
        for x, y in zip(jax.tree.leaves(runner.algo_state["anchor"]), net(saved[0]),
                        strict=True):
            np.testing.assert_array_equal(x, y)
    assert [float(r.algo_state["rollback"]) for r in saved] == [0.0, 1.0, 0.0, 1.0]
    assert not any(same(saved[0], r) for r in saved[1:])
    # The last checkpoint asked for a rollback: the run ends on the best's network, with
    # a fresh optimiser (Adam's step count back at 0) and nothing pending.
    assert same(straight, saved[0])
    counts = [x for x in jax.tree.leaves(straight.opt_state) if x.dtype == jnp.int32]
    assert counts and all(int(c) == 0 for c in counts)
    assert float(straight.algo_state["rollback"]) == 0.0
    # Interrupted right after the first rollback's checkpoint, then resumed.
    _scripted(monkeypatch, [0.5, 0.0])
    train.train(dataclasses.replace(config, updates=2), SCENARIO, tmp_path / "half",
                progress=False)
    _scripted(monkeypatch, [0.45, 0.0])
    resumed, _ = train.train(config, SCENARIO, tmp_path / "half", resume=True,
                             progress=False)
    for a, b in zip(jax.tree.leaves(straight), jax.tree.leaves(resumed), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    # Update 3 trained on from the best's network, not from update 2's.
    params = env.training_env_params(SCENARIO, config.controller)
    update_fn, _ = compile_update(saved[1], params, config.ppo, config.policy)
    rolled = anchor.apply_rollback(saved[1], config.ppo)
    assert same(rolled, saved[0]) and float(rolled.algo_state["rollback"]) == 0.0
    assert same(update_fn(rolled, params)[0], saved[2])
    assert not same(update_fn(saved[1], params)[0], saved[2])
