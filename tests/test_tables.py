"""Tests of the capped QP (jcbf.model.tables, controller, env) and of team_rollout.

Truth comes from outside the code under test: hand-built layouts whose neighbour ranks
are known, CBF rows evaluated by hand, the all-rows controller (DESIGN 1) and the dense
all-pairs collision check.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jcbf.config import ControllerConfig, PerceptionConfig, PolicyConfig
from jcbf.model import controller, env, qp
from jcbf.model.tables import TableSpec, collision_check_complete, step_tables
from jcbf.policies import FixedCBF, OnlineCBF, init
from jcbf.rollout.scan import rollout
from jcbf.rollout.step import env_tables
from jcbf.rollout.team import team_metrics, team_rollout
from jcbf.scenarios import Scenario, get_scenario, random_scenario

THETA = jnp.array([1.0, 1.0, 1.5, 1.5])


def layout(starts, goals, obstacles=(), radius=0.15):
    starts, goals = np.asarray(starts, float), np.asarray(goals, float)
    obstacles = np.asarray(obstacles, float).reshape(-1, 2)
    return Scenario(name="hand", starts=starts, goals=goals, obstacles=obstacles,
                    agent_radii=np.full(len(starts), radius),
                    obstacle_radii=np.full(len(obstacles), 0.3), max_steps=50)


def capped(scenario, k_a, k_o, backend="dense", **config):
    return env.make_env_params(scenario, ControllerConfig(
        qp_agent_rows=k_a, qp_obstacle_rows=k_o, neighbour_backend=backend, **config))


_reset = jax.jit(env.reset)  # op by op, a first reset costs ~2.5 s of per-op compiles


def state_of(params, velocities=None):
    state = _reset(jax.random.PRNGKey(0), params)
    if velocities is not None:
        state = state.replace(velocities=jnp.asarray(velocities, jnp.float32))
    return state


# One jitted function for every call (a lambda per call would trace and lower again):
# it compiles once per params' static layout (the table sizes) and shapes.
_controls = jax.jit(lambda s, t, p: controller.clf_cbf_controls(s, t, p, None,
                                                                 env_tables(s, p)))


def controls(params, state, theta=THETA):
    """The controls of `state`, with the step's tables when params are capped (what
    jcbf.rollout.step.policy_step passes)."""
    return _controls(state, jnp.broadcast_to(theta, (params.num_agents, 4)), params)


# Agent 0 at the origin heading east; neighbours at 0.5 (north), 0.7 (north-east) and
# 1.5 m (east, within sigma = 2 but beyond the 2nd), and agent 4 far away.
RANKED = layout(starts=[[0.0, 0.0], [0.0, 0.5], [0.5, 0.5], [1.5, 0.0], [6.0, 0.0]],
                goals=[[3.0, 0.0], [0.0, 3.0], [3.0, 3.0], [4.0, 0.0], [6.0, 3.0]])


def test_a_cap_that_covers_everyone_is_no_cap_bit_for_bit():
    scenario = get_scenario("cross_dense")
    n, m = scenario.num_agents, scenario.num_obstacles
    base = env.make_env_params(scenario)
    covering = capped(scenario, n - 1, m)
    assert covering.tables is None
    policy = FixedCBF(THETA)
    run = jax.jit(lambda k, p: rollout(k, p, policy, 120))
    for seed in range(2):
        a, b = run(jax.random.PRNGKey(seed), base), run(jax.random.PRNGKey(seed), covering)
        for field in ("positions", "controls", "status", "reached"):
            np.testing.assert_array_equal(getattr(a, field), getattr(b, field))


def test_capped_rows_equal_all_rows_when_nothing_is_dropped():
    """The capped path itself (forced, K_a = N - 1): the same real rows, bit for bit, and
    the same controls (to float32 rounding of a differently fused program)."""
    scenario = get_scenario("cross_dense")
    n, m = scenario.num_agents, scenario.num_obstacles
    base = env.make_env_params(scenario)
    forced = base.replace(tables=TableSpec(agent_rows=n - 1, obstacle_rows=m))
    state = _reset(jax.random.PRNGKey(3), base)
    theta = jnp.broadcast_to(THETA, (n, 4))
    problems = jax.jit(lambda s, t, p: controller.agent_problems(s, t, p, None,
                                                                   env_tables(s, p)))
    all_rows, cap_rows = problems(state, theta, base), problems(state, theta, forced)
    assert cap_rows.cbf_g.shape[1] == n - 1 + m < all_rows.cbf_g.shape[1]
    for i in range(n):
        for field in ("cbf_g", "cbf_h"):
            a = np.asarray(getattr(all_rows, field)[i])[np.asarray(all_rows.cbf_mask[i])]
            b = np.asarray(getattr(cap_rows, field)[i])[np.asarray(cap_rows.cbf_mask[i])]
            np.testing.assert_array_equal(a, b)
    a, b = controls(base, state), controls(forced, state)
    np.testing.assert_allclose(a.u, b.u, atol=1e-6)
    assert not np.any(b.truncated) and not np.any(b.uncertified)
    run = jax.jit(lambda k, p: rollout(k, p, FixedCBF(THETA), 20))
    np.testing.assert_allclose(run(jax.random.PRNGKey(3), base).positions,
                               run(jax.random.PRNGKey(3), forced).positions, atol=1e-4)


# The cells backend gives the dense backend's tables (tests/test_neighbours.py,
# test_backends_agree_with_each_other_and_with_graph), so its run is in make test-slow.
@pytest.mark.parametrize("backend", ["dense", pytest.param("cells", marks=pytest.mark.slow)])
def test_capped_decentralisation(backend):
    """With K_a = 2, agent 0 keeps agents 1 and 2: moving agent 3 (inside sigma, beyond
    the 2nd) or agent 4 (outside sigma) changes nothing of agent 0's control or of the
    policy's output for it; moving agent 2 does."""
    params = capped(RANKED, 2, 1, backend)
    assert params.tables is not None
    net = init(jax.random.PRNGKey(1), params, PolicyConfig(hidden=8))
    policy = OnlineCBF(net, params, PolicyConfig(hidden=8))
    base = state_of(params)

    @jax.jit  # one program for the four states (run op by op, the GNN costs ~10 s)
    def agent0(state):
        tables = step_tables(state, params)
        theta = policy(jax.random.PRNGKey(0), state, tables=tables)
        return controls(params, state, theta[0]).u[0], theta[0], tables

    u0, theta0, tables = agent0(base)
    assert bool(tables.agents.truncated[0]) and int(tables.agents.count[0]) == 3
    np.testing.assert_array_equal(np.sort(np.asarray(tables.agents.idx[0])), [1, 2])
    for moved, to in ((3, [1.6, -0.1]), (4, [7.0, 1.0])):
        state = base.replace(positions=base.positions.at[moved].set(jnp.array(to)))
        u, theta, _ = agent0(state)
        np.testing.assert_array_equal(u, u0)
        np.testing.assert_array_equal(theta, theta0)
    state = base.replace(positions=base.positions.at[2].set(jnp.array([0.45, 0.4])))
    u, theta, _ = agent0(state)
    assert not np.array_equal(np.asarray(theta), np.asarray(theta0))


