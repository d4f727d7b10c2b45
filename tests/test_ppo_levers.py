"""The training levers of issue 24 against hand values: completion shaping, running return
statistics, explained variance, the KL guard, held noise, the learning-rate decay,
separate actor and critic clips, and a resume that carries their state."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest
from conftest import make_scenario

from jcbf import policies, train
from jcbf.config import ControllerConfig, PerceptionConfig, PolicyConfig, PPOConfig, TrainConfig
from jcbf.model import env
from jcbf.train import ppo
from jcbf.train.ppo import value_norm
from jcbf.train.ppo.losses import explained_variance
from jcbf.train.state import ACTOR_KEYS, actor_critic_labels

# The tiny problem of tests/test_ppo.py (a two-agent swap, 5-step episodes).
SCENARIO = make_scenario([[-0.7, 0.5], [0.7, -0.5]], [[0.7, 0.5], [-0.7, -0.5]],
                         [[0.0, 0.0]], max_steps=5, perturb=0.1)
BASE = PPOConfig(num_envs=4, num_steps=8, epochs=2, minibatches=2)
POLICY_CONFIG = PolicyConfig(hidden=16)
ENV_PARAMS = env.make_env_params(SCENARIO, ControllerConfig(collision_penalty=5.0))


def _shaping_params(bonus, cost, num_agents=3, real=3):
    scenario = make_scenario([[2.0 * i, 0.0] for i in range(real)],
                             [[2.0 * i, 1.0] for i in range(real)], [[0.0, 5.0]])
    return env.make_env_params(scenario, ControllerConfig(completion_bonus=bonus,
                                                          unfinished_cost=cost),
                               num_agents=num_agents)


def test_completion_shaping_hand_values():
    params = _shaping_params(bonus=6.0, cost=0.5, num_agents=4, real=3)  # agent 3: padding
    before = jnp.array([True, False, False, True])
    # The last two agents arrive together: they split the bonus; both paid the cost.
    after = jnp.array([True, True, True, True])
    np.testing.assert_allclose(env.completion_shaping(before, after, params),
                               [0.0, 3.0 - 0.5, 3.0 - 0.5, 0.0])
    # One still away: no bonus, the cost for the two that started the step away.
    after = jnp.array([True, True, False, True])
    np.testing.assert_allclose(env.completion_shaping(before, after, params),
                               [0.0, -0.5, -0.5, 0.0])
    # Already finished: nothing.
    np.testing.assert_allclose(env.completion_shaping(after | True, after | True, params), 0.0)


def test_completion_shaping_is_off_by_default_and_in_the_team_return():
    scenario = SCENARIO
    plain = env.make_env_params(scenario)
    shaped = env.make_env_params(scenario, ControllerConfig(completion_bonus=10.0,
                                                            unfinished_cost=0.25))
    state = jax.jit(env.reset)(jax.random.PRNGKey(0), plain)
    theta = jnp.ones((2, 4))
    step = jax.jit(env.step)  # one program for both: the shaping weights are arrays
    _, r_plain, _, _ = step(state, theta, plain)
    _, r_shaped, _, _ = step(state, theta, shaped)
    # First step: both agents away and neither arrives: only the cost.
    np.testing.assert_allclose(r_shaped, r_plain - 0.25, rtol=1e-6)
    before = jnp.zeros(2, bool)
    assert float(jnp.sum(env.completion_shaping(before, ~before, plain))) == 0.0


def test_value_norm_statistics_hand_values():
    stats = value_norm.init()
    assert [float(x) for x in value_norm.moments(stats)] == [0.0, 1.0]
    stats = value_norm.update(stats, jnp.array([1.0, 3.0, 100.0]),
                              jnp.array([True, True, False]))
    mean, std = value_norm.moments(stats)  # the first batch's own moments (debiased)
    np.testing.assert_allclose([mean, std], [2.0, 1.0], rtol=1e-5)
    stats = value_norm.update(stats, jnp.array([5.0, 5.0]), jnp.array([True, True]))
    d = value_norm.DECAY
    w = d * (1 - d) + (1 - d)
    m = (d * (1 - d) * 2.0 + (1 - d) * 5.0) / w
    s = (d * (1 - d) * 5.0 + (1 - d) * 25.0) / w
    mean, std = value_norm.moments(stats)
    np.testing.assert_allclose([mean, std], [m, np.sqrt(s - m * m)], rtol=1e-5)
    x = jnp.array([-1.0, 0.5, 7.0])
    np.testing.assert_allclose(value_norm.denormalize(stats, value_norm.normalize(stats, x)),
                               x, rtol=1e-5)


def test_explained_variance_hand_values():
    returns = jnp.array([1.0, 2.0, 3.0, 4.0, 99.0])
    mask = jnp.array([True, True, True, True, False])
    assert float(explained_variance(returns, returns, mask)) == 1.0
    assert float(explained_variance(jnp.full(5, 2.5), returns, mask)) == 0.0
    # Residuals (0.5, -0.5, 0.5, -0.5): variance 0.25 against 1.25.
    values = returns + jnp.array([-0.5, 0.5, -0.5, 0.5, 0.0])
    np.testing.assert_allclose(explained_variance(values, returns, mask), 1 - 0.25 / 1.25,
                               rtol=1e-6)


def _runner(config: PPOConfig, seed: int = 0):
    return ppo.init_runner(jax.random.PRNGKey(seed), ENV_PARAMS, config, POLICY_CONFIG)


def _adam_count(opt_state) -> int:
    counts = [s.count for s in jax.tree.leaves(
        opt_state, is_leaf=lambda x: isinstance(x, optax.ScaleByAdamState))
        if isinstance(s, optax.ScaleByAdamState)]
    return int(counts[0])


def test_kl_guard_stops_the_epochs_in_a_hand_case():
    # The first minibatch starts at the rollout's policy (KL exactly 0) and is taken; the
    # second has moved past any positive limit, so it and every later one are skipped.
    guarded = dataclasses.replace(BASE, target_kl=1e-12)
    runner, metrics = ppo.compiled_update(_runner(guarded), ENV_PARAMS, guarded,
                                          POLICY_CONFIG)
    assert _adam_count(runner.opt_state) == 1
    np.testing.assert_allclose(metrics["steps_taken"], 1 / (BASE.epochs * BASE.minibatches))
    # A limit nothing reaches takes every step, as without the guard, bit for bit.
    loose = dataclasses.replace(BASE, target_kl=1e9)
    runner_loose, _ = ppo.compiled_update(_runner(loose), ENV_PARAMS, loose, POLICY_CONFIG)
    runner_plain, _ = ppo.compiled_update(_runner(BASE), ENV_PARAMS, BASE, POLICY_CONFIG)
    assert _adam_count(runner_loose.opt_state) == BASE.epochs * BASE.minibatches
    for a, b in zip(jax.tree.leaves(runner_loose.net_params),
                    jax.tree.leaves(runner_plain.net_params), strict=True):
        np.testing.assert_array_equal(a, b)


def test_held_noise_persists_and_the_ratio_uses_the_applied_action():
    hold = 3
    config = dataclasses.replace(BASE, noise_hold=hold, num_steps=7)
    runner = _runner(config)
    collect = jax.jit(ppo.collect, static_argnums=(2, 3))
    runner2, transitions, _ = collect(runner, ENV_PARAMS, config, POLICY_CONFIG)
    out = jax.vmap(jax.vmap(policies.apply_graph, in_axes=(None, 0, None)),
                   in_axes=(None, 0, None))(runner.net_params, transitions.graph,
                                            POLICY_CONFIG)
    std = jnp.exp(out.log_std)
    noise = np.asarray((transitions.z - out.mean) / std)  # [T, E, N, 4]
    t = np.asarray(transitions.state.t)  # [T, E] the clock at each step
    held_steps = redrawn = 0
    for k in range(1, t.shape[0]):
        for e in range(t.shape[1]):
            if t[k, e] % hold:  # not a redraw step: the previous step's draw
                np.testing.assert_allclose(noise[k, e], noise[k - 1, e], atol=1e-4)
                held_steps += 1
            else:
                redrawn += 1
                assert np.max(np.abs(noise[k, e] - noise[k - 1, e])) > 1e-3
    assert held_steps > 0 and redrawn > 0
    # The stored log-probability is the density of the applied (held-noise) action.
    np.testing.assert_allclose(transitions.log_prob,
                               policies.log_prob_raw(transitions.z, out.mean, out.log_std),
                               rtol=1e-5, atol=1e-5)
    # The last draws travel to the next update.
    np.testing.assert_allclose(runner2.algo_state["noise"], noise[-1], atol=1e-4)


def test_linear_learning_rate_decay_reaches_zero():
    config = dataclasses.replace(BASE, lr_decay_updates=1, epochs=1, minibatches=2)
    opt = ppo.make_optimizer(config)
    params = {"params": {"actor": {"w": jnp.ones(3)}, "critic": {"w": jnp.ones(2)}}}
    grads = jax.tree.map(lambda x: 0.1 * jnp.ones_like(x), params)
    state = opt.init(params)
    first, state = opt.update(grads, state, params)
    second, state = opt.update(grads, state, params)
    third, _ = opt.update(grads, state, params)
    # A constant gradient g makes every bias-corrected Adam step -lr_k g / (|g| + eps);
    # lr_k = lr (1 - k / 2) over the 2 steps of the one decay update, then 0.
    step = 0.1 / (0.1 + 1e-5)
    for k, update in enumerate((first, second, third)):
        np.testing.assert_allclose(update["params"]["actor"]["w"],
                                   -config.learning_rate * max(1 - k / 2, 0.0) * step,
                                   rtol=1e-5, atol=1e-12)


def test_separate_clips_keep_the_actor_update_independent_of_the_critic():
    params = policies.init(jax.random.PRNGKey(0), ENV_PARAMS, POLICY_CONFIG)
    labels = actor_critic_labels(params)
    assert {k for k, v in labels["params"].items()
            if set(jax.tree.leaves(v)) == {"actor"}} == set(ACTOR_KEYS) & set(params["params"])
    separate = dataclasses.replace(BASE, critic_max_grad_norm=0.5)

    def grads_with(critic_scale):
        return {"params": {k: jax.tree.map(
            lambda x, k=k: jnp.full_like(x, 1e-7 if k in ACTOR_KEYS else critic_scale), v)
            for k, v in params["params"].items()}}

    def actor_update(config, critic_scale):
        opt = ppo.make_optimizer(config)
        updates, _ = opt.update(grads_with(critic_scale), opt.init(params), params)
        return np.concatenate([np.ravel(x) for k in ACTOR_KEYS if k in updates["params"]
                               for x in jax.tree.leaves(updates["params"][k])])

    # Separate clips: a huge critic gradient leaves the actor's step as it is.
    np.testing.assert_array_equal(actor_update(separate, 1e3), actor_update(separate, 0.0))
    # One global clip: the critic's gradient scales the actor's down.
    joint = actor_update(BASE, 1e3)
    assert np.max(np.abs(joint)) < 0.5 * np.max(np.abs(actor_update(BASE, 0.0)))


def test_resume_with_lever_state_is_bit_identical(tmp_path):
    config = dataclasses.replace(
        TrainConfig(), scenario=None, scenario_file="tiny.json", updates=4,
        checkpoint_every=2, eval_episodes=0, policy=POLICY_CONFIG,
        ppo=dataclasses.replace(BASE, value_norm=True, noise_hold=3, target_kl=0.05,
                                lr_decay_updates=8, critic_max_grad_norm=1.0,
                                warmup=True))
    straight, rows = train.train(config, SCENARIO, tmp_path / "straight", progress=False)
    # Four updates of running statistics: the debiasing weight is 1 - DECAY^4.
    assert float(straight.algo_state["return_weight"]) == pytest.approx(
        1 - value_norm.DECAY ** 4, rel=1e-5)
    assert all(np.isfinite(r["explained_variance"]) and r["return_std"] > 0 for r in rows)
    train.train(dataclasses.replace(config, updates=2), SCENARIO, tmp_path / "half",
                progress=False)
    resumed, _ = train.train(config, SCENARIO, tmp_path / "half", resume=True,
                             progress=False)
    assert set(resumed.algo_state) == {"noise", *value_norm.KEYS}
    for a, b in zip(jax.tree.leaves(straight), jax.tree.leaves(resumed), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_state_dependent_std_starts_at_the_base_and_stays_bounded():
    from jcbf.policies.gnn import STD_OFFSET_BOUND

    config = dataclasses.replace(POLICY_CONFIG, state_dependent_std=True)
    params = policies.init(jax.random.PRNGKey(0), ENV_PARAMS, config)
    assert "actor_log_std" in params["params"]
    state = jax.jit(env.reset)(jax.random.PRNGKey(1), ENV_PARAMS)
    apply = jax.jit(policies.apply, static_argnums=3)
    out = apply(params, state, ENV_PARAMS, config)
    np.testing.assert_allclose(out.log_std, config.init_log_std)
    # A random offset layer: per-agent stds that differ, within the bound of the base.
    leaves, tree = jax.tree.flatten(params["params"]["actor_log_std"])
    keys = jax.random.split(jax.random.PRNGKey(2), len(leaves))
    big = jax.tree.unflatten(tree, [3.0 * jax.random.normal(k, x.shape)
                                    for k, x in zip(keys, leaves, strict=True)])
    moved = {"params": {**params["params"], "actor_log_std": big}}
    out = apply(moved, state, ENV_PARAMS, config)
    offset = np.asarray(out.log_std) - config.init_log_std
    assert np.all(np.abs(offset) < STD_OFFSET_BOUND + 1e-6)
    assert np.ptp(offset) > 1e-3
    # The default network has no such parameters: its runs and checkpoints are unchanged.
    assert "actor_log_std" not in policies.init(jax.random.PRNGKey(0), ENV_PARAMS,
                                                POLICY_CONFIG)["params"]


# -- training under perception (issue 27) --------------------------------------------------




def test_training_under_perception_stores_the_sensed_graphs():
    """Environment e senses at level e % L: under the perfect level the stored graph is
    the true state's, bit for bit; under 0.3 m of position noise it is not; the history
    of true states travels to the next update and is restarted with the episode."""
    levels = (PerceptionConfig(), PerceptionConfig(position_noise=0.3, delay=2))
    config = dataclasses.replace(BASE, perception=levels, num_steps=6)
    runner = _runner(config)
    assert runner.algo_state["history"].positions.shape == (4, 3, 2, 2)  # [E, D+1, N, 2]
    collect = jax.jit(ppo.collect, static_argnums=(2, 3))
    runner2, transitions, _ = collect(runner, ENV_PARAMS, config, POLICY_CONFIG)
    true_graphs = jax.vmap(jax.vmap(lambda s: policies.local_graph(s, ENV_PARAMS,
                                                                   POLICY_CONFIG)))(
        transitions.state)
    stored, truth = (np.asarray(g.agent_features) for g in (transitions.graph, true_graphs))
    for e in (0, 2):  # perfect sensing
        np.testing.assert_array_equal(stored[:, e], truth[:, e])
    for e in (1, 3):  # noisy, late sensing
        assert np.max(np.abs(stored[:, e] - truth[:, e])) > 1e-2
    history = runner2.algo_state["history"]
    # Newest first: the state the rollout ended in.
    np.testing.assert_array_equal(history.positions[:, 0], runner2.env_state.positions)
    for e in range(4):
        if np.asarray(runner2.env_state.t)[e] == 0:  # just restarted: a fresh history
            np.testing.assert_array_equal(history.positions[e, 1],
                                          history.positions[e, 0])


def test_perception_is_refused_with_capped_rows():
    from jcbf.common.errors import InputError

    with pytest.raises(InputError) as err:
        TrainConfig(ppo=dataclasses.replace(BASE, perception=(PerceptionConfig(),)),
                    controller=ControllerConfig(qp_agent_rows=2, qp_obstacle_rows=2))
    assert err.value.field == "ppo.perception"
    with pytest.raises(InputError):
        PPOConfig(perception=("noise",))
    assert PPOConfig(perception=[{"position_noise": 0.01}]).perception == (
        PerceptionConfig(position_noise=0.01),)


def test_annealed_std_cap_hand_values_and_projection():
    config = dataclasses.replace(BASE, std_decay_updates=4, final_log_std=-2.5)
    policy_config = dataclasses.replace(POLICY_CONFIG, init_log_std=-0.5)
    caps = [float(ppo.log_std_cap(u, config, policy_config)) for u in (0, 1, 4, 9)]
    np.testing.assert_allclose(caps, [-0.5, -1.0, -2.5, -2.5], rtol=1e-6)
    params = policies.init(jax.random.PRNGKey(0), ENV_PARAMS, policy_config)
    raised = {"params": {**params["params"], "log_std": jnp.array([-3.0, -1.0, 0.0, 0.5])}}
    capped = ppo.cap_log_std(raised, -1.2)
    np.testing.assert_array_equal(capped["params"]["log_std"],
                                  np.float32([-3.0, -1.2, -1.2, -1.2]))
    # Everything else is the same arrays.
    for k in params["params"]:
        if k != "log_std":
            assert capped["params"][k] is raised["params"][k]


def test_annealed_std_after_updates_is_at_most_the_cap(tmp_path):
    config = dataclasses.replace(
        TrainConfig(), scenario=None, scenario_file="tiny.json", updates=2,
        checkpoint_every=2, eval_episodes=0, policy=POLICY_CONFIG,
        ppo=dataclasses.replace(BASE, std_decay_updates=2, final_log_std=-2.0))
    runner, rows = train.train(config, SCENARIO, tmp_path / "anneal", progress=False)
    log_std = np.asarray(runner.net_params["params"]["log_std"])
    # A few Adam steps move the log-std by ~1e-3; the cap moves it by 0.75 per update.
    np.testing.assert_allclose(log_std, -2.0, atol=1e-6)
    # The logged mean follows the schedule: after update 1 the cap is -1.25.
    assert rows[0]["log_std_mean"] == pytest.approx(-1.25, abs=1e-5)
    assert rows[-1]["log_std_mean"] == pytest.approx(float(np.mean(log_std)))


def test_annealed_std_config_errors_name_the_field():
    from jcbf.common.errors import InputError

    with pytest.raises(InputError, match="std_decay_updates"):
        dataclasses.replace(BASE, std_decay_updates=0)
    with pytest.raises(InputError, match="final_log_std"):
        dataclasses.replace(BASE, final_log_std=float("nan"))


def test_warm_up_spreads_the_phases_and_learns_nothing():
    """With the staggered clocks c in [0, 5) of 5-step episodes (too short for either
    agent to arrive), one 8-step warm-up rollout cuts every environment at 5 - c and
    restarts it: by hand its clock is then (c + 8) mod 5, and the policy, the optimiser
    and the update count are untouched."""
    config = dataclasses.replace(BASE, warmup=True)
    runner = ppo.init_runner(jax.random.PRNGKey(4), ENV_PARAMS, config, POLICY_CONFIG)
    clocks = np.asarray(runner.env_state.t)
    warmed = ppo.warm_up(runner, ENV_PARAMS, config, POLICY_CONFIG)
    assert not np.asarray(warmed.env_state.reached).any()
    np.testing.assert_array_equal(np.asarray(warmed.env_state.t), (clocks + 8) % 5)
    assert int(warmed.update) == 0
    for a, b in zip(jax.tree.leaves((runner.net_params, runner.opt_state)),
                    jax.tree.leaves((warmed.net_params, warmed.opt_state)), strict=True):
        np.testing.assert_array_equal(a, b)
    assert not np.array_equal(np.asarray(runner.key), np.asarray(warmed.key))


def test_sync_clocks_start_every_episode_together():
    """Lock-step clocks: every environment starts at 0 with the same layouts and policy as
    the staggered runner (the same key stream), and 8 steps of 5-step episodes leave every
    clock at 8 mod 5 = 3 by hand."""
    synced = dataclasses.replace(BASE, sync_clocks=True, warmup=True)
    runner = ppo.init_runner(jax.random.PRNGKey(4), ENV_PARAMS, synced, POLICY_CONFIG)
    staggered = ppo.init_runner(jax.random.PRNGKey(4), ENV_PARAMS, BASE, POLICY_CONFIG)
    assert not np.asarray(runner.env_state.t).any()
    assert np.asarray(staggered.env_state.t).any()
    # Their first episodes start at step 0, so the logs count them (staggered ones not).
    assert np.asarray(runner.stats.whole).all() and not np.asarray(staggered.stats.whole).any()
    for a, b in zip(jax.tree.leaves((runner.net_params, runner.env_state.positions)),
                    jax.tree.leaves((staggered.net_params, staggered.env_state.positions)),
                    strict=True):
        np.testing.assert_array_equal(a, b)
    warmed = ppo.warm_up(runner, ENV_PARAMS, synced, POLICY_CONFIG)
    np.testing.assert_array_equal(np.asarray(warmed.env_state.t), 3)
    from jcbf.common.errors import InputError
    with pytest.raises(InputError, match="sync_clocks"):
        dataclasses.replace(BASE, sync_clocks=1)


def test_train_max_steps_cuts_training_episodes_only(tmp_path):
    """The curriculum: the updates play 3-step episodes of the 5-step scenario (clocks
    start in [0, 3) and never reach 3), and the run's final evaluation still plays the
    scenario's full 5 steps."""
    config = dataclasses.replace(
        TrainConfig(), scenario=None, scenario_file="tiny.json", updates=2,
        checkpoint_every=2, eval_episodes=1, policy=POLICY_CONFIG, ppo=BASE,
        train_max_steps=3)
    runner, _ = train.train(config, SCENARIO, tmp_path / "cut", progress=False)
    assert np.all(np.asarray(runner.env_state.t) < 3)
    # The evaluation's episode (no agent arrives in 5 steps) ran the full 5 steps.
    with np.load(tmp_path / "cut" / "eval" / "episode_000.npz") as played:
        assert played["controls"].shape[0] == SCENARIO.max_steps
        assert not played["reached"].any()
    from jcbf.common.errors import InputError
    with pytest.raises(InputError, match="train_max_steps"):
        dataclasses.replace(config, train_max_steps=0)
