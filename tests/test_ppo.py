"""PPO pieces against hand-computed values and invariances; the compiled update."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import make_scenario

from jcbf import train
from jcbf.config import ControllerConfig, PolicyConfig, PPOConfig
from jcbf.model import env
from jcbf.train import ppo

# A small two-agent swap past one obstacle; 5-step episodes, so the 8-step rollouts below
# cross episode boundaries and exercise the auto-reset.
SCENARIO = make_scenario([[-0.7, 0.5], [0.7, -0.5]], [[0.7, 0.5], [-0.7, -0.5]],
                         [[0.0, 0.0]], max_steps=5, perturb=0.1)
# The individual objective (per-agent returns [B, N]); the team's pieces: test_losses.py.
PPO_CONFIG = PPOConfig(num_envs=4, num_steps=8, epochs=2, minibatches=2,
                       objective="individual")
POLICY_CONFIG = PolicyConfig(hidden=16)
ENV_PARAMS = env.make_env_params(SCENARIO, ControllerConfig(collision_penalty=5.0))


def naive_gae(rewards, values, terminals, last_values, gamma, lam):
    """Textbook loop, one trajectory at a time (the independent reference)."""
    rewards, values, terminals = map(np.asarray, (rewards, values, terminals))
    adv = np.zeros_like(values)
    running = np.zeros_like(last_values)
    next_value = np.asarray(last_values)
    for t in reversed(range(len(rewards))):
        cont = 1.0 - terminals[t]
        delta = rewards[t] + gamma * next_value * cont - values[t]
        running = delta + gamma * lam * cont * running
        adv[t] = running
        next_value = values[t]
    return adv


def test_gae_hand_computed():
    rewards = jnp.array([1.0, 2.0, 3.0])
    values = jnp.array([0.5, 0.6, 0.7])
    last = jnp.array(0.8)
    adv, ret = train.compute_gae(rewards, values, jnp.zeros(3, bool), last, 0.9, 0.8)
    # delta_2 = 3 + .9 * .8 - .7; A_1 = delta_1 + .72 A_2; A_0 = delta_0 + .72 A_1
    np.testing.assert_allclose(adv, [4.067168, 4.2044, 3.02], rtol=1e-6)
    np.testing.assert_allclose(ret, np.asarray(adv) + np.asarray(values), rtol=1e-6)
    # A terminal after step 1 cuts both the bootstrap and the trace.
    adv, _ = train.compute_gae(rewards, values, jnp.array([False, True, False]), last, 0.9, 0.8)
    np.testing.assert_allclose(adv, [1.04 + 0.72 * 1.4, 1.4, 3.02], rtol=1e-6)


@pytest.mark.parametrize("lam", [0.0, 0.95, 1.0])
def test_gae_matches_reference_loop_over_batched_axes(lam):
    rng = np.random.default_rng(0)
    shape = (12, 3, 2)  # [T, E, N]
    rewards = rng.normal(size=shape).astype(np.float32)
    values = rng.normal(size=shape).astype(np.float32)
    terminals = rng.random(shape) < 0.2
    last = rng.normal(size=shape[1:]).astype(np.float32)
    adv, _ = train.compute_gae(jnp.asarray(rewards), jnp.asarray(values), jnp.asarray(terminals),
                             jnp.asarray(last), 0.97, lam)
    np.testing.assert_allclose(adv, naive_gae(rewards, values, terminals, last, 0.97, lam),
                               rtol=1e-5, atol=1e-5)


def test_gae_lambda_one_is_discounted_return_minus_value():
    rewards = np.array([1.0, -1.0, 0.5, 2.0], np.float32)
    values = np.array([0.3, 0.1, -0.2, 0.4], np.float32)
    gamma, last = 0.9, 1.5
    returns = [sum(gamma ** (k - t) * rewards[k] for k in range(t, 4)) + gamma ** (4 - t) * last
               for t in range(4)]
    adv, ret = train.compute_gae(jnp.asarray(rewards), jnp.asarray(values), jnp.zeros(4, bool),
                               jnp.asarray(last), gamma, 1.0)
    np.testing.assert_allclose(ret, returns, rtol=1e-5)


def test_clipped_policy_loss_pieces():
    adv = jnp.array([1.0, -1.0, 2.0, -2.0])
    mask = jnp.array([True, True, True, False])
    old = jnp.zeros(4)
    # ratio 1: the loss is -mean(A) over the mask; no KL, nothing clipped.
    loss, kl, clip_frac = ppo.clipped_policy_loss(old, old, adv, mask, 0.2)
    assert float(loss) == pytest.approx(-(1 - 1 + 2) / 3)
    assert float(kl) == 0.0 and float(clip_frac) == 0.0
    # ratio 1.5 on positive advantages is clipped to 1.2, on negative ones it is not.
    new = jnp.log(jnp.full(4, 1.5))
    loss, kl, clip_frac = ppo.clipped_policy_loss(new, old, adv, mask, 0.2)
    expected = -(1.2 * 1.0 + 1.5 * -1.0 + 1.2 * 2.0) / 3
    assert float(loss) == pytest.approx(expected, rel=1e-6)
    assert float(kl) == pytest.approx(0.5 - np.log(1.5), rel=1e-5)
    assert float(clip_frac) == 1.0
    # Gradients: zero where the clip is active (A > 0, r > 1 + eps), -A r / n elsewhere.
    grad = jax.grad(lambda lp: ppo.clipped_policy_loss(lp, old, adv, mask, 0.2)[0])(new)
    np.testing.assert_allclose(grad, [0.0, 1.5 / 3, 0.0, 0.0], atol=1e-7)


def test_clipped_value_loss_hand_computed():
    old = jnp.array([0.0, 0.0, 1.0])
    returns = jnp.array([1.0, -1.0, 1.0])
    value = jnp.array([0.5, 0.1, 1.0])
    mask = jnp.array([True, True, False])
    # Entry 0: unclipped (0.5-1)^2 = .25, clipped V 0.2 -> (0.2-1)^2 = .64 -> .64.
    # Entry 1: unclipped 1.21, clipped 0.1 -> 1.21. Entry 2 is masked out.
    loss = ppo.clipped_value_loss(value, old, returns, mask, 0.2)
    assert float(loss) == pytest.approx(0.5 * (0.64 + 1.21) / 2, rel=1e-6)


def test_normalize_advantages_ignores_masked_entries():
    adv = jnp.array([1.0, 3.0, 1000.0])
    mask = jnp.array([True, True, False])
    out = ppo.normalize_advantages(adv, mask)
    np.testing.assert_allclose(out[:2], [-1.0, 1.0], rtol=1e-6)


@pytest.fixture(scope="module")
def runner():
    return ppo.init_runner(jax.random.PRNGKey(3), ENV_PARAMS, PPO_CONFIG, POLICY_CONFIG)


_jit_rollout = jax.jit(ppo.collect, static_argnames=("ppo_config", "policy_config"))


def test_initial_clocks_are_staggered_over_the_episode():
    """Fresh environments start at random steps in [0, max_steps) (not in lock-step), so
    their episodes end at different updates; positions are those of a fresh reset."""
    params = env.make_env_params(SCENARIO, ControllerConfig(), max_steps=100)
    config = dataclasses.replace(PPO_CONFIG, num_envs=64)
    fresh = ppo.init_runner(jax.random.PRNGKey(5), params, config, POLICY_CONFIG)
    clocks = np.asarray(fresh.env_state.t)
    assert clocks.shape == (64,) and clocks.min() >= 0 and clocks.max() < 100
    assert len(np.unique(clocks)) > 32  # 64 uniform draws from 100 values
    np.testing.assert_array_equal(np.asarray(fresh.env_state.positions),
                                  np.asarray(fresh.env_state.starts))


def test_rollout_auto_resets_finished_episodes(runner):
    _, transitions, episodes = _jit_rollout(runner, ENV_PARAMS, PPO_CONFIG, POLICY_CONFIG)
    t = np.asarray(transitions.state.t)  # [T, E]: the step count the policy saw
    done = np.asarray(episodes["done"])
    assert done.any(), "the test needs episodes that end inside the rollout"
    for e in range(PPO_CONFIG.num_envs):
        for step in range(PPO_CONFIG.num_steps - 1):
            if done[step, e]:
                assert t[step + 1, e] == 0  # a fresh episode
                pos = np.asarray(transitions.state.positions[step + 1, e])
                np.testing.assert_array_equal(
                    pos, np.asarray(transitions.state.starts[step + 1, e]))
            else:
                assert t[step + 1, e] == t[step, e] + 1
    # End flags: every agent's return at an episode end; active excludes reached agents.
    end = np.asarray(transitions.end)
    assert np.all(end[done])
    np.testing.assert_array_equal(np.asarray(transitions.episode_end), done)
    reached = np.asarray(transitions.state.reached)
    assert not np.any(np.asarray(transitions.active) & reached)


def test_loss_ignores_inactive_agent_steps(runner):
    _, transitions, _ = _jit_rollout(runner, ENV_PARAMS, PPO_CONFIG, POLICY_CONFIG)
    batch = jax.tree.map(lambda x: x[0], transitions)  # [E] environment-steps
    # Mark one agent of every env inactive and scramble its data.
    active = batch.active.at[:, 1].set(False)
    adv = jnp.ones_like(batch.value).at[:, 0].set(jnp.arange(4.0))
    ret = jnp.zeros_like(batch.value)
    clean = batch.replace(active=active)
    dirty = clean.replace(z=clean.z.at[:, 1].set(7.0),
                          log_prob=clean.log_prob.at[:, 1].set(-50.0),
                          value=clean.value.at[:, 1].set(99.0))
    grad = jax.grad(lambda p, b: ppo.ppo_loss(p, b, adv, ret, PPO_CONFIG, POLICY_CONFIG)[0])
    g_clean, g_dirty = grad(runner.net_params, clean), grad(runner.net_params, dirty)
    for a, b in zip(jax.tree.leaves(g_clean), jax.tree.leaves(g_dirty), strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-7)


def _avals(tree):
    return [(x.shape, x.dtype, getattr(x, "weak_type", False)) for x in jax.tree.leaves(tree)]


# The critic head that each objective does not use (its gradient is exactly 0).
UNUSED_HEADS = {"individual": ("team_hidden", "team_value"), "team": ("critic_value",)}


@pytest.mark.parametrize("objective", ["individual", "team"])
def test_update_traces_once_and_keeps_its_types(runner, objective):
    traces = []
    ppo_config = dataclasses.replace(PPO_CONFIG, objective=objective)

    def counted(r, p):
        traces.append(1)
        return ppo.update(r, p, ppo_config, POLICY_CONFIG)

    step = jax.jit(counted)
    state = runner
    for _ in range(3):
        new_state, metrics = step(state, ENV_PARAMS)
        assert _avals(new_state) == _avals(state)
        assert jax.tree.structure(new_state) == jax.tree.structure(state)
        state = new_state
    assert len(traces) == 1
    assert int(state.update) == 3
    for name in ("policy_loss", "value_loss", "entropy", "approx_kl", "grad_norm",
                 "infeasible_rate", "collision_rate"):
        assert np.isfinite(float(metrics[name])), name
    before = dict(jax.tree_util.tree_leaves_with_path(runner.net_params))
    for path, after in jax.tree_util.tree_leaves_with_path(state.net_params):
        name = jax.tree_util.keystr(path)
        unused = any(f"'{head}'" in name for head in UNUSED_HEADS[objective])
        moved = not np.array_equal(before[path], after)
        assert moved != unused, f"{name}: moved={moved} for the {objective} objective"


def test_compile_update_caches_executables(runner):
    sharded = train.shard_runner(runner, train.env_mesh())
    first, _ = ppo.compile_update(sharded, ENV_PARAMS, PPO_CONFIG, POLICY_CONFIG)
    again, seconds = ppo.compile_update(sharded, ENV_PARAMS, PPO_CONFIG, POLICY_CONFIG)
    assert again is first and seconds == 0.0


def test_config_validation_names_the_field():
    with pytest.raises(ValueError, match="num_envs"):
        PPOConfig(num_envs=0)
    with pytest.raises(ValueError, match="minibatches"):
        PPOConfig(num_envs=3, num_steps=3, minibatches=2)
    with pytest.raises(ValueError, match="gamma"):
        PPOConfig(gamma=1.5)
    with pytest.raises(ValueError, match="clip_eps"):
        PPOConfig(clip_eps=float("nan"))