def _certificate_layout():
    """Agent 0 at the origin, goal 3 m west. Agent 1 (0.45 m north, the nearest) is
    kept with K_a = 1; agent 2 is 0.6 m west, coming east at 0.5 m/s, and dropped."""
    scenario = layout(starts=[[0.0, 0.0], [0.0, 0.45], [-0.6, 0.0]],
                      goals=[[-3.0, 0.0], [0.0, 3.0], [-3.0, 1.0]])
    velocities = [[0.0, 0.0], [0.0, 0.0], [0.5, 0.0]]
    return scenario, velocities


def _dropped_row_excess(state, params, u0):
    """Agent 0's row for agent 2, by hand (DESIGN 1, velocity model), as g.u - h >= 0
    when violated: 2 (p0 - p2)^T u >= 2 (p0 - p2)^T v2 - zeta_a h^eta_a."""
    p0, p2 = np.asarray(state.positions[0]), np.asarray(state.positions[2])
    v2 = np.asarray(state.velocities[2])
    h = np.sum((p0 - p2) ** 2) - 0.3**2
    rhs = 2 * (p0 - p2) @ v2 - 1.0 * h**1.5
    return rhs - 2 * (p0 - p2) @ np.asarray(u0)


def test_certificate_catches_a_violated_dropped_row():
    scenario, velocities = _certificate_layout()
    params = capped(scenario, 1, 1)
    state = state_of(params, velocities)
    out = controls(params, state)
    assert int(out.status[0]) == qp.SOLVED and bool(out.truncated[0])
    assert _dropped_row_excess(state, params, out.u[0]) > 0.1  # really violated
    assert bool(out.uncertified[0])
    # With room for both rows (K_a = 2 = N - 1, the capped path forced) the same agent
    # satisfies it, and nothing is flagged.
    forced = env.make_env_params(scenario).replace(tables=TableSpec(agent_rows=2,
                                                                    obstacle_rows=1))
    for p in (forced,):
        out = controls(p, state)
        assert _dropped_row_excess(state, p, out.u[0]) <= 1e-5
        assert not np.any(out.uncertified) and not np.any(out.truncated)


