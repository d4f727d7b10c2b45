"""Degenerate geometry never produces NaN or inf, run under jax_debug_nans/jax_debug_infs.

Each case is a hand-placed state (3 agents, 2 obstacles, the canonical test shape) at
an edge of the model: an agent exactly at its goal, touching an obstacle (h = 0) or
another agent, overlapping or coincident obstacles, an agent inside an obstacle, two
agents at one point, no neighbours at all and every neighbour at once. Each is run with
extreme CBF parameters (zeta in {0.1, 10}, eta in {1, 2}). For every case we check the
controls and rewards of one step, the metrics of a 12-step closed loop, the gradients of
the controls and rewards with respect to the CBF parameters, positions and velocities
(through the QP's KKT gradient), and the policy's outputs and parameter gradients.
"""

from __future__ import annotations

import itertools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import make_params, make_scenario, make_state

from jcbf import policies as policy
from jcbf.config import PolicyConfig
from jcbf.model import env
from jcbf.rollout import metrics

BASE = make_scenario(starts=[[-3.0, 0.0], [0.0, 3.0], [3.0, 0.0]],
                     goals=[[3.0, 0.0], [0.0, -3.0], [-3.0, 0.0]],
                     obstacles=[[0.0, 0.0], [5.0, 5.0]])
PARAMS = make_params(BASE)
POLICY_CONFIG = PolicyConfig(hidden=16)
NET_PARAMS = policy.init(jax.random.PRNGKey(0), PARAMS, POLICY_CONFIG)
CLOSED_LOOP_STEPS = 12

GOALS = [[2.0, 0.0], [0.0, -2.0], [-2.0, 0.0]]
CASES = {
    # positions [3, 2], obstacles [2, 2], optional velocities / goals
    "at_goal": dict(positions=[[2.0, 0.0], [0.0, 1.0], [-1.5, 1.5]],
                    obstacles=[[0.5, 0.5], [5.0, 5.0]]),
    "touching_obstacle": dict(positions=[[-0.65, 0.0], [0.0, 1.2], [1.0, -1.0]],
                              obstacles=[[0.0, 0.0], [5.0, 5.0]]),
    "touching_agent": dict(positions=[[0.0, 0.0], [0.3, 0.0], [2.0, 2.0]],
                           obstacles=[[-1.0, 1.0], [5.0, 5.0]],
                           velocities=[[0.5, 0.0], [-0.5, 0.0], [0.0, 0.0]]),
    "overlapping_obstacles": dict(positions=[[0.0, 0.0], [1.0, 1.5], [-1.0, -1.0]],
                                  obstacles=[[0.9, 0.0], [1.3, 0.2]]),
    "coincident_obstacles": dict(positions=[[0.0, 0.0], [1.0, 1.5], [-1.0, -1.0]],
                                 obstacles=[[1.0, 0.0], [1.0, 0.0]]),
    "inside_obstacle": dict(positions=[[0.1, 0.0], [1.0, 1.5], [-1.5, -1.0]],
                            obstacles=[[0.0, 0.0], [5.0, 5.0]]),
    "coincident_agents": dict(positions=[[0.5, 0.5], [0.5, 0.5], [-1.0, -1.0]],
                              obstacles=[[2.0, -2.0], [5.0, 5.0]]),
    "no_neighbours": dict(positions=[[-6.0, 0.0], [0.0, 6.0], [6.0, 0.0]],
                          obstacles=[[0.0, -6.0], [12.0, 12.0]],
                          goals=[[-7.0, 0.0], [0.0, 7.0], [7.0, 0.0]]),
    "every_neighbour": dict(positions=[[0.0, 0.0], [0.31, 0.0], [0.0, 0.31]],
                            obstacles=[[-0.7, 0.0], [0.0, -0.7]],
                            velocities=[[0.5, 0.5], [-0.5, 0.5], [0.5, -0.5]]),
}
EXTREMES = [jnp.array(v, jnp.float32) for v in itertools.product((0.1, 10.0), (0.1, 10.0),
                                                                  (1.0, 2.0), (1.0, 2.0))]


@pytest.fixture(autouse=True, scope="module")
def debug_nans():
    with jax.debug_nans(True), jax.debug_infs(True):
        yield


