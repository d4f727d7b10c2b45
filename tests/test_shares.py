"""Tests of the learned pairwise responsibility shares (issue 26, jcbf.policies.shares).

Checked against independent truth: s_ij + s_ji <= 1 in float32 on random layouts and
random network weights (and ~1: the pair splits the whole class-K budget); the share a
row uses is the hand formula of the row; shares of exactly 1/2 give the reciprocal
model's controls bit for bit; agent i's shares do not change when an agent beyond sigma
moves (decentralisation); random-weight share policies keep every pair apart, to
round-off, over whole episodes of random layouts (the discrete-time theorem of
docs/safety.md); a robot controller, given its neighbourhood, computes the environment's
shares; the configs that would void the guarantee are refused.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import agent0_observation, make_params, make_scenario, make_state, perturbed
from hypothesis import given, settings
from hypothesis import strategies as st

from jcbf import policies
from jcbf.common.errors import InputError
from jcbf.config import ControllerConfig, PolicyConfig, TrainConfig
from jcbf.model import env
from jcbf.model.cbf import barrier, class_k
from jcbf.model.cbf_params import CBFParams
from jcbf.model.controller import agent_problems, clf_cbf_controls
from jcbf.policies.shares import SHARE_SCALE
from jcbf.robot import RobotController
from jcbf.rollout.scan import rollout, to_record
from jcbf.scenarios import get_scenario
from jcbf.train.runner import adds_share_output

SHARE = PolicyConfig(hidden=16, outputs=("gains", "share"))
STEER_SHARE = PolicyConfig(hidden=16, outputs=("gains", "target", "share"), target_max=4.0)
RECIPROCAL = dict(neighbour_model="reciprocal")
SCENARIO = make_scenario(starts=[[-1.0, -1.0], [1.0, -1.2], [0.0, 1.5]],
                         goals=[[1.2, 1.0], [-1.0, 1.2], [0.0, -1.5]],
                         obstacles=[[0.0, 0.0], [2.0, 1.5]])
PARAMS = make_params(SCENARIO, **RECIPROCAL)
NET = perturbed(policies.init(jax.random.PRNGKey(0), PARAMS, SHARE), 1, scale=1.0)
THETA = jnp.asarray([[2.0, 0.7, 1.3, 1.8]] * 3, jnp.float32)
GOALS = [[1.2, 1.0], [-1.0, 1.2], [0.0, -1.5]]


def _state(positions=((-1.0, -1.0), (-0.6, -0.9), (0.0, 1.5)), params=PARAMS):
    return make_state(params, positions, GOALS, [[0.0, 0.0], [2.0, 1.5]],
                      velocities=[[0.1, 0.0], [0.0, 0.2], [-0.3, 0.1]])


shares_of = jax.jit(lambda net, state, params: policies.OnlineCBF(
    net, params, SHARE)(jax.random.PRNGKey(0), state).extras["pair_shares"])


@settings(max_examples=20, deadline=None)
@given(seed=st.integers(0, 2**16), scale=st.floats(0.3, 3.0))
def test_a_pair_never_shares_more_than_one(seed, scale):
    rng = np.random.default_rng(seed)
    positions = rng.uniform(-1.2, 1.2, (3, 2))
    state = _state(positions).replace(
        velocities=jnp.asarray(rng.uniform(-0.5, 0.5, (3, 2)), jnp.float32))
    net = perturbed(policies.init(jax.random.PRNGKey(1), PARAMS, SHARE), seed, scale=scale)
    s = np.asarray(shares_of(net, state, PARAMS))
    pair = s + s.T
    near = _neighbours(positions)
    assert np.all((0.0 <= s) & (s <= 1.0))
    assert np.all(pair <= np.float32(1.0))  # in float32, as the QP sees them
    # And a pair uses (almost) all of it: the split of one budget, not two halves lost;
    # off the neighbourhood (and on the diagonal) a share is exactly 0.
    assert np.all(pair[near] >= SHARE_SCALE - 1e-6)
    assert np.all(s[~near] == 0.0)


def _neighbours(positions) -> np.ndarray:
    """[N, N] bool: pairs within sigma (2 m), the diagonal excluded."""
    p = np.asarray(positions, np.float32)
    d = np.linalg.norm(p[:, None] - p[None], axis=-1)
    return (d <= 2.0) & ~np.eye(len(p), dtype=bool)


def test_shares_start_near_one_half_and_vary_with_the_weights():
    positions = ((-1.0, -1.0), (-0.6, -0.9), (-0.2, 0.5))
    near = _neighbours(positions)
    assert near.sum() == 6
    untrained = policies.init(jax.random.PRNGKey(0), PARAMS, SHARE)
    s0 = np.asarray(shares_of(untrained, _state(positions), PARAMS))
    np.testing.assert_allclose(s0[near], 0.5, atol=1e-3)
    s = np.asarray(shares_of(NET, _state(positions), PARAMS))
    assert np.ptp(s[near]) > 0.05


def test_the_row_uses_the_share():
    """Agent i's agent row for j: rhs = s_ij zeta_a max(h_ij, 0)^eta_a (hand formula),
    with no velocity prediction (the reciprocal rows)."""
    state = _state()
    s = np.asarray([[0.0, 0.8, 0.3], [0.2, 0.0, 0.6], [0.7, 0.4, 0.0]], np.float32)
    prob = agent_problems(state, CBFParams.from_array(THETA, {"pair_shares": jnp.asarray(s)}),
                          PARAMS)
    p = np.asarray(state.positions)
    for i in range(3):
        for j in range(3):
            if i == j or not bool(prob.cbf_mask[i, j]):
                continue
            h = barrier(jnp.asarray(p[i]), jnp.asarray(p[j]), 0.15, 0.15)
            expected = s[i, j] * class_k(h, 2.0, 1.3)
            np.testing.assert_allclose(prob.cbf_h[i, j], expected, rtol=1e-6, atol=1e-8)
            np.testing.assert_allclose(prob.cbf_g[i, j], -2.0 * (p[i] - p[j]), rtol=1e-6)


def test_shares_of_one_half_are_the_reciprocal_model_bit_for_bit():
    state = _state()
    plain = jax.jit(clf_cbf_controls)(state, THETA, PARAMS)
    half = jax.jit(clf_cbf_controls)(
        state, CBFParams.from_array(THETA, {"pair_shares": jnp.full((3, 3), 0.5)}), PARAMS)
    for name in ("u", "status", "delta"):
        np.testing.assert_array_equal(getattr(half, name), getattr(plain, name))


def test_shares_are_decentralised():
    base = np.asarray(shares_of(NET, _state(), PARAMS))
    far = np.asarray(shares_of(NET, _state(((-1.0, -1.0), (-0.6, -0.9), (1.5, 2.0))),
                               PARAMS))
    np.testing.assert_array_equal(base[0, 1], far[0, 1])
    np.testing.assert_array_equal(base[1, 0], far[1, 0])


play = jax.jit(rollout, static_argnums=3)


def _min_gaps(traj, params):
    """Smallest agent-agent and agent-obstacle clearance (m) over the real steps."""
    t = int(traj.length)
    p = np.asarray(traj.positions)[: t + 1]
    live = np.asarray(params.agent_mask)
    r = np.asarray(params.agent_radii)
    p = p[:, live]
    d = np.linalg.norm(p[:, :, None] - p[:, None], axis=-1) - (r[live][:, None]
                                                              + r[live][None])
    n = p.shape[1]
    d[:, np.arange(n), np.arange(n)] = np.inf
    o = np.asarray(traj.obstacles)[np.asarray(params.obstacle_mask)]
    ro = np.asarray(params.obstacle_radii)[np.asarray(params.obstacle_mask)]
    do = (np.linalg.norm(p[:, :, None] - o[None, None], axis=-1) - r[live][None, :, None]
          - ro[None, None]) if len(o) else np.full(1, np.inf)
    return float(d.min()), float(do.min())


@pytest.mark.parametrize(("agents", "obstacles", "steps", "episodes"),
                         [(8, 3, 150, 6)])
def test_random_share_policies_keep_every_pair_apart(agents, obstacles, steps, episodes):
    """Whole episodes on random layouts with random share weights (scale 1 and 3, so
    shares far from 1/2): no pair ever overlaps beyond round-off (1e-5 m). The odd seeds'
    policies also steer their CLF targets up to 4 m (faded within 1 m of the goal, the
    steering head of issue 26's experiments): the offset moves only the CLF row, so the
    theorem holds whatever it points at."""
    for seed in range(episodes):
        scenario = get_scenario(f"random(agents={agents},obstacles={obstacles},seed={seed})")
        steer = seed % 2 == 1
        head = STEER_SHARE if steer else SHARE
        params = env.make_env_params(scenario, ControllerConfig(
            **RECIPROCAL, target_fade=1.0 if steer else 0.0))
        net = perturbed(policies.init(jax.random.PRNGKey(seed), params, head), seed,
                        scale=1.0 + 2.0 * (seed % 2))
        policy = policies.OnlineCBF(net, params, head, deterministic=False)
        traj = play(jax.random.PRNGKey(seed), params, policy, steps)
        gap_a, gap_o = _min_gaps(traj, params)
        assert gap_a >= -1e-5, (seed, gap_a)
        assert gap_o >= -1e-5, (seed, gap_o)
        s = np.asarray(traj.outputs["pair_shares"])
        assert np.ptp(s[s > 0]) > 0.1  # the shares were far from all-equal
        if steer:  # and the CLF rows steered far from the goals
            far = np.linalg.norm(to_record(traj, params)["clf_targets"]
                                 - np.asarray(traj.goals)[None, :agents], axis=-1)
            assert far.max() > 1.0, (seed, far.max())


@pytest.mark.slow
def test_random_share_policies_keep_64_agents_apart():
    """64 agents, every agent row kept (the all-rows QP; 256 agents took over 20 minutes
    on the 2-core CPU and was not run to the end)."""
    scenario = get_scenario("random(agents=64,obstacles=8,seed=4)")
    params = env.make_env_params(scenario, ControllerConfig(**RECIPROCAL))
    net = perturbed(policies.init(jax.random.PRNGKey(4), params, SHARE), 4, scale=3.0)
    policy = policies.OnlineCBF(net, params, SHARE, deterministic=False)
    traj = play(jax.random.PRNGKey(4), params, policy, 60)
    gap_a, gap_o = _min_gaps(traj, params)
    assert gap_a >= -1e-5 and gap_o >= -1e-5, (gap_a, gap_o)


def test_robot_controller_computes_the_environments_shares():
    state = _state()
    policy = policies.OnlineCBF(NET, PARAMS, SHARE)
    theta = jax.jit(lambda key, s: policy(key, s))(jax.random.PRNGKey(0), state)
    reference = jax.jit(clf_cbf_controls)(state, theta, PARAMS)
    robot = RobotController(NET, SHARE, ControllerConfig(**RECIPROCAL), max_neighbours=2,
                            max_obstacles=2)
    obs = agent0_observation(state, PARAMS)
    cmd = robot.act(obs)
    np.testing.assert_allclose(cmd.u, reference.u[0], rtol=1e-5, atol=1e-6)
    # Slot k of the command is the k-th neighbour of the observation (agents 1, 2 here).
    np.testing.assert_allclose(cmd.outputs["pair_shares"],
                               np.asarray(theta.extras["pair_shares"])[0, 1:], rtol=1e-5)
    with pytest.raises(InputError, match="reciprocal"):
        RobotController(NET, SHARE, ControllerConfig(), max_neighbours=2, max_obstacles=2)


def test_configs_that_void_the_guarantee_are_refused():
    reciprocal = ControllerConfig(**RECIPROCAL)
    with pytest.raises(InputError, match="reciprocal"):
        TrainConfig(algo="apg", policy=SHARE)  # velocity rows
    with pytest.raises(InputError, match="apg"):
        TrainConfig(policy=SHARE, controller=reciprocal)  # PPO
    with pytest.raises(InputError, match="qp_agent_rows"):
        TrainConfig(algo="apg", policy=SHARE,
                    controller=dataclasses.replace(reciprocal, qp_agent_rows=4))
    with pytest.raises(InputError) as err:
        PolicyConfig(outputs=("gains", "share"), max_agent_neighbours=4)
    assert err.value.field == "max_agent_neighbours"
    TrainConfig(algo="apg", policy=SHARE, controller=reciprocal)  # accepted
    TrainConfig(algo="es", policy=SHARE, controller=reciprocal)  # ES plays the mean action


def test_the_qp_control_is_differentiable_in_the_share_weights():
    """APG trains the shares through the QP: for two agents closing on each other (agent
    row of agent 1 active), d u_1 / d(share head kernel) matches central finite differences in
    float64, and the head's bias, which cancels in g(x_ij) - g(x_ji), gets exactly 0."""
    with jax.enable_x64(True):
        scenario = make_scenario([[-0.5, 0.0], [0.5, 0.02]], [[2.0, 0.0], [-2.0, 0.0]])
        params = jax.tree.map(
            lambda x: x.astype(jnp.float64) if jnp.issubdtype(x.dtype, jnp.floating) else x,
            make_params(scenario, pad=False, **RECIPROCAL))
        state = make_state(params, [[-0.5, 0.0], [0.5, 0.02]], [[2.0, 0.0], [-2.0, 0.0]],
                           np.zeros((0, 2)), velocities=[[0.4, 0.0], [-0.4, 0.0]])
        state = jax.tree.map(
            lambda x: x.astype(jnp.float64) if jnp.issubdtype(x.dtype, jnp.floating) else x,
            state)
        net = perturbed(policies.init(jax.random.PRNGKey(2), params, SHARE), 3, scale=1.0)
        net = jax.tree.map(lambda x: jnp.asarray(x, jnp.float64), net)

        def u1(net):
            theta = policies.OnlineCBF(net, params, SHARE)(jax.random.PRNGKey(0), state)
            return clf_cbf_controls(state, theta, params).u[1, 0]  # agent 1's row is tight

        # One program for the value and the gradient (the finite differences use its value).
        value_and_grad = jax.jit(jax.value_and_grad(u1))
        grad = value_and_grad(net)[1]["params"]["share"]
        u1 = lambda n: value_and_grad(n)[0]  # noqa: E731
        assert float(jnp.abs(grad["g_head"]["bias"]).max()) == 0.0
        kernel = grad["g_head"]["kernel"]
        assert float(jnp.abs(kernel).max()) > 1e-6
        k = int(jnp.argmax(jnp.abs(kernel[:, 0])))
        h = 1e-6

        def moved(delta):
            return jax.tree_util.tree_map_with_path(
                lambda path, x: x.at[k, 0].add(delta) if "g_head" in str(path)
                and "kernel" in str(path) else x, net)

        fd = (u1(moved(h)) - u1(moved(-h))) / (2 * h)
        np.testing.assert_allclose(kernel[k, 0], fd, rtol=1e-4, atol=1e-9)


def test_priority_shares_by_hand_and_refused_without_priorities():
    """PriorityShareCBF: s_ij = SHARE_SCALE sigmoid(k (prio_i - prio_j)) by hand; the pair
    sums to at most 1 in float32; k = 0 is the reciprocal model's 1/2 (times the scale)."""
    state = _state().replace(priorities=jnp.asarray([0.9, 0.1, 0.5], jnp.float32))
    gains = jnp.asarray([1.0, 1.0, 1.0, 1.0], jnp.float32)
    s = np.asarray(policies.PriorityShareCBF(gains, jnp.float32(50.0))(
        None, state).extras["pair_shares"], np.float64)
    prio = np.array([0.9, 0.1, 0.5])
    want = SHARE_SCALE / (1.0 + np.exp(-50.0 * (prio[:, None] - prio[None, :])))
    np.testing.assert_allclose(s, want, rtol=1e-5, atol=1e-12)
    assert s[0, 1] > 0.99 and s[1, 0] < 1e-15  # the higher priority takes the row
    assert np.all(np.asarray(s + s.T, np.float32) <= 1.0)
    half = policies.PriorityShareCBF(gains, jnp.float32(0.0))(None, state)
    np.testing.assert_array_equal(half.extras["pair_shares"], np.float32(SHARE_SCALE / 2))
    with pytest.raises(InputError, match="draw_priorities"):
        policies.PriorityShareCBF(gains, jnp.float32(50.0))(None, _state())


def test_priority_shares_keep_every_pair_apart_in_the_narrow_passage():
    """Aggressive gains (zeta 3) and a near-hard priority split (k = 50) on
    narrow_passage's reciprocal rows: whole episodes, no pair overlaps beyond round-off."""
    scenario = get_scenario("narrow_passage")
    params = env.make_env_params(scenario, ControllerConfig(**RECIPROCAL,
                                                            draw_priorities=True))
    policy = policies.PriorityShareCBF(jnp.asarray([3.0, 3.0, 1.0, 1.0], jnp.float32),
                                       jnp.float32(50.0))
    for seed in range(2):
        traj = play(jax.random.PRNGKey(seed), params, policy, 200)
        gap_a, _ = _min_gaps(traj, params)
        assert gap_a >= -1e-5, (seed, gap_a)
        s = np.asarray(traj.outputs["pair_shares"])
        assert s.max() > 0.99  # the split was near-hard: someone waited


PRIO_SHARE = PolicyConfig(hidden=16, outputs=("gains", "share"), priority_input=True,
                          share_priority_gain=50.0)


def test_learned_shares_with_a_priority_gain_start_at_the_priority_order():
    """share_priority_gain k: with g's head at zero the learned shares are exactly the
    hand-written priority split sigmoid(k (prio_i - prio_j)) (PriorityShareCBF's) on every
    edge within sigma, and a pair sums to at most 1; with random weights too."""
    params = make_params(SCENARIO, **RECIPROCAL, draw_priorities=True)
    prio = jnp.asarray([0.9, 0.1, 0.5], jnp.float32)
    state = _state(params=params).replace(priorities=prio)
    net = policies.init(jax.random.PRNGKey(0), params, PRIO_SHARE)
    zero_head = jax.tree.map(jnp.zeros_like, net["params"]["share"]["g_head"])
    flat = {**net, "params": {**net["params"], "share": {**net["params"]["share"],
                                                         "g_head": zero_head}}}
    got = np.asarray(policies.OnlineCBF(flat, params, PRIO_SHARE)(
        jax.random.PRNGKey(0), state).extras["pair_shares"])
    want = np.asarray(policies.PriorityShareCBF(THETA[0], jnp.float32(50.0))(
        None, state).extras["pair_shares"])
    near = np.linalg.norm(np.asarray(state.positions)[:, None]
                          - np.asarray(state.positions)[None], axis=-1) < float(params.sigma)
    near &= ~np.eye(3, dtype=bool)
    assert near.sum() >= 2
    np.testing.assert_allclose(got[near], want[near], rtol=1e-6, atol=0)
    # Random weights, priorities close enough (k |prio_i - prio_j| <= 1) for g to matter.
    close = state.replace(priorities=jnp.asarray([0.50, 0.51, 0.52], jnp.float32))
    shaken = perturbed(net, 3, scale=1.0)
    s = np.asarray(policies.OnlineCBF(shaken, params, PRIO_SHARE)(
        jax.random.PRNGKey(0), close).extras["pair_shares"])
    order = np.asarray(policies.PriorityShareCBF(THETA[0], jnp.float32(50.0))(
        None, close).extras["pair_shares"])
    assert np.all((s + s.T)[near] <= 1.0)
    assert not np.allclose(s[near], order[near], atol=1e-3)  # g moved them off the order


def test_a_priority_gain_needs_shares_and_priorities():
    for bad in (dict(outputs=("gains", "share")), dict(priority_input=True)):
        with pytest.raises(InputError, match="share_priority_gain"):
            PolicyConfig(share_priority_gain=50.0, **bad)
    with pytest.raises(InputError, match="share_priority_gain"):
        dataclasses.replace(PRIO_SHARE, share_priority_gain=-1.0)
    # A gains-only run with priorities may be fine-tuned with ordered shares added.
    source = dataclasses.replace(PRIO_SHARE, outputs=("gains",), share_priority_gain=0.0)
    assert adds_share_output(source, PRIO_SHARE)
    assert not adds_share_output(dataclasses.replace(source, hidden=8), PRIO_SHARE)