def test_certificate_stays_quiet_when_dropped_rows_hold():
    """The dropped agent 2 is moving away: its row holds at u*, so no flag."""
    scenario, _ = _certificate_layout()
    params = capped(scenario, 1, 1)
    state = state_of(params, [[0.0, 0.0], [0.0, 0.0], [-0.5, 0.0]])
    out = controls(params, state)
    assert bool(out.truncated[0])
    assert _dropped_row_excess(state, params, out.u[0]) < 0
    assert not bool(out.uncertified[0])


def test_table_collision_check_equals_all_pairs_when_complete():
    scenario = random_scenario(48, 6, 2, density=2.0, clearance=0.0)
    params = capped(scenario, 3, 2)
    rng = np.random.default_rng(0)
    state = state_of(params)
    for _ in range(3):
        moved = state.positions + jnp.asarray(rng.uniform(-0.03, 0.03, (48, 2)), jnp.float32)
        tables = step_tables(state, params)
        complete = np.asarray(collision_check_complete(params, tables))
        exact = np.asarray(env.in_collision(moved, state.obstacles, params))
        table = np.asarray(env.in_collision(moved, state.obstacles, params, tables))
        np.testing.assert_array_equal(table[complete], exact[complete])
        assert np.all(table <= exact)  # the table never invents a collision
        state = state.replace(positions=moved)


def test_team_rollout_matches_the_stored_trajectory():
    """team_rollout's counters against rollout's stored trajectory on the same episode
    (uncapped, so both run the same steps; the per-step keys differ but FixedCBF ignores
    them)."""
    scenario = get_scenario("cross_dense")
    params = env.make_env_params(scenario)
    policy = FixedCBF(THETA)
    key = jax.random.PRNGKey(5)
    traj = jax.jit(lambda k: rollout(k, params, policy, int(params.max_steps)))(key)
    summary = jax.jit(lambda k: team_rollout(k, params, policy))(key)
    t = int(traj.length)
    assert int(summary.length) == t
    np.testing.assert_array_equal(summary.reached, traj.reached[t])
    pos = np.asarray(traj.positions[1: t + 1], np.float64)
    r = np.asarray(params.agent_radii, np.float64)
    d = np.linalg.norm(pos[:, :, None] - pos[:, None, :], axis=-1) - r[:, None] - r[None]
    d[:, np.arange(len(r)), np.arange(len(r))] = np.inf
    o = np.asarray(traj.obstacles, np.float64)
    do = (np.linalg.norm(pos[:, :, None] - o[None, None], axis=-1) - r[:, None]
          - np.asarray(params.obstacle_radii)[None, None])
    least = np.minimum(d.min(axis=2), do.min(axis=2) if o.size else np.inf)  # [T, N]
    np.testing.assert_allclose(np.minimum(least.min(axis=0), summary.min_clearance),
                               summary.min_clearance, atol=1e-5)
    np.testing.assert_array_equal(summary.deep_steps, (least < -1e-3 - 1e-6).sum(axis=0))
    m = team_metrics(summary)
    assert float(m["reach_rate"]) == pytest.approx(float(np.mean(traj.reached[t])))


def test_capped_team_rollout_dense_equals_cells():
    scenario = random_scenario(64, 8, 1, goal_distance=3.0)
    policy = FixedCBF(THETA)
    out = {}
    for backend in ("dense", "cells"):
        params = capped(scenario, 4, 2, backend)
        out[backend] = jax.device_get(jax.jit(
            lambda k, p=params: team_rollout(k, p, policy, 60))(jax.random.PRNGKey(0)))
    for field in dataclasses.fields(out["dense"]):
        a, b = getattr(out["dense"], field.name), getattr(out["cells"], field.name)
        np.testing.assert_allclose(np.asarray(a, float), np.asarray(b, float), atol=1e-4,
                                   err_msg=field.name)
    assert int(out["cells"].overflow_steps) == 0
    assert int(np.sum(out["dense"].truncated_steps)) > 0  # the cap was binding