def _state(case):
    state = make_state(PARAMS, case["positions"], case.get("goals", GOALS), case["obstacles"],
                       velocities=case.get("velocities"))
    return state.replace(reached=jnp.asarray(case.get("reached", [False] * 3)))


def _closed_loop(state, theta, params):
    def body(s, _):
        s2, reward, _, info = env.step(s, theta, params)
        return s2, (s2.positions, s2.reached, info["controls"], info["feasible"], reward)

    _, (pos, reached, u, feasible, rewards) = jax.lax.scan(body, state, None,
                                                           length=CLOSED_LOOP_STEPS)
    m = metrics.episode_metrics(
        jnp.concatenate([state.positions[None], pos]), u, feasible,
        jnp.concatenate([state.reached[None], reached]), state.goals, state.obstacles,
        params.agent_radii, params.obstacle_radii, params.u_max,
        agent_mask=params.agent_mask, obstacle_mask=params.obstacle_mask)
    return m, rewards


@jax.jit
def pipeline(state, theta_one, params, net_params):
    theta = jnp.broadcast_to(theta_one, (3, 4))
    _, reward, _, info = env.step(state, theta, params)

    def scalar(theta, positions, velocities):
        s = state.replace(positions=positions, velocities=velocities)
        _, r, _, inf = env.step(s, theta, params)
        return jnp.sum(inf["controls"] ** 2) + jnp.sum(r) + jnp.sum(inf["delta"])

    grads = jax.grad(scalar, argnums=(0, 1, 2))(theta, state.positions, state.velocities)
    m, rewards = _closed_loop(state, theta, params)

    def policy_scalar(p):
        out = policy.apply(p, state, params, POLICY_CONFIG)
        z = out.mean + 0.3
        return (jnp.sum(policy.log_prob_raw(z, out.mean, out.log_std)) + jnp.sum(out.value)
                + jnp.sum(policy.to_cbf_params(out.mean)))

    policy_value, policy_grads = jax.value_and_grad(policy_scalar)(net_params)
    return {"controls": info["controls"], "reward": reward, "delta": info["delta"],
            "grads": grads, "metrics": m, "closed_loop_rewards": rewards,
            "policy_value": policy_value, "policy_grads": policy_grads}


def _assert_finite(tree, where):
    for path, leaf in jax.tree_util.tree_leaves_with_path(tree):
        arr = np.asarray(leaf, np.float64)
        assert np.all(np.isfinite(arr)), f"{where}: {jax.tree_util.keystr(path)} = {arr}"


@pytest.mark.parametrize("name", list(CASES))
def test_degenerate_case_is_finite_for_extreme_parameters(name):
    state = _state(CASES[name])
    for theta in EXTREMES:
        out = pipeline(state, theta, PARAMS, NET_PARAMS)
        _assert_finite(out, f"{name}, theta={np.asarray(theta)}")


def test_agent_at_goal_gets_zero_control_and_reward_once_reached():
    case = dict(CASES["at_goal"], reached=[True, False, False])
    out = pipeline(_state(case), EXTREMES[0], PARAMS, NET_PARAMS)
    np.testing.assert_array_equal(np.asarray(out["controls"])[0], 0.0)
    assert float(out["reward"][0]) == 0.0


def test_no_neighbours_case_really_has_none_and_crowded_has_all():
    from jcbf.model import graph
    lonely, crowd = _state(CASES["no_neighbours"]), _state(CASES["every_neighbour"])
    for state, expected in ((lonely, False), (crowd, True)):
        a = graph.agent_neighbours(state.positions, PARAMS.agent_mask, PARAMS.sigma)
        o = graph.obstacle_neighbours(state.positions, PARAMS.agent_mask, state.obstacles,
                                      PARAMS.obstacle_radii, PARAMS.obstacle_mask,
                                      PARAMS.sigma)
        off_diagonal = np.asarray(a)[~np.eye(3, dtype=bool)]
        assert np.all(off_diagonal == expected) and np.all(np.asarray(o) == expected)


def test_the_nan_guard_is_armed():
    # The checks above would be vacuous if debug_nans were off: a NaN parameter must trip it.
    with pytest.raises(FloatingPointError):
        pipeline(_state(CASES["touching_agent"]), jnp.full(4, jnp.nan), PARAMS, NET_PARAMS)
