"""The per-step contract (jcbf.rollout.step): one function for every loop.

* Under a cap, every policy call of PPO (its actions *and* the bootstrap value of the
  state a rollout reached) and of APG (actor, tail and last values) sees exactly the
  tables' edges, N K_a of them, never the N^2 all-pairs ones (a latent bug of the loops
  that built their graphs by hand).
* Where the cap covers everyone, the loops built on the step function give the
  trajectories of the hand-written composition they replaced (local graph -> GNN ->
  env.step), bit for bit, on poc, narrow_passage and generalization, and PPO's
  collection likewise.
* A config that caps twice (the tables and the policy's neighbour limit) is refused.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import USER_CODEGEN

from jcbf import policies
from jcbf.common.errors import InputError
from jcbf.config import APGConfig, ControllerConfig, PolicyConfig, PPOConfig
from jcbf.model import env
from jcbf.policies import gnn
from jcbf.rollout.scan import rollout
from jcbf.rollout.step import policy_step
from jcbf.scenarios import get_scenario, random_scenario
from jcbf.train.apg import update as apg
from jcbf.train.ppo.collect import collect
from jcbf.train.ppo.state import init_runner
from jcbf.train.ppo.update import update as ppo_update

POLICY = PolicyConfig(hidden=8)
ROWS = (2, 1)  # K_a, K_o: far fewer than the 11 others and 2 obstacles


def _capped_params():
    scenario = random_scenario(12, 2, 0, goal_distance=2.0)
    params = env.make_env_params(scenario, ControllerConfig(qp_agent_rows=ROWS[0],
                                                            qp_obstacle_rows=ROWS[1]))
    assert params.tables is not None
    return params


@pytest.fixture
def edge_counts(monkeypatch):
    """The number of agent and obstacle edges of every graph the network is applied to,
    recorded while a function is traced."""
    seen = []
    original = gnn.ActorCritic.apply

    def spy(self, variables, graph, *args, **kwargs):
        seen.append((graph.agent_edges.mask.shape[-1], graph.obstacle_edges.mask.shape[-1]))
        return original(self, variables, graph, *args, **kwargs)

    monkeypatch.setattr(gnn.ActorCritic, "apply", spy)
    return seen


def test_ppo_update_sees_only_the_tables_edges(edge_counts):
    params = _capped_params()
    ppo = PPOConfig(num_envs=2, num_steps=2, epochs=1, minibatches=1)
    runner = init_runner(jax.random.PRNGKey(0), params, ppo, POLICY)
    edge_counts.clear()
    jax.eval_shape(lambda r: ppo_update(r, params, ppo, POLICY), runner)
    n = params.num_agents
    # actions, bootstrap of the truncated steps, the last state's value, the loss
    assert len(edge_counts) >= 3
    assert set(edge_counts) == {(n * ROWS[0], n * ROWS[1])}


def test_apg_update_sees_only_the_tables_edges(edge_counts):
    params = _capped_params()
    config = APGConfig(num_envs=2, horizon=2, critic_epochs=1, critic_minibatches=1)
    runner = apg.init_apg_runner(jax.random.PRNGKey(0), params, config, POLICY)
    edge_counts.clear()
    jax.eval_shape(lambda r: apg.apg_update(r, params, config, POLICY), runner)
    n = params.num_agents
    assert len(edge_counts) >= 3  # actor, tail values, last value, critic loss
    assert set(edge_counts) == {(n * ROWS[0], n * ROWS[1])}


def test_two_caps_are_refused():
    params = _capped_params()
    twice = PolicyConfig(hidden=8, max_agent_neighbours=3)
    net = policies.init(jax.random.PRNGKey(0), env.make_env_params(
        random_scenario(12, 2, 0, goal_distance=2.0)), twice)
    online = policies.OnlineCBF(net, params, twice)
    s = env.reset(jax.random.PRNGKey(0), params)
    with pytest.raises(InputError, match="max_agent_neighbours"):
        policy_step(jax.random.PRNGKey(1), s, params, online)


def _reference_rollout(key, params, net, config, num_steps):
    """Today's episode written out by hand: reset, then local graph -> GNN sample ->
    env.step, frozen once done (what jcbf.rollout.scan did before the step function)."""
    key_reset, key_policy = jax.random.split(key)
    s0 = env.reset(key_reset, params)

    def body(s, k):
        out = policies.apply_graph(net, policies.local_graph(s, params, config), config)
        theta = policies.to_cbf_params(policies.sample(k, out.mean, out.log_std))
        nxt, reward, _, info = env.step(s, theta, params)
        nxt = jax.tree.map(lambda a, b: jnp.where(s.done, a, b), s, nxt)
        return nxt, (nxt.positions, jnp.where(s.done, 0.0, info["controls"]), theta,
                     jnp.where(s.done, 0.0, reward))

    _, outs = jax.lax.scan(body, s0, jax.random.split(key_policy, num_steps))
    return outs


# The three layouts padded to one shape, so that each program compiles once for all.
LAYOUTS = ("poc", "narrow_passage", "generalization")


def _padded_params():
    scenarios = [get_scenario(name) for name in LAYOUTS]
    n = max(s.num_agents for s in scenarios)
    m = max(s.num_obstacles for s in scenarios)
    return [env.make_env_params(s, num_agents=n, num_obstacles=m) for s in scenarios]


def test_rollouts_are_the_hand_written_loop_bit_for_bit():
    """poc, narrow_passage and generalization: the scan built on the step function and
    the hand-written loop, same trajectories, bit for bit."""
    all_params = _padded_params()
    net = policies.init(jax.random.PRNGKey(1), all_params[0], POLICY)
    steps = 24
    # Both compiled with the users' CPU emitters: under the suite's legacy ones the two
    # programs round a few last bits apart (tests/conftest.py).
    ours = jax.jit(lambda k, p: rollout(
        k, p, policies.OnlineCBF(net, p, POLICY, deterministic=False), steps),
        compiler_options=USER_CODEGEN)
    theirs = jax.jit(lambda k, p: _reference_rollout(k, p, net, POLICY, steps),
                     compiler_options=USER_CODEGEN)
    for name, params in zip(LAYOUTS, all_params, strict=True):
        key = jax.random.PRNGKey(7)
        traj = ours(key, params)
        positions, controls, theta, rewards = theirs(key, params)
        assert np.any(np.asarray(controls) != 0.0), name
        for got, want in ((traj.positions[1:], positions), (traj.controls, controls),
                          (traj.cbf_params, theta), (traj.rewards, rewards)):
            np.testing.assert_array_equal(np.asarray(got), np.asarray(want), err_msg=name)


def test_ppo_collect_is_the_hand_written_loop_bit_for_bit():
    """One collection of 3 environments x 4 steps on poc against the hand-written
    batched step it replaced: vmapped graphs, one key's [E, N, 4] sample, vmapped
    env.step."""
    params = env.make_env_params(get_scenario("poc"))
    ppo = PPOConfig(num_envs=3, num_steps=4, epochs=1, minibatches=1)
    runner = init_runner(jax.random.PRNGKey(0), params, ppo, POLICY)
    _, transitions, _ = jax.jit(lambda r: collect(r, params, ppo, POLICY),
                                compiler_options=USER_CODEGEN)(runner)

    def reference(r):
        graphs = jax.vmap(policies.local_graph, in_axes=(0, None, None))
        apply = jax.vmap(policies.apply_graph, in_axes=(None, 0, None))

        def one(carry, _):
            s, key = carry
            key, key_action, key_reset = jax.random.split(key, 3)
            out = apply(r.net_params, graphs(s, params, POLICY), POLICY)
            z = policies.sample(key_action, out.mean, out.log_std)
            s, reward, done, _ = jax.vmap(env.step, in_axes=(0, 0, None))(
                s, policies.to_cbf_params(z), params)
            fresh = jax.vmap(env.reset, in_axes=(0, None))(
                jax.random.split(key_reset, ppo.num_envs), params)
            s = jax.tree.map(lambda a, b: jnp.where(
                done.reshape(done.shape + (1,) * (b.ndim - 1)), a, b), fresh, s)
            return (s, key), (z, reward * ppo.reward_scale)

        return jax.lax.scan(one, (r.env_state, r.key), None, length=ppo.num_steps)[1]

    z, rewards = jax.jit(reference, compiler_options=USER_CODEGEN)(runner)
    np.testing.assert_array_equal(np.asarray(transitions.z), np.asarray(z))
    np.testing.assert_array_equal(np.asarray(transitions.reward), np.asarray(rewards))
