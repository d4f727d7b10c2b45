"""Tie-breaking priorities (issue 24): drawn at reset from their own stream, broadcast,
and seen as prio_j - prio_i on each neighbour's edge; decentralisation stays exact."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import make_scenario

from jcbf import policies
from jcbf.common.errors import InputError
from jcbf.config import ControllerConfig, PolicyConfig, TrainConfig
from jcbf.model import env
from jcbf.policies.features import local_graph
from jcbf.robot import RobotController

SCENARIO = make_scenario([[0.0, 0.0], [1.0, 0.0], [6.0, 0.0]],
                         [[3.0, 0.0], [-2.0, 0.0], [6.0, 3.0]], [[0.0, 1.2]], perturb=0.1)
PLAIN = env.make_env_params(SCENARIO)
PARAMS = env.make_env_params(SCENARIO, ControllerConfig(draw_priorities=True))
CONFIG = PolicyConfig(hidden=8, priority_input=True)
# Compiled once each: run op by op, a first reset and step cost ~10 s of per-op compiles.
_reset = jax.jit(env.reset)
_step = jax.jit(env.step)
_apply = jax.jit(policies.apply, static_argnums=3)


def test_reset_draws_priorities_without_changing_the_layout():
    key = jax.random.PRNGKey(4)
    plain, drawn = _reset(key, PLAIN), _reset(key, PARAMS)
    assert plain.priorities is None
    np.testing.assert_array_equal(plain.positions, drawn.positions)
    np.testing.assert_array_equal(plain.goals, drawn.goals)
    p = np.asarray(drawn.priorities)
    assert p.shape == (3,) and np.all((p >= 0) & (p < 1)) and len(set(p.tolist())) == 3
    again = _reset(jax.random.PRNGKey(5), PARAMS).priorities
    assert not np.array_equal(p, np.asarray(again))
    # Priorities travel with the state through a step.
    stepped, *_ = _step(drawn, jnp.ones((3, 4)), PARAMS)
    np.testing.assert_array_equal(stepped.priorities, drawn.priorities)


def test_each_agent_edge_carries_the_priority_difference():
    state = _reset(jax.random.PRNGKey(0), PARAMS)
    g = local_graph(state, PARAMS, CONFIG)
    plain = local_graph(state, PARAMS, PolicyConfig(hidden=8))
    assert g.agent_features.shape[1] == plain.agent_features.shape[1] + 1
    np.testing.assert_array_equal(g.agent_features[:, :-1], plain.agent_features)
    e = g.agent_edges
    prio = np.asarray(state.priorities)
    expected = np.where(e.mask, prio[np.asarray(e.senders)] - prio[np.asarray(e.receivers)],
                        0.0)
    np.testing.assert_allclose(g.agent_features[:, -1], expected, rtol=1e-6)


def test_a_robot_out_of_range_changes_nothing_with_priorities():
    net = policies.init(jax.random.PRNGKey(0), PARAMS, CONFIG)
    state = _reset(jax.random.PRNGKey(1), PARAMS)
    # Agent 2 is 6 m away from agents 0 and 1 (sigma = 2): its priority and its state
    # must not change what they compute; agent 1's priority must change agent 0's.
    base = _apply(net, state, PARAMS, CONFIG)
    far = state.replace(priorities=state.priorities.at[2].set(0.999),
                        positions=state.positions.at[2].add(jnp.array([0.5, 0.5])))
    moved = _apply(net, far, PARAMS, CONFIG)
    np.testing.assert_array_equal(base.mean[:2], moved.mean[:2])
    near = state.replace(priorities=state.priorities.at[1].add(0.3))
    assert not np.array_equal(np.asarray(_apply(net, near, PARAMS, CONFIG).mean[0]),
                              np.asarray(base.mean[0]))


def test_priority_policies_need_drawn_priorities():
    with pytest.raises(InputError, match="draw_priorities"):
        TrainConfig(policy=CONFIG)
    with pytest.raises(InputError, match="priorit"):
        local_graph(env.reset(jax.random.PRNGKey(0), PLAIN), PLAIN, CONFIG)
    net = policies.init(jax.random.PRNGKey(0), PARAMS, CONFIG)
    with pytest.raises(InputError, match="priority_input"):
        RobotController(net, CONFIG)
