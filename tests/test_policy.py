"""Tests of jcbf.policies: the GNN's invariances (paper IV-C), masking, and the distribution.

Every jitted function is module level and sees few shapes: the canonical N = 3 agents,
M = 2 obstacles (plus one unpadded 2 x 1 shape), so each compiles once. The network
parameters are perturbed away from their initialisation (the actor head starts at ~0 and
the biases at 0), so that the invariance checks compare outputs of order 1.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.stats
from conftest import make_params, make_scenario, make_state
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from jcbf import policies as policy
from jcbf import rollout
from jcbf.config import ETA_RANGE, ZETA_RANGE, PolicyConfig

SCENARIO = make_scenario(
    starts=[[-1.0, -1.0], [1.0, -1.2], [0.0, 1.5]],
    goals=[[1.2, 1.0], [-1.0, 1.2], [0.0, -1.5]],
    obstacles=[[0.0, 0.0], [2.0, 1.5]],
)
PARAMS = make_params(SCENARIO)  # N = 3, M = 2, sigma = 2
SIGMA = float(PARAMS.sigma)
# 2 real agents and 1 real obstacle, padded to the canonical shape, and unpadded.
SMALL = make_scenario(starts=[[-0.5, 0.0], [0.5, 0.2]], goals=[[0.5, 1.0], [-0.5, -1.0]],
                      obstacles=[[0.0, 1.5]])
SMALL_PADDED = make_params(SMALL)
SMALL_UNPADDED = make_params(SMALL, pad=False)

RICH = PolicyConfig()
PAPER = PolicyConfig(ego_features=False)
KNN = PolicyConfig(max_agent_neighbours=2, max_obstacle_neighbours=2)

apply = jax.jit(policy.apply, static_argnames="config")
graph_of = jax.jit(policy.local_graph, static_argnames="config")
compiled_rollout = rollout.compiled_rollout


def perturbed(net, seed, scale=0.1):
    """net + scale * N(0, 1) on every leaf (nonzero biases, an O(1) actor head); numpy
    noise, so that no small jax op compiles per leaf shape."""
    rng = np.random.default_rng(seed)
    return jax.tree.map(
        lambda x: x + jnp.asarray(scale * rng.standard_normal(x.shape), x.dtype), net)


NET_INIT = policy.init(jax.random.PRNGKey(0), PARAMS, RICH)
NET = perturbed(NET_INIT, 1)
PAPER_NET = perturbed(policy.init(jax.random.PRNGKey(2), PARAMS, PAPER), 3)
NETS = {"rich": (RICH, NET), "paper": (PAPER, PAPER_NET)}


def state_of(positions, goals, obstacles, velocities=None):
    return make_state(None, positions, goals, obstacles, velocities)


def outputs(state, params=PARAMS, config=RICH, net=None):
    """(mean [N, 4], value [N]) as numpy; the paper config gets its own network."""
    if net is None:
        net = NET if config.ego_features else PAPER_NET
    out = apply(net, state, params, config=config)
    return np.asarray(out.mean), np.asarray(out.value)


coords = st.floats(-3.0, 3.0, allow_nan=False, width=32)
speeds = st.floats(-0.5, 0.5, allow_nan=False, width=32)


def pts(n, c=coords):
    return st.lists(st.tuples(c, c), min_size=n, max_size=n)


layouts = st.fixed_dictionaries({
    "positions": pts(3), "velocities": pts(3, speeds), "goals": pts(3), "obstacles": pts(2),
    "radii": st.lists(st.floats(0.125, 0.375, width=32), min_size=3, max_size=3),
    "agent_mask": st.lists(st.booleans(), min_size=3, max_size=3),
    "obstacle_mask": st.lists(st.booleans(), min_size=2, max_size=2),
})


def build(layout, shift=(0.0, 0.0), perm=None, obstacle_perm=None):
    """(state, params) of a drawn layout, optionally translated and permuted."""
    a = {k: np.asarray(v, np.float64) for k, v in layout.items()}
    perm = np.arange(3) if perm is None else np.asarray(perm)
    operm = np.arange(2) if obstacle_perm is None else np.asarray(obstacle_perm)
    shift = np.asarray(shift)
    state = state_of(a["positions"][perm] + shift, a["goals"][perm] + shift,
                     a["obstacles"][operm] + shift, a["velocities"][perm])
    params = PARAMS.replace(
        agent_radii=jnp.asarray(a["radii"][perm], jnp.float32),
        agent_mask=jnp.asarray(a["agent_mask"][perm].astype(bool)),
        obstacle_mask=jnp.asarray(a["obstacle_mask"][operm].astype(bool)))
    return state, params


def clear_of_boundary(layout, margin=1e-3) -> bool:
    """No pair within `margin` of the sigma boundary (float32 rounding could flip it)."""
    p = np.asarray(layout["positions"], np.float64)
    o = np.asarray(layout["obstacles"], np.float64)
    d_a = np.linalg.norm(p[:, None] - p[None], axis=-1)
    d_o = np.linalg.norm(p[:, None] - o[None], axis=-1) - float(PARAMS.obstacle_radii[0])
    return bool(np.all(np.abs(d_a - SIGMA) > margin) and np.all(np.abs(d_o - SIGMA) > margin))


# --- Configuration and shapes -------------------------------------------------------------


@pytest.mark.parametrize("field, value", [
    ("hidden", 0), ("hidden", 2.0), ("layers", 0), ("layers", True), ("ego_features", 1),
    ("max_agent_neighbours", 0), ("max_obstacle_neighbours", -2),
    ("max_agent_neighbours", 1.5), ("init_log_std", math.nan), ("init_log_std", "x"),
])
def test_config_validation_names_the_field(field, value):
    with pytest.raises(ValueError, match=field):
        PolicyConfig(**{field: value})


def test_config_is_hashable_and_static():
    assert hash(PolicyConfig()) == hash(PolicyConfig())
    assert PolicyConfig(hidden=8) != PolicyConfig()


@pytest.mark.parametrize("name", ["rich", "paper"])
def test_graph_shapes_and_init(name):
    config, _ = NETS[name]
    n, m = PARAMS.num_agents, PARAMS.num_obstacles
    state = state_of(SCENARIO.starts, SCENARIO.goals, SCENARIO.obstacles)
    g = graph_of(state, PARAMS, config=config)
    fa, fo, fe = config.feature_sizes
    assert (fa, fo, fe) == ((6, 4, 5) if config.ego_features else (4, 2, 0))
    assert g.agent_features.shape == (n * n, fa)
    assert g.obstacle_features.shape == (n * m, fo)
    assert g.ego.shape == (n, fe)
    net = policy.init(jax.random.PRNGKey(0), PARAMS, config)
    out = apply(net, state, PARAMS, config=config)
    assert out.mean.shape == out.log_std.shape == (n, 4) and out.value.shape == (n,)
    np.testing.assert_array_equal(out.log_std, config.init_log_std)
    assert np.all(np.abs(np.asarray(out.mean)) < 0.1)  # small actor head: theta ~ (1, 1.5)
    assert np.all(np.isfinite(np.asarray(out.value)))


def test_masked_edge_features_are_zero_and_small_with_far_padding():
    # make_env_params puts padding 1e3 m away: no feature may carry that.
    state = state_of(SMALL_PADDED.starts, SMALL_PADDED.goals, SMALL_PADDED.obstacles)
    for config in (RICH, PAPER, KNN):
        g = graph_of(state, SMALL_PADDED, config=config)
        assert np.all(np.asarray(g.agent_features)[~np.asarray(g.agent_edges.mask)] == 0)
        assert np.all(np.asarray(g.obstacle_features)[~np.asarray(g.obstacle_edges.mask)] == 0)
        for x in (g.agent_features, g.obstacle_features, g.ego):
            assert np.all(np.abs(np.asarray(x)) < 10)


# --- Invariances --------------------------------------------------------------------------


@settings(max_examples=15, deadline=None)
@given(layout=layouts, perm=st.permutations(range(3)), operm=st.permutations(range(2)))
def test_permutation_equivariance(layout, perm, operm):
    mean, value = outputs(*build(layout))
    mean_p, value_p = outputs(*build(layout, perm=perm, obstacle_perm=operm))
    np.testing.assert_allclose(mean_p, mean[list(perm)], rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(value_p, value[list(perm)], rtol=1e-5, atol=1e-5)


@settings(max_examples=15, deadline=None)
@given(layout=layouts, shift=st.tuples(st.floats(-5, 5, width=32), st.floats(-5, 5, width=32)),
       name=st.sampled_from(["rich", "paper"]))
def test_translation_invariance(layout, shift, name):
    assume(clear_of_boundary(layout))
    config, _ = NETS[name]
    mean, value = outputs(*build(layout), config=config)
    mean_s, value_s = outputs(*build(layout, shift=shift), config=config)
    np.testing.assert_allclose(mean_s, mean, rtol=1e-4, atol=1e-4)
    np.testing.assert_allclose(value_s, value, rtol=1e-4, atol=1e-4)


def polar(centre, r, angle):
    return [centre[0] + r * math.cos(angle), centre[1] + r * math.sin(angle)]


angles = st.floats(0.0, 6.25, width=32)
outside = st.floats(SIGMA + 0.0625, 6.0, width=32)


@settings(max_examples=15, deadline=None)
@given(p0=st.tuples(st.floats(-1, 1, width=32), st.floats(-1, 1, width=32)),
       near=st.tuples(st.floats(0.375, 1.75, width=32), angles),
       far=st.lists(st.tuples(outside, angles), min_size=4, max_size=4),
       inside=st.lists(st.tuples(st.floats(0.375, 1.75, width=32), angles), min_size=2,
                       max_size=2),
       v=pts(3, speeds), name=st.sampled_from(["rich", "paper"]))
def test_decentralisation(p0, near, far, inside, v, name):
    """Agent 0's outputs depend on its sigma-neighbourhood only (DESIGN 1)."""
    config, _ = NETS[name]
    r_obs = float(PARAMS.obstacle_radii[0])

    def agent0(agent2, obstacle1, v2):
        positions = [list(p0), polar(p0, *near), agent2]
        obstacles = [[50.0, 50.0], obstacle1]
        velocities = [v[0], v[1], v2]
        state = state_of(positions, [[0.0, 0.0]] * 3, obstacles, velocities)
        mean, value = outputs(state, config=config)
        return mean[0], value[0]

    (ra, aa), (rb, ab), (rc, ac), (rd, ad) = far
    base = agent0(polar(p0, ra, aa), polar(p0, rb + r_obs, ab), v[2])
    # Agent 2 and obstacle 1 move (and agent 2 changes velocity), staying outside sigma.
    moved = agent0(polar(p0, rc, ac), polar(p0, rd + r_obs, ad), [-v[2][0], 0.3])
    for x, y in zip(base, moved, strict=True):
        np.testing.assert_array_equal(x, y)
    # Moving either inside the neighbourhood changes agent 0's outputs.
    (ri, ai), (rj, aj) = inside
    for changed in (agent0(polar(p0, ri, ai), polar(p0, rb + r_obs, ab), v[2]),
                    agent0(polar(p0, ra, aa), polar(p0, rj + r_obs, aj), v[2])):
        assert np.max(np.abs(changed[0] - base[0])) > 1e-6


