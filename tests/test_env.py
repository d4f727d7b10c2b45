"""Tests of jcbf.model.env: dynamics, box bound, reaching, episode end, reward, reset, padding.

Expected values are computed independently here (NumPy, float64) from the model of
DESIGN 1, never from the module's own output.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import N_AGENTS, N_OBSTACLES, make_params, make_scenario
from hypothesis import given, settings
from hypothesis import strategies as st

from jcbf.model import env

DT = 0.05
U_MAX = 0.5
ONES = jnp.ones((N_AGENTS, 4), jnp.float32)  # (zeta_a, zeta_o, eta_a, eta_o) = 1


def run(step, state, params, num_steps, theta=ONES):
    """Python loop over the jitted step; returns per-step NumPy histories."""
    hist = {"pos": [np.asarray(state.positions)], "reached": [np.asarray(state.reached)],
            "u": [], "reward": [], "done": [], "feasible": [], "vel": []}
    for _ in range(num_steps):
        state, reward, done, info = step(state, theta, params)
        hist["pos"].append(np.asarray(state.positions))
        hist["reached"].append(np.asarray(state.reached))
        hist["vel"].append(np.asarray(state.velocities))
        hist["u"].append(np.asarray(info["controls"]))
        hist["reward"].append(np.asarray(reward))
        hist["done"].append(bool(done))
        hist["feasible"].append(np.asarray(info["feasible"]))
    return state, {k: np.array(v) for k, v in hist.items()}


def nav_reward(pos, goal, u):
    """(d - p)/||d - p|| . u per agent, float64."""
    to_goal = np.asarray(goal, np.float64) - np.asarray(pos, np.float64)
    return np.sum(to_goal / np.linalg.norm(to_goal, axis=-1, keepdims=True) * u, axis=-1)


# Agent 0 is isolated (every agent and obstacle > sigma away) with a far goal up and to
# the right; agent 1 crosses an obstacle; agent 2 has a near goal.
FREE = make_scenario(
    starts=[[-3.0, -3.0], [3.0, -3.0], [-3.0, 3.0]],
    goals=[[40.0, 30.0], [3.0, 3.0], [-3.0, 2.6]],
    obstacles=[[3.0, 0.0], [0.0, 3.5]],
    max_steps=500,
)


@pytest.fixture(scope="module")
def free_run(jit_step, jit_reset):
    params = make_params(FREE)
    state = jit_reset(jax.random.PRNGKey(0), params)
    _, hist = run(jit_step, state, params, 20)
    return params, hist


def test_dynamics_single_integrator(free_run):
    _, h = free_run
    np.testing.assert_allclose(h["pos"][1:], h["pos"][:-1] + DT * h["u"], atol=1e-6)
    # The velocity is the last applied control.
    np.testing.assert_array_equal(h["vel"], h["u"])
    assert np.abs(h["u"]).max() > 0.1  # something actually moved


def test_box_bound_every_step(free_run):
    _, h = free_run
    assert np.all(np.abs(h["u"]) <= U_MAX + 1e-6)
    assert np.all(np.abs(np.diff(h["pos"], axis=0)) <= DT * U_MAX + 1e-6)
    # The isolated agent with a far goal saturates the box in both axes.
    np.testing.assert_allclose(h["u"][:, 0], np.full((20, 2), U_MAX), atol=1e-5)
    np.testing.assert_allclose(h["pos"][-1, 0], FREE.starts[0] + 20 * DT * U_MAX, atol=1e-5)


def test_reward_is_progress_toward_goal(free_run):
    _, h = free_run
    assert np.all(h["feasible"])
    for t in range(20):
        active = ~h["reached"][t]
        expected = np.where(active, nav_reward(h["pos"][t], FREE.goals, h["u"][t]), 0.0)
        np.testing.assert_allclose(h["reward"][t], expected, atol=1e-5)
    # Moving toward the goal earns a positive reward; the isolated agent earns
    # (d - p)/||d - p|| . (u_max, u_max), at most sqrt(2) u_max.
    assert np.all(h["reward"][:, 0] > 0.6)
    assert np.all(h["reward"][:, 0] <= np.sqrt(2) * U_MAX + 1e-6)


def test_reward_sign_moving_away_is_negative(jit_step):
    # Agent 0 is pushed away from its goal by a neighbour rushing at it: the nav reward
    # is then negative, as (d - p)/||d - p|| . u must be (the paper's p - d is a slip).
    scen = make_scenario(starts=[[0.0, 0.0], [-0.6, 0.0], [5.0, 5.0]],
                         goals=[[-3.0, 0.0], [-3.0, -1.0], [5.0, 4.0]],
                         obstacles=[[-5.0, 5.0], [5.0, -5.0]])
    params = make_params(scen)
    state = env.reset(jax.random.PRNGKey(0), params)
    # Agent 1 moves toward agent 0 at 0.5 m/s: agent 0's CBF row forces u_x >= ~0.5 - ...
    state = state.replace(velocities=state.velocities.at[1].set(jnp.array([0.5, 0.0])))
    theta = jnp.full((N_AGENTS, 4), jnp.array([0.1, 0.1, 1.0, 1.0]))
    new, reward, _, info = jit_step(state, theta, params)
    u = np.asarray(info["controls"])
    assert bool(info["feasible"][0]) and u[0, 0] > 0  # pushed away from its goal (at -x)
    expected = nav_reward(np.asarray(state.positions[:1]), scen.goals[:1], u[:1])
    assert expected[0] < 0
    np.testing.assert_allclose(float(reward[0]), expected[0], atol=1e-6)


def infeasible_state(params):
    """Agent 1 is 0.02 m from contact and rushes at agent 0 at 100 m/s: agent 0's CBF row
    demands u_x <= -99.98, outside the box, so its QP is infeasible."""
    state = env.reset(jax.random.PRNGKey(0), params)
    return state.replace(velocities=state.velocities.at[1].set(jnp.array([-100.0, 0.0])))


INFEASIBLE_SCEN = make_scenario(starts=[[0.0, 0.0], [0.32, 0.0], [5.0, 5.0]],
                                goals=[[-2.0, 1.0], [2.0, 0.0], [5.0, 4.0]],
                                obstacles=[[-5.0, 5.0], [5.0, -5.0]])


@pytest.mark.parametrize("beta", [1.0, 2.5])
def test_infeasible_step_costs_beta_and_agent_stays(jit_step, beta):
    params = make_params(INFEASIBLE_SCEN, beta=beta)
    state = infeasible_state(params)
    theta = jnp.full((N_AGENTS, 4), jnp.array([0.1, 0.1, 1.0, 1.0]))
    new, reward, _, info = jit_step(state, theta, params)
    feasible = np.asarray(info["feasible"])
    assert not feasible[0] and feasible[1] and feasible[2]
    u = np.asarray(info["controls"])
    np.testing.assert_array_equal(u[0], 0.0)
    np.testing.assert_array_equal(new.positions[0], state.positions[0])
    nav = nav_reward(np.asarray(state.positions), INFEASIBLE_SCEN.goals, u)
    expected = nav - beta * ~feasible
    np.testing.assert_allclose(np.asarray(reward), expected, atol=1e-6)
    assert float(reward[0]) == -beta


def test_reached_agent_stays_put_with_zero_reward(jit_step, jit_reset):
    # Agent 0 starts on its goal; agent 2 starts near its goal and reaches it mid-episode.
    scen = make_scenario(starts=[[0.0, 0.0], [3.0, -1.0], [-3.0, 0.0]],
                         goals=[[0.0, 0.0], [3.0, 1.0], [-3.0, 0.25]],
                         obstacles=[[0.0, 3.0], [0.0, -3.0]], max_steps=500)
    params = make_params(scen)
    state = jit_reset(jax.random.PRNGKey(0), params)
    assert np.asarray(state.reached).tolist() == [True, False, False]
    _, h = run(jit_step, state, params, 150)
    assert np.all(h["reached"][:, 0])
    np.testing.assert_array_equal(h["pos"][:, 0], np.broadcast_to(scen.starts[0], (151, 2)))
    np.testing.assert_array_equal(h["u"][:, 0], 0.0)
    np.testing.assert_array_equal(h["reward"][:, 0], 0.0)
    # Agent 2 reaches, then stays put with zero reward while agent 1 keeps moving.
    dist2 = np.linalg.norm(h["pos"][:, 2] - scen.goals[2], axis=-1)
    t_reach = int(np.argmax(h["reached"][:, 2]))
    assert 0 < t_reach < 140, "agent 2 should reach its goal within the run"
    assert dist2[t_reach] <= 0.1 + 1e-6 and dist2[t_reach - 1] > 0.1
    assert np.all(h["reached"][t_reach:, 2])  # sticky
    after = h["pos"][t_reach:, 2]
    np.testing.assert_array_equal(after, np.broadcast_to(after[0], after.shape))
    np.testing.assert_array_equal(h["reward"][t_reach:, 2], 0.0)
    assert np.all(h["reward"][: t_reach, 2] > 0)
    assert np.all(np.linalg.norm(np.diff(h["pos"][t_reach:, 1], axis=0), axis=-1) > 1e-3)


def test_done_when_all_reached(jit_step, jit_reset):
    # Three agents 0.16 m from their goals, far apart: they all reach, at different times.
    scen = make_scenario(starts=[[-3.0, 0.0], [0.0, 0.0], [3.0, 0.0]],
                         goals=[[-3.0, 0.16], [0.13, 0.0], [3.0, -0.2]],
                         obstacles=[[0.0, 4.0], [0.0, -4.0]], max_steps=500)
    params = make_params(scen)
    state = jit_reset(jax.random.PRNGKey(0), params)
    assert not bool(state.done)
    _, h = run(jit_step, state, params, 200)
    all_in = h["reached"][1:].all(axis=1)
    np.testing.assert_array_equal(h["done"], all_in)
    assert all_in[-1], "every agent should reach within 200 steps"
    first = int(np.argmax(all_in))
    assert not h["reached"][first].all()  # the last agent reached at step `first`


def test_done_at_max_steps(jit_step, jit_reset):
    params = make_params(FREE).replace(max_steps=jnp.int32(7))
    state = jit_reset(jax.random.PRNGKey(0), params)
    state, h = run(jit_step, state, params, 7)
    assert h["done"].tolist() == [False] * 6 + [True]
    assert not h["reached"][-1].all()
    assert int(state.t) == 7


# ---------------------------------------------------------------------------------------
# reset
# ---------------------------------------------------------------------------------------

PERTURBED = make_scenario(
    starts=[[-1.0, -1.0], [1.0, -1.2], [0.0, 1.5]],
    goals=[[1.2, 1.0], [-1.0, 1.2], [0.0, -1.5]],
    obstacles=[[0.0, 0.0], [2.0, 1.5]],
    perturb=0.2, obstacle_perturb=0.1, shift=0.3,
)

# Starts 0.02 m from contact: many perturbed draws overlap and must be rejected.
CROWDED = make_scenario(
    starts=[[0.0, 0.0], [0.32, 0.0], [0.64, 0.0]],
    goals=[[0.0, 2.0], [0.32, 2.0], [0.64, 2.0]],
    obstacles=[[0.0, -0.67], [0.64, 2.67]],
    perturb=0.08, obstacle_perturb=0.05, shift=0.5,
)


def layout(state):
    return tuple(np.asarray(x, np.float64) for x in (state.starts, state.goals, state.obstacles))


def test_reset_same_key_same_state(jit_reset):
    params = make_params(PERTURBED)
    a = jit_reset(jax.random.PRNGKey(3), params)
    b = jit_reset(jax.random.PRNGKey(3), params)
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True):
        np.testing.assert_array_equal(x, y)
    c = jit_reset(jax.random.PRNGKey(4), params)
    assert not np.array_equal(a.starts, c.starts)
    assert not np.array_equal(a.obstacles, c.obstacles)


def test_reset_state_is_consistent(jit_reset):
    params = make_params(PERTURBED)
    s = jit_reset(jax.random.PRNGKey(5), params)
    np.testing.assert_array_equal(s.positions, s.starts)
    np.testing.assert_array_equal(s.velocities, 0.0)
    assert int(s.t) == 0 and not bool(s.done)
    assert not np.any(s.reached)


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**31 - 1))
def test_reset_perturbation_bounded(jit_reset, seed):
    params = make_params(PERTURBED)
    starts, goals, obstacles = layout(jit_reset(jax.random.PRNGKey(seed), params))
    tol = 1e-5
    p, po, sh = PERTURBED.perturb, PERTURBED.obstacle_perturb, PERTURBED.shift
    assert np.all(np.abs(starts - PERTURBED.starts) <= p + sh + tol)
    assert np.all(np.abs(goals - PERTURBED.goals) <= p + sh + tol)
    assert np.all(np.abs(obstacles - PERTURBED.obstacles) <= po + sh + tol)
    # The common shift cancels in differences: two starts move apart by <= 2 perturb.
    d = starts - PERTURBED.starts
    assert np.all(np.abs(d[:, None] - d[None]) <= 2 * p + tol)


def test_reset_shift_only_moves_everything_together(jit_reset):
    scen = make_scenario(starts=PERTURBED.starts, goals=PERTURBED.goals,
                         obstacles=PERTURBED.obstacles, shift=0.5)
    params = make_params(scen)
    seen = []
    for seed in range(5):
        starts, goals, obstacles = layout(jit_reset(jax.random.PRNGKey(seed), params))
        d = np.concatenate([starts - scen.starts, goals - scen.goals,
                            obstacles - scen.obstacles])
        np.testing.assert_allclose(d, np.broadcast_to(d[0], d.shape), atol=1e-6)
        assert np.all(np.abs(d[0]) <= 0.5 + 1e-6)
        seen.append(d[0])
    assert np.linalg.norm(seen[0] - seen[1]) > 1e-3


def overlaps(points, radii, others=None, other_radii=None):
    """Any pair closer than the sum of radii (float64, plain loops)."""
    n = len(points)
    if others is None:
        pairs = [(i, j) for i in range(n) for j in range(i)]
        return any(np.linalg.norm(points[i] - points[j]) < radii[i] + radii[j] - 1e-6
                   for i, j in pairs)
    return any(np.linalg.norm(points[i] - others[k]) < radii[i] + other_radii[k] - 1e-6
               for i in range(n) for k in range(len(others)))


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**31 - 1))
def test_reset_never_overlaps(jit_reset, seed):
    params = make_params(CROWDED)
    starts, goals, obstacles = layout(jit_reset(jax.random.PRNGKey(seed), params))
    r = CROWDED.agent_radii
    ro = CROWDED.obstacle_radii
    for pts in (starts, goals):
        assert not overlaps(pts, r)
        assert not overlaps(pts, r, obstacles, ro)


def test_reset_crowded_draws_are_rejected_not_all_base(jit_reset):
    # Rejection, not mere fallback: some seeds still give a perturbed (clear) layout,
    # while an independent check shows that raw draws of this layout often overlap.
    params = make_params(CROWDED)
    perturbed = 0
    for seed in range(10):
        starts, _, _ = layout(jit_reset(jax.random.PRNGKey(seed), params))
        perturbed += not np.allclose(starts, CROWDED.starts)
    assert perturbed >= 2
    rng = np.random.default_rng(0)
    raw = CROWDED.starts + rng.uniform(-CROWDED.perturb, CROWDED.perturb, (200, 3, 2))
    frac_overlapping = np.mean([overlaps(s, CROWDED.agent_radii) for s in raw])
    assert frac_overlapping > 0.2


# ---------------------------------------------------------------------------------------
# padding
# ---------------------------------------------------------------------------------------

# 2 agents, 1 obstacle, interacting: a head-on swap past an obstacle.
SMALL = make_scenario(starts=[[-1.5, 0.1], [1.5, -0.1]], goals=[[1.5, 0.0], [-1.5, 0.0]],
                      obstacles=[[0.0, 0.9]], max_steps=500)


def test_padding_leaves_real_agents_unchanged(jit_step, jit_reset):
    unpadded = make_params(SMALL, pad=False)
    padded = make_params(SMALL)  # to N_AGENTS, N_OBSTACLES
    assert (unpadded.num_agents, unpadded.num_obstacles) == (2, 1)
    assert (padded.num_agents, padded.num_obstacles) == (N_AGENTS, N_OBSTACLES)
    key = jax.random.PRNGKey(0)
    s_u = jit_reset(key, unpadded)
    s_p = jit_reset(key, padded)
    _, h_u = run(jit_step, s_u, unpadded, 20, theta=jnp.ones((2, 4)))
    _, h_p = run(jit_step, s_p, padded, 20)
    assert np.abs(h_u["u"]).max() > 0.1
    np.testing.assert_allclose(h_p["pos"][:, :2], h_u["pos"], atol=1e-6)
    np.testing.assert_allclose(h_p["u"][:, :2], h_u["u"], atol=1e-6)
    np.testing.assert_allclose(h_p["reward"][:, :2], h_u["reward"], atol=1e-6)
    # The padding agent never moves, counts as reached, earns nothing.
    pad_start = np.asarray(padded.starts[2])
    np.testing.assert_array_equal(h_p["pos"][:, 2], np.broadcast_to(pad_start, (21, 2)))
    assert np.all(h_p["reached"][:, 2])
    np.testing.assert_array_equal(h_p["reward"][:, 2], 0.0)
    np.testing.assert_array_equal(h_p["done"], h_u["done"])


def test_padding_agents_never_move_in_reset(jit_reset):
    scen = make_scenario(starts=PERTURBED.starts[:2], goals=PERTURBED.goals[:2],
                         obstacles=PERTURBED.obstacles[:1], perturb=0.2,
                         obstacle_perturb=0.1, shift=0.3)
    params = make_params(scen)
    for seed in range(3):
        s = jit_reset(jax.random.PRNGKey(seed), params)
        np.testing.assert_array_equal(s.starts[2], params.starts[2])
        np.testing.assert_array_equal(s.goals[2], params.goals[2])
        np.testing.assert_array_equal(s.obstacles[1], params.obstacles[1])
        assert bool(s.reached[2])


def test_padding_keeps_seeded_perturbation(jit_reset):
    scen = make_scenario(starts=PERTURBED.starts[:2], goals=PERTURBED.goals[:2],
                         obstacles=PERTURBED.obstacles[:1], perturb=0.2,
                         obstacle_perturb=0.1, shift=0.3)
    unpadded = make_params(scen, pad=False)
    padded = make_params(scen)
    # The same seed gives the same perturbed layout whatever the padded size.
    for seed in range(3):
        key = jax.random.PRNGKey(seed)
        a = jit_reset(key, unpadded)
        b = jit_reset(key, padded)
        assert not np.allclose(a.starts, scen.starts)  # really perturbed
        np.testing.assert_array_equal(b.starts[:2], a.starts)
        np.testing.assert_array_equal(b.goals[:2], a.goals)
        np.testing.assert_array_equal(b.obstacles[:1], a.obstacles)


def test_padding_size_checks():
    with pytest.raises(ValueError):
        env.make_env_params(FREE, num_agents=2)
    p = env.make_env_params(SMALL, num_agents=4, num_obstacles=3)
    assert p.agent_mask.tolist() == [True, True, False, False]
    assert p.obstacle_mask.tolist() == [True, False, False]
    assert p.starts.shape == (4, 2) and p.obstacles.shape == (3, 2)


# The collision-penalty shaping (off by default): computed here from the distances.
OVERLAP_SCEN = make_scenario(starts=[[0.0, 0.0], [0.5, 0.0], [3.0, 3.0]],
                             goals=[[-2.0, 0.0], [2.5, 0.0], [3.0, 1.0]],
                             obstacles=[[3.0, 1.8], [-5.0, -5.0]])


def overlapping_state(params):
    # Agents 0 and 1 overlap each other (0.25 < 0.3), agent 2 overlaps obstacle 0
    # (0.63 < 0.65); placed by hand, since scenarios refuse overlapping starts.
    from conftest import make_state

    return make_state(params, [[0.0, 0.0], [0.25, 0.0], [3.0, 2.43]], OVERLAP_SCEN.goals,
                      OVERLAP_SCEN.obstacles)


@pytest.mark.parametrize("penalty", [0.0, 1.0, 3.0])
def test_collision_penalty_is_charged_to_overlapping_agents(jit_step, penalty):
    params = make_params(OVERLAP_SCEN, collision_penalty=penalty)
    state = overlapping_state(params)
    theta = jnp.full((N_AGENTS, 4), 10.0).at[:, 2:].set(1.0)
    new, reward, _, info = jit_step(state, theta, params)
    pos = np.asarray(new.positions, np.float64)
    d01 = np.linalg.norm(pos[0] - pos[1])
    d2o = np.linalg.norm(pos[2] - np.asarray(OVERLAP_SCEN.obstacles[0]))
    expected_hit = np.array([d01 < 0.3, d01 < 0.3, d2o < 0.65])
    np.testing.assert_array_equal(np.asarray(info["collided"]), expected_hit)
    assert expected_hit.any()
    u = np.asarray(info["controls"])
    nav = nav_reward(np.asarray(state.positions), OVERLAP_SCEN.goals, u)
    expected = nav - ~np.asarray(info["feasible"]) - penalty * expected_hit
    np.testing.assert_allclose(np.asarray(reward), expected, atol=1e-5)


def test_padding_never_collides(jit_step):
    scen = make_scenario(starts=[[0.0, 0.0]], goals=[[1.0, 0.0]])
    params = make_params(scen, collision_penalty=1.0)
    state = env.reset(jax.random.PRNGKey(0), params)
    _, reward, _, info = jit_step(state, ONES, params)
    assert not np.asarray(info["collided"]).any()
    np.testing.assert_array_equal(np.asarray(reward)[1:], 0.0)
