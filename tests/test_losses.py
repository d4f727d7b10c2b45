"""The returns PPO learns from (jcbf.train.ppo.losses.gae_inputs + compute_gae): the team
return against a hand-written reference loop, the truncation bootstrap against hand
values, and the bootstrap values that collection stores against the critic itself."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
from conftest import make_scenario

from jcbf import policies, train
from jcbf.config import ControllerConfig, PolicyConfig, PPOConfig
from jcbf.model import env
from jcbf.train import ppo

GAMMA, LAM = 0.9, 0.95


def transitions(reward, value, team_value, end, episode_end, truncation_value,
                team_truncation_value) -> ppo.Transition:
    """A rollout buffer holding only what the returns read (the rest is None)."""
    f = lambda x: jnp.asarray(x, jnp.float32)
    return ppo.Transition(
        state=None, graph=None, z=None, log_prob=None, active=None,
        value=f(value), team_value=f(team_value), reward=f(reward),
        end=jnp.asarray(end, bool), episode_end=jnp.asarray(episode_end, bool),
        truncation_value=f(truncation_value), team_truncation_value=f(team_truncation_value))


def returns_of(tr, objective, last_values):
    rewards, values, ends = ppo.gae_inputs(tr, objective, GAMMA)
    return train.compute_gae(rewards, values, ends, jnp.asarray(last_values, jnp.float32),
                             GAMMA, LAM)


def test_truncation_bootstrap_hand_values():
    # One env, one agent. Step 0 hits the time cap before the goal: the critic valued the
    # state it reached at 2.0. Step 1 is the first of a new episode.
    tr = transitions(reward=[[[1.0]], [[1.0]]], value=[[[0.5]], [[0.4]]],
                     team_value=[[0.5], [0.4]], end=[[[True]], [[False]]],
                     episode_end=[[True], [False]], truncation_value=[[[2.0]], [[0.0]]],
                     team_truncation_value=[[2.0], [0.0]])
    for objective, last in (("individual", [[0.3]]), ("team", [0.3])):
        adv, ret = returns_of(tr, objective, last)
        adv = np.asarray(adv).reshape(-1)
        # Bootstrapped: A_0 = 1 + 0.9 * 2.0 - 0.5; the trace stops at the episode's end.
        np.testing.assert_allclose(adv, [2.3, 1 + 0.9 * 0.3 - 0.4], rtol=1e-6)
        np.testing.assert_allclose(np.asarray(ret).reshape(-1), adv + [0.5, 0.4], rtol=1e-6)
    # Cut (bootstrap off: the stored values are 0): A_0 = 1 - 0.5, as a terminal state.
    cut = tr.replace(truncation_value=jnp.zeros_like(tr.truncation_value),
                     team_truncation_value=jnp.zeros_like(tr.team_truncation_value))
    adv, _ = returns_of(cut, "individual", [[0.3]])
    np.testing.assert_allclose(np.asarray(adv).reshape(-1), [0.5, 0.87], rtol=1e-6)


def reference_team_advantages(reward, team_value, episode_end, truncated_value, last_value):
    """Textbook team GAE for ONE environment, written out step by step: the team reward is
    the sum of the agents' rewards; an episode's end stops the trace and the bootstrap,
    unless the time cap cut it, where the critic's value of the reached state stands in
    for the next value."""
    steps = len(reward)
    adv = np.zeros(steps)
    running, next_value = 0.0, last_value
    for t in reversed(range(steps)):
        team_reward = sum(reward[t])
        if episode_end[t]:
            delta = team_reward + GAMMA * truncated_value[t] - team_value[t]
            running = delta
        else:
            delta = team_reward + GAMMA * next_value - team_value[t]
            running = delta + GAMMA * LAM * running
        adv[t] = running
        next_value = team_value[t]
    return adv


def test_team_returns_match_a_reference_loop():
    rng = np.random.default_rng(4)
    steps, envs, agents = 7, 2, 3
    reward = rng.normal(size=(steps, envs, agents))
    # Env 0: agent 0 reaches after step 1, agent 2 after step 2 (rewards 0 afterwards),
    # agent 1 never: the time cap ends the episode at step 3 (truncated, bootstrap 1.7);
    # a new episode runs from step 4.
    reward[2:4, 0, 0] = 0.0
    reward[3:4, 0, 2] = 0.0
    # Env 1: the agents reach at steps 0, 2 and 4, which ends the episode (terminal).
    reward[1:5, 1, 0] = 0.0
    reward[3:5, 1, 1] = 0.0
    episode_end = np.zeros((steps, envs), bool)
    episode_end[3, 0] = episode_end[4, 1] = True
    team_trunc = np.zeros((steps, envs))
    team_trunc[3, 0] = 1.7
    team_value = rng.normal(size=(steps, envs))
    last = rng.normal(size=envs)
    tr = transitions(reward, value=np.zeros((steps, envs, agents)), team_value=team_value,
                     end=np.zeros((steps, envs, agents), bool), episode_end=episode_end,
                     truncation_value=np.zeros((steps, envs, agents)),
                     team_truncation_value=team_trunc)
    adv, ret = returns_of(tr, "team", last)
    for e in range(envs):
        want = reference_team_advantages(reward[:, e], team_value[:, e], episode_end[:, e],
                                         team_trunc[:, e], last[e])
        np.testing.assert_allclose(np.asarray(adv)[:, e], want, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(ret, np.asarray(adv) + team_value, rtol=1e-5, atol=1e-6)


# Collection: 5-step episodes in 8-step rollouts, so the time cap cuts episodes.
SCENARIO = make_scenario([[-0.7, 0.5], [0.7, -0.5]], [[0.7, 0.5], [-0.7, -0.5]],
                         [[0.0, 0.0]], max_steps=5, perturb=0.1)
PPO_CONFIG = PPOConfig(num_envs=4, num_steps=8, epochs=2, minibatches=2)
POLICY_CONFIG = PolicyConfig(hidden=16)
ENV_PARAMS = env.make_env_params(SCENARIO, ControllerConfig())


def test_collected_truncation_values_are_the_critic_of_the_reached_state():
    ppo_config = dataclasses.replace(PPO_CONFIG, bootstrap_truncation=True)
    runner = ppo.init_runner(jax.random.PRNGKey(1), ENV_PARAMS, ppo_config, POLICY_CONFIG)
    collect = jax.jit(ppo.collect, static_argnames=("ppo_config", "policy_config"))
    _, tr, episodes = collect(runner, ENV_PARAMS, ppo_config, POLICY_CONFIG)
    truncated = np.asarray(episodes["truncated"])
    assert truncated.any(), "the test needs episodes cut by the time cap"
    apply = jax.jit(lambda s: policies.apply(runner.net_params, s, ENV_PARAMS, POLICY_CONFIG))
    step = jax.jit(lambda s, z: env.step(s, policies.to_cbf_params(z), ENV_PARAMS)[0])
    for t, e in zip(*np.nonzero(np.asarray(tr.episode_end)), strict=True):
        state = jax.tree.map(lambda x, t=t, e=e: x[t, e], tr.state)
        reached_state = step(state, tr.z[t, e])  # what the reset then replaced
        out = apply(reached_state)
        cut_agents = ~np.asarray(reached_state.reached)
        want = np.where(cut_agents, np.asarray(out.value), 0.0)
        np.testing.assert_allclose(tr.truncation_value[t, e], want, rtol=1e-5, atol=1e-6)
        team_want = float(out.team_value) if truncated[t, e] else 0.0
        np.testing.assert_allclose(tr.team_truncation_value[t, e], team_want, rtol=1e-5,
                                   atol=1e-6)
    # Nothing is bootstrapped where the episode went on.
    going = ~np.asarray(tr.episode_end)
    assert not np.any(np.asarray(tr.truncation_value)[going])
    assert not np.any(np.asarray(tr.team_truncation_value)[going])


def test_team_trained_actor_is_still_exactly_decentralised():
    """With the team critic in the network (it pools over the team), agent 0's action
    distribution still depends only on what it senses: moving an agent that is outside
    its sensing range changes nothing, bit for bit. The parameters are random, not the
    initial ones, as after training: the property is the architecture's."""
    scenario = make_scenario([[0.0, 0.0], [1.0, 0.5], [5.0, 0.0]],
                             [[2.0, 0.0], [1.0, 2.5], [7.0, 0.0]], [[0.0, 1.2]], max_steps=5)
    params = env.make_env_params(scenario)
    net = policies.init(jax.random.PRNGKey(2), params, POLICY_CONFIG)
    leaves, tree = jax.tree.flatten(net)
    keys = jax.random.split(jax.random.PRNGKey(3), len(leaves))
    net = jax.tree.unflatten(tree, [x + 0.3 * jax.random.normal(k, x.shape, x.dtype)
                                    for x, k in zip(leaves, keys, strict=True)])
    state = env.reset(jax.random.PRNGKey(0), params)
    apply = jax.jit(lambda s: policies.apply(net, s, params, POLICY_CONFIG))
    moved = state.replace(positions=state.positions.at[2].set(jnp.array([9.0, -3.0])),
                          velocities=state.velocities.at[2].set(jnp.array([0.4, 0.4])))
    a, b = apply(state), apply(moved)
    for field in ("mean", "log_std", "value"):
        np.testing.assert_array_equal(getattr(a, field)[:2], getattr(b, field)[:2])
    # The team critic does see the whole team (it is allowed to: training only).
    assert float(a.team_value) != float(b.team_value)