def test_unperturbed_layouts_reset_to_their_base():
    scenario = random_scenario(16, 2, 0)
    params = env.make_env_params(scenario)
    assert not params.perturbed
    state = _reset(jax.random.PRNGKey(9), params)
    np.testing.assert_array_equal(state.positions, np.asarray(scenario.starts, np.float32))
    assert env.make_env_params(get_scenario("poc")).perturbed


def test_perception_with_a_cap_is_refused():
    from jcbf.model import perception
    params = capped(RANKED, 2, 1)
    state = state_of(params)
    sensed = perception.perceive(
        jax.random.PRNGKey(0), perception.init_history(state.positions, state.velocities, 0),
        state.obstacles, perception.perception_params(PerceptionConfig()))
    with pytest.raises(ValueError, match="perception"):
        controller.clf_cbf_controls(state, jnp.broadcast_to(THETA, (5, 4)), params, sensed)


def test_covering_rows_hand_values_and_a_dense_packing():
    """The packing bound: 204 at sigma = 2 m, r = 0.15 m (floor((2.15 / 0.15)^2) - 1),
    and a hexagonal packing of touching agents (the densest there is) has fewer within
    sigma of its centre. The agent rows: twice the most neighbours at a start or goal
    (hand-counted), never above the bound; obstacles: the most one neighbourhood holds."""
    from jcbf.model.tables import covering_cell_capacity, covering_rows, packing_bound
    pitch = 0.3  # touching disks of radius 0.15
    ij = np.array([(i, j) for i in range(-10, 11) for j in range(-10, 11)], float)
    hexagonal = np.stack([pitch * (ij[:, 0] + 0.5 * ij[:, 1]),
                          pitch * np.sqrt(3) / 2 * ij[:, 1]], axis=1)
    hexagonal = hexagonal[np.argsort(np.linalg.norm(hexagonal, axis=1))]
    dense = layout(starts=hexagonal, goals=hexagonal + 40.0,
                   obstacles=[[20.0, 0.0], [21.0, 0.0], [24.5, 0.0], [40.0, 40.0]])
    assert packing_bound(dense, 2.0) == 204
    inside = np.sum(np.linalg.norm(hexagonal[1:], axis=1) <= 2.0)
    assert 150 < inside <= 204
    agents, obstacles = covering_rows(dense, 2.0)
    assert agents == 204  # twice the packing's count, capped by the bound
    # 20 and 21 share a neighbourhood, 24.5 is within 2 (2 + 0.3) = 4.6 of 20 too.
    assert obstacles == 3
    cell = np.all((hexagonal >= 0.0) & (hexagonal < 2.0), axis=1).sum()
    assert cell <= covering_cell_capacity(dense, 2.0, obstacles)
    # A line of agents 1.5 m apart: each sees its two neighbours within 2 m.
    line = np.stack([1.5 * np.arange(10.0), np.zeros(10)], axis=1)
    sparse = layout(starts=line, goals=line + [0.0, 5.0])
    assert covering_rows(sparse, 2.0) == (4, 1)


def test_large_teams_get_the_density_cap_by_default_and_all_keeps_every_row():
    import argparse
    import io

    from jcbf.cli.common import default_cap
    from jcbf.model.tables import LARGE_TEAM, covering_rows
    from jcbf.scenarios import random_scenario
    big, small = random_scenario(LARGE_TEAM + 44, 10, 0), random_scenario(LARGE_TEAM, 2, 0)
    out = io.StringIO()
    config = default_cap(ControllerConfig(), big, argparse.Namespace(qp_rows=None), out)
    rows = covering_rows(big, 2.0)
    assert (config.qp_agent_rows, config.qp_obstacle_rows) == rows
    assert config.neighbour_backend == "cells" and rows[0] < big.num_agents - 1
    assert f"{big.num_agents} agents" in out.getvalue() and "--qp-rows all" in out.getvalue()
    params = env.make_env_params(big, config)
    assert params.tables is not None and params.tables.agent_rows == rows[0]
    for scenario, given in ((small, None), (big, "all"), (big, "8,4")):
        out = io.StringIO()
        kept = default_cap(ControllerConfig(), scenario, argparse.Namespace(qp_rows=given),
                           out)
        assert kept == ControllerConfig() and out.getvalue() == ""