padding_positions = st.tuples(st.floats(-2, 2, width=32), st.floats(-2, 2, width=32))


@settings(max_examples=10, deadline=None)
@given(pad_agent=padding_positions, pad_goal=padding_positions, pad_obstacle=padding_positions,
       pad_v=st.tuples(speeds, speeds), name=st.sampled_from(["rich", "paper"]))
def test_padding_contributes_nothing(pad_agent, pad_goal, pad_obstacle, pad_v, name):
    """Padding anywhere (even next to real agents) changes nothing for the real agents, and
    the padded environment agrees with the unpadded one."""
    config, net = NETS[name]
    far = state_of(SMALL_PADDED.starts, SMALL_PADDED.goals, SMALL_PADDED.obstacles)
    near = far.replace(
        positions=far.positions.at[2].set(jnp.asarray(pad_agent)),
        goals=far.goals.at[2].set(jnp.asarray(pad_goal)),
        velocities=far.velocities.at[2].set(jnp.asarray(pad_v)),
        obstacles=far.obstacles.at[1].set(jnp.asarray(pad_obstacle)))
    params_near = SMALL_PADDED.replace(
        agent_radii=SMALL_PADDED.agent_radii.at[2].set(0.4),
        obstacle_radii=SMALL_PADDED.obstacle_radii.at[1].set(1.0))
    mean_far, value_far = outputs(far, SMALL_PADDED, config, net)
    mean_near, value_near = outputs(near, params_near, config, net)
    np.testing.assert_array_equal(mean_near[:2], mean_far[:2])
    np.testing.assert_array_equal(value_near[:2], value_far[:2])
    # Padding agents output zeros.
    np.testing.assert_array_equal(mean_near[2], 0.0)
    assert value_near[2] == 0.0
    unpadded = state_of(SMALL.starts, SMALL.goals, SMALL.obstacles)
    mean_u, value_u = outputs(unpadded, SMALL_UNPADDED, config, net)
    np.testing.assert_allclose(mean_u, mean_far[:2], rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(value_u, value_far[:2], rtol=1e-5, atol=1e-6)


@settings(max_examples=15, deadline=None)
@given(layout=layouts)
def test_k_nearest_with_enough_k_matches_all_pairs(layout):
    # N = 3 agents have at most 2 neighbours, and there are 2 obstacles: K = 2 is enough.
    state, params = build(layout)
    mean, value = outputs(state, params, RICH)
    mean_k, value_k = outputs(state, params, KNN)
    np.testing.assert_allclose(mean_k, mean, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(value_k, value, rtol=1e-5, atol=1e-6)


# --- Gradients ----------------------------------------------------------------------------


def _loss(net, state, params, z, config):
    out = policy.apply(net, state, params, config)
    logp = policy.log_prob_raw(z, out.mean, out.log_std)
    return (jnp.sum(logp * params.agent_mask) + jnp.sum(out.value ** 2)
            + jnp.sum(policy.entropy(out.log_std)))


# Gradients w.r.t. the network parameters and the agents' positions, in one compile.
grads = jax.jit(jax.grad(
    lambda net, positions, state, params, z, config: _loss(
        net, state.replace(positions=positions), params, z, config), argnums=(0, 1)),
    static_argnames="config")


@pytest.mark.parametrize("config", [RICH, PAPER, KNN], ids=["rich", "paper", "knn"])
def test_gradients_finite_with_isolated_agents_and_padding(config):
    net = NET if config != PAPER else PAPER_NET
    z = 0.3 * jnp.ones((3, 4))
    # Padded scenario; plus a state with an isolated agent and two coincident agents.
    padded = state_of(SMALL_PADDED.starts, SMALL_PADDED.goals, SMALL_PADDED.obstacles)
    lonely = state_of([[0.0, 0.0], [0.0, 0.0], [9.0, 9.0]],
                      [[1.0, 1.0], [1.0, 1.0], [9.0, 9.0]], [[0.0, 1.0], [30.0, 30.0]])
    for state, params in ((padded, SMALL_PADDED), (lonely, PARAMS)):
        g, gp = grads(net, state.positions, state, params, z, config=config)
        leaves = jax.tree.leaves(g)
        assert all(np.all(np.isfinite(np.asarray(x))) for x in leaves)
        assert any(np.any(np.asarray(x) != 0) for x in leaves)
        assert np.all(np.isfinite(np.asarray(gp)))


batched_apply = jax.jit(jax.vmap(policy.apply, in_axes=(None, 0, None, None)),
                        static_argnums=3)


def test_vmap_over_environments():
    a = state_of(SCENARIO.starts, SCENARIO.goals, SCENARIO.obstacles)
    b = a.replace(positions=a.positions + jnp.asarray([[0.3, 0.0], [0.0, -0.4], [0.1, 0.1]]))
    batch = jax.tree.map(lambda x, y: jnp.stack([x, y]), a, b)
    out = batched_apply(NET, batch, PARAMS, RICH)
    assert out.mean.shape == (2, 3, 4)
    for k, s in enumerate((a, b)):
        mean, value = outputs(s)
        np.testing.assert_allclose(out.mean[k], mean, rtol=1e-5, atol=1e-6)
        np.testing.assert_allclose(out.value[k], value, rtol=1e-5, atol=1e-6)


# --- The distribution over CBF parameters -------------------------------------------------

LO = np.array([ZETA_RANGE[0]] * 2 + [ETA_RANGE[0]] * 2, np.float32)
HI = np.array([ZETA_RANGE[1]] * 2 + [ETA_RANGE[1]] * 2, np.float32)


# Jitted once each (eager jax would compile every small op separately).
to_theta = jax.jit(policy.to_cbf_params)
from_theta = jax.jit(policy.from_cbf_params)
log_det = jax.jit(policy.log_det_jacobian)
log_prob_raw = jax.jit(policy.log_prob_raw)
log_prob = jax.jit(policy.log_prob)
component_log_prob = jax.jit(policy.component_log_prob)
entropy = jax.jit(policy.entropy)
sample = jax.jit(policy.sample)
jacobian = jax.jit(jax.vmap(jax.jacfwd(policy.to_cbf_params)))
norm_logpdf = jax.jit(lambda z, mean, log_std: jax.scipy.stats.norm.logpdf(
    z, mean, jnp.exp(log_std)).sum(-1))
RNG = np.random.default_rng(0)


def f32(x):
    return jnp.asarray(np.asarray(x, np.float32))


def test_mapping_lands_in_ranges_for_extreme_z():
    z = f32([[-50.0] * 4, [50.0] * 4, [0.0] * 4, [-50.0, 50.0, 13.0, -13.0],
             [1e4, -1e4, 30.0, -30.0]])
    theta = np.asarray(to_theta(z))
    assert np.all(np.isfinite(theta))
    assert np.all(theta >= LO) and np.all(theta <= HI)
    np.testing.assert_array_equal(theta[0], LO)
    np.testing.assert_array_equal(theta[1], HI)
    np.testing.assert_allclose(theta[2], [1.0, 1.0, 1.5, 1.5], rtol=1e-6)  # geometric middle
    zero = jnp.zeros_like(z)
    for x in (log_det(z), log_prob_raw(z, zero, zero), log_prob(f32(theta), zero, zero),
              from_theta(f32(theta))):  # the range ends invert to finite z
        assert np.all(np.isfinite(np.asarray(x)))


def test_from_cbf_params_inverts_to_cbf_params():
    z = f32(RNG.uniform(-6.0, 6.0, (256, 4)))
    np.testing.assert_allclose(from_theta(to_theta(z)), z, atol=2e-3)
    u = RNG.uniform(0.0, 1.0, (256, 4))
    theta = f32(np.where(np.arange(4) < 2, LO * (HI / LO) ** u, LO + (HI - LO) * u))
    np.testing.assert_allclose(to_theta(from_theta(theta)), theta, rtol=1e-5)


@pytest.mark.parametrize("mean, log_std", [(0.0, 0.0), (1.5, -1.5), (-2.0, 0.5)])
def test_log_prob_is_a_density_of_theta(mean, log_std):
    g = 40001
    zeta = np.geomspace(*ZETA_RANGE, g)
    eta = np.linspace(*ETA_RANGE, g)
    theta = f32(np.stack([zeta, zeta, eta, eta], axis=-1))
    mean4 = f32([mean, -mean, mean, -mean])
    std4 = f32(np.full(4, log_std))
    comp = np.asarray(component_log_prob(theta, mean4, std4), np.float64)
    for k, grid in enumerate((zeta, zeta, eta, eta)):
        total = np.trapezoid(np.exp(comp[:, k]), grid)
        assert abs(total - 1.0) < 1e-3, (k, total)
    # log_prob is the sum of the components and equals log_prob_raw - log_det_jacobian.
    lp = log_prob(theta, mean4, std4)
    np.testing.assert_allclose(lp, comp.sum(-1), rtol=1e-5, atol=1e-4)
    z = from_theta(theta)
    np.testing.assert_allclose(lp, log_prob_raw(z, mean4, std4) - log_det(z), rtol=1e-6)


def test_log_det_jacobian_matches_autodiff_and_finite_differences():
    z = f32(RNG.uniform(-10.0, 10.0, (64, 4)))
    jac = np.asarray(jacobian(z))  # [64, 4, 4], diagonal
    diag = np.diagonal(jac, axis1=-2, axis2=-1)
    np.testing.assert_array_equal(jac * (1 - np.eye(4)), 0.0)
    np.testing.assert_allclose(log_det(z), np.sum(np.log(diag), -1), rtol=1e-4, atol=1e-4)
    # A central finite difference at moderate z.
    z0 = np.array([-1.3, 0.4, 2.0, -0.7])
    h = 1e-2 * np.eye(4)
    fd = np.diagonal(np.asarray(to_theta(f32(z0 + h)), np.float64)
                     - np.asarray(to_theta(f32(z0 - h)), np.float64)) / 2e-2
    np.testing.assert_allclose(float(log_det(f32(z0))), np.sum(np.log(fd)), atol=2e-3)


def test_log_prob_raw_entropy_and_sample():
    z = f32(RNG.standard_normal((5, 3, 4)))
    mean = f32(RNG.standard_normal((3, 4)))
    log_std = f32(RNG.uniform(-2.0, 1.0, (3, 4)))
    np.testing.assert_allclose(log_prob_raw(z, mean, log_std), norm_logpdf(z, mean, log_std),
                               rtol=1e-5, atol=1e-5)
    want = scipy.stats.norm(scale=np.exp(np.asarray(log_std, np.float64))).entropy().sum(-1)
    np.testing.assert_allclose(entropy(log_std), want, rtol=1e-5)
    draws = np.asarray(sample(jax.random.PRNGKey(3), jnp.broadcast_to(mean, (4000, 3, 4)),
                              log_std))
    assert draws.shape == (4000, 3, 4)
    np.testing.assert_allclose(draws.mean(0), mean, atol=0.15)
    np.testing.assert_allclose(draws.std(0), np.exp(log_std), rtol=0.1)


# --- The policy in a rollout --------------------------------------------------------------


def test_online_cbf_in_rollout():
    pol = policy.OnlineCBF(NET, PARAMS, RICH)  # deterministic: the mean of z
    traj = compiled_rollout(jax.random.PRNGKey(0), PARAMS, pol, num_steps=5)
    theta = np.asarray(traj.cbf_params)
    assert theta.shape == (5, 3, 4)
    assert np.all(np.isfinite(theta))
    assert np.all(theta >= LO) and np.all(theta <= HI)
    assert np.all(np.isfinite(np.asarray(traj.positions)))
    assert int(traj.length) == 5
    assert np.any(np.asarray(traj.controls) != 0)
    # Step 0 uses the policy's output for the reset state.
    state0 = state_of(traj.positions[0], traj.goals, traj.obstacles)
    out = apply(NET, state0, PARAMS, config=RICH)
    np.testing.assert_allclose(theta[0], policy.to_cbf_params(out.mean), rtol=1e-5)


call_policy = jax.jit(lambda pol, key, state: pol(key, state))


def test_online_cbf_stochastic_samples_z():
    state = state_of(SCENARIO.starts, SCENARIO.goals, SCENARIO.obstacles)
    pol = policy.OnlineCBF(NET, PARAMS, RICH, deterministic=False)
    keys = jax.random.split(jax.random.PRNGKey(4), 2)
    a, b = (np.asarray(call_policy(pol, k, state)) for k in keys)
    assert np.all(a >= LO) and np.all(a <= HI) and np.all(np.isfinite(a))
    assert not np.allclose(a, b)
    mean = policy.to_cbf_params(apply(NET, state, PARAMS, config=RICH).mean)
    np.testing.assert_allclose(call_policy(policy.OnlineCBF(NET, PARAMS, RICH), keys[0], state),
                               mean, rtol=1e-6)


# --- One receiver's graph and the actor alone (what a robot runs) -------------------------

own_mean = jax.jit(lambda net, state, params, config: policy.gnn.actor_mean(
    net, policy.local_graph(state, params, config, num_receivers=1), config),
    static_argnames="config")


@settings(max_examples=20, deadline=None)
@given(layout=layouts, name=st.sampled_from(["rich", "paper", "knn"]))
def test_first_agents_graph_and_actor_alone_give_its_mean(layout, name):
    """Agent 0's mean from its own K edges (num_receivers=1) and the actor's parameters
    alone equals its mean from the whole graph and the whole actor-critic: one round of
    message passing reads only the edges into a receiver. Equal to float32 round-off,
    not bit for bit: XLA's dot of a 1-row and of an N-row matrix may sum in different
    orders (measured: 4e-8 apart)."""
    config, net = {"rich": (RICH, NET), "paper": (PAPER, PAPER_NET), "knn": (KNN, NET)}[name]
    state, params = build(layout)
    whole = np.asarray(apply(net, state, params, config=config).mean)
    alone = np.asarray(own_mean(net, state, params, config))
    assert alone.shape == (1, 4)
    np.testing.assert_allclose(alone[0], whole[0], rtol=1e-5, atol=1e-6)


def test_num_receivers_is_refused_with_tables_or_sensing_and_out_of_range():
    from jcbf.common.errors import InputError
    state = state_of([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]], [[1.0, 1.0]] * 3,
                     [[2.0, 2.0], [-2.0, -2.0]])
    with pytest.raises(InputError, match="num_receivers"):
        policy.local_graph(state, PARAMS, RICH, sensed=object(), num_receivers=1)
    for bad in (0, 4, True, 1.0):
        with pytest.raises(InputError, match="num_receivers"):
            policy.local_graph(state, PARAMS, RICH, num_receivers=bad)
