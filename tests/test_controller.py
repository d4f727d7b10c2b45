"""Tests of jcbf.model.controller: decentralisation, invariances, idle and infeasible agents.

Each property runs with the reference solver (jaxopt BoxOSQP) and with the exact solver.
"""

from __future__ import annotations

import functools
import math

import jax.numpy as jnp
import numpy as np
import pytest
from conftest import N_AGENTS, N_OBSTACLES, make_params, make_scenario, make_state
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from jcbf.model import qp

SIGMA = 2.0
R_AGENT, R_OBS = 0.15, 0.5
SOLVERS = ("osqp", "exact")
OUTPUT_KEYS = ("q", "a", "b", "mask", "u", "status", "delta")


@functools.cache
def params_for(solver: str):
    scen = make_scenario(starts=[[-1.0, -1.0], [1.0, -1.2], [0.0, 1.5]],
                         goals=[[1.2, 1.0], [-1.0, 1.2], [0.0, -1.5]],
                         obstacles=[[0.0, 0.0], [2.0, 1.5]])
    return make_params(scen, solver)


def evaluate(jit_controller, solver, positions, goals, obstacles, velocities, theta,
             reached=None):
    params = params_for(solver)
    state = make_state(params, positions, goals, obstacles, velocities, reached)
    out = jit_controller(state, jnp.asarray(np.asarray(theta, np.float32)), params)
    return {k: np.asarray(v) for k, v in out.items()}


def polar(origin, r, angle):
    return [origin[0] + r * math.cos(angle), origin[1] + r * math.sin(angle)]


unit = st.floats(0.0, 1.0)
angle = st.floats(0.0, 2 * math.pi)
coord = st.floats(-4.0, 4.0)
point = st.tuples(coord, coord)
velocity = st.tuples(st.floats(-0.5, 0.5), st.floats(-0.5, 0.5))
theta_row = st.tuples(st.floats(0.1, 10.0), st.floats(0.1, 10.0), st.floats(1.0, 2.0),
                      st.floats(1.0, 2.0))
FAR = dict(agent=st.tuples(st.floats(2.05, 6.0), angle),  # centre distance from agent 0
           obstacle=st.tuples(st.floats(2.05, 6.0), angle))  # surface distance


def senses(p, q, radius=0.0):
    """Agent at p senses the thing at q of the given radius (float64, margin-free)."""
    return math.dist(p, q) - radius <= SIGMA


# Decentralisation is a property of the rows each agent builds; the exact solver's run is
# in make test, BoxOSQP's (the reference, which solves the same rows) in make test-slow.
@pytest.mark.parametrize("solver", [pytest.param(s, marks=pytest.mark.slow) if s == "osqp"
                                    else s for s in SOLVERS])
@settings(max_examples=12, deadline=None)
@given(p0=st.tuples(st.floats(-1, 1), st.floats(-1, 1)),
       near_agent=st.tuples(st.floats(0.4, 1.9), angle),
       near_obstacle=st.tuples(st.floats(0.05, 1.8), angle),
       far_a=st.tuples(FAR["agent"], FAR["obstacle"], point, velocity, theta_row,
                       st.booleans()),
       far_b=st.tuples(FAR["agent"], FAR["obstacle"], point, velocity, theta_row,
                       st.booleans()),
       goals=st.lists(point, min_size=2, max_size=2),
       velocities=st.lists(velocity, min_size=2, max_size=2),
       thetas=st.lists(theta_row, min_size=2, max_size=2))
def test_decentralisation_exact(jit_controller, solver, p0, near_agent, near_obstacle,
                                far_a, far_b, goals, velocities, thetas):
    """Moving agent 2 and obstacle 1 (with their velocity, goal, CBF parameters and
    reached flag) between two places outside agent 0's range changes nothing agent 0
    computes, bit for bit; likewise for agent 1 when both places are outside its range."""
    p1 = polar(p0, *near_agent)
    o0 = polar(p0, R_AGENT + R_OBS + near_obstacle[0], near_obstacle[1])

    def world(far):
        (r2, a2), (s1, b1), goal2, vel2, theta2, reached2 = far
        p2 = polar(p0, r2, a2)
        o1 = polar(p0, R_OBS + s1, b1)
        out = evaluate(jit_controller, solver, [p0, p1, p2], [*goals, goal2], [o0, o1],
                       [*velocities, vel2], [*thetas, theta2], [False, False, reached2])
        return out, p2, o1

    out_a, p2a, o1a = world(far_a)
    out_b, p2b, o1b = world(far_b)
    assert np.all(out_a["mask"][0, 1:1 + N_AGENTS] == [False, True, False])
    assert np.all(out_a["mask"][0, 1 + N_AGENTS:1 + N_AGENTS + N_OBSTACLES] == [True, False])
    for key in OUTPUT_KEYS:
        np.testing.assert_array_equal(out_a[key][0], out_b[key][0], err_msg=key)
    # Agent 1, where neither placement of agent 2 / obstacle 1 is within its range
    # (kept 1e-3 off the boundary so float32 rounding cannot flip the neighbourhood).
    clear = lambda p2, o1: (math.dist(p1, p2) > SIGMA + 1e-3
                            and math.dist(p1, o1) - R_OBS > SIGMA + 1e-3)
    if clear(p2a, o1a) and clear(p2b, o1b):
        for key in OUTPUT_KEYS:
            np.testing.assert_array_equal(out_a[key][1], out_b[key][1], err_msg=key)


@pytest.mark.parametrize("solver", SOLVERS)
def test_moving_a_neighbour_does_change_things(jit_controller, solver):
    # Sanity of the test above: the same move *into* range does change agent 0's QP/u.
    base = dict(goals=[[3.0, 0.0], [0.0, 3.0], [-3.0, 3.0]],
                obstacles=[[0.0, -1.0], [5.0, 5.0]], velocities=np.zeros((3, 2)),
                theta=np.ones((3, 4)))
    far = evaluate(jit_controller, solver, [[0, 0], [0.0, 1.0], [4.0, 0.0]], **base)
    near = evaluate(jit_controller, solver, [[0, 0], [0.0, 1.0], [0.4, 0.0]], **base)
    assert not np.array_equal(far["a"][0], near["a"][0])
    assert not np.allclose(far["u"][0], near["u"][0], atol=1e-3)


def random_state(draw_positions, obstacles, goals, velocities, thetas):
    pos = [tuple(p) for p in draw_positions]
    for i in range(N_AGENTS):
        for j in range(i):
            d = math.dist(pos[i], pos[j])
            assume(d > 2 * R_AGENT + 0.02 and abs(d - SIGMA) > 1e-3)
        for o in obstacles:
            d = math.dist(pos[i], o)
            assume(d > R_AGENT + R_OBS + 0.02 and abs(d - R_OBS - SIGMA) > 1e-3)
    return dict(positions=pos, goals=goals, obstacles=obstacles, velocities=velocities,
                theta=thetas)


state_args = dict(
    positions=st.lists(st.tuples(st.floats(-2, 2), st.floats(-2, 2)), min_size=3, max_size=3),
    obstacles=st.lists(st.tuples(st.floats(-2.5, 2.5), st.floats(-2.5, 2.5)),
                       min_size=2, max_size=2),
    goals=st.lists(point, min_size=3, max_size=3),
    velocities=st.lists(velocity, min_size=3, max_size=3),
    thetas=st.lists(theta_row, min_size=3, max_size=3),
)


def assert_same_answers(solver, status_a, status_b, u_a, u_b):
    """Equal statuses and controls. An iterative solver (osqp) may stop short on one of
    two equivalent problems whose rounding differs, so there an UNCONVERGED on one side
    is allowed; a solved/infeasible disagreement never is."""
    status_a, status_b = np.asarray(status_a), np.asarray(status_b)
    if solver == "osqp":
        answered = (status_a != qp.UNCONVERGED) & (status_b != qp.UNCONVERGED)
    else:
        answered = np.ones(status_a.shape, bool)
    np.testing.assert_array_equal(status_a[answered], status_b[answered])
    both = answered & (status_a == qp.SOLVED)
    np.testing.assert_allclose(np.asarray(u_b)[both], np.asarray(u_a)[both], atol=1e-4)


@pytest.mark.parametrize("solver", SOLVERS)
@settings(max_examples=15, deadline=None)
@given(shift=st.tuples(st.floats(-5, 5), st.floats(-5, 5)), **state_args)
def test_translation_invariance(jit_controller, solver, shift, positions, obstacles, goals,
                                velocities, thetas):
    s = random_state(positions, obstacles, goals, velocities, thetas)
    moved = dict(s)
    c = np.asarray(shift)
    for key in ("positions", "goals", "obstacles"):
        moved[key] = np.asarray(s[key], float) + c
    out = evaluate(jit_controller, solver, **s)
    out_t = evaluate(jit_controller, solver, **moved)
    np.testing.assert_array_equal(out["mask"], out_t["mask"])
    assert_same_answers(solver, out["status"], out_t["status"], out["u"], out_t["u"])


@pytest.mark.parametrize("solver", SOLVERS)
@settings(max_examples=15, deadline=None)
@given(perm=st.permutations(range(N_AGENTS)), **state_args)
def test_permutation_equivariance(jit_controller, solver, perm, positions, obstacles, goals,
                                  velocities, thetas):
    s = random_state(positions, obstacles, goals, velocities, thetas)
    perm = list(perm)
    permuted = dict(s)
    for key in ("positions", "goals", "velocities", "theta"):
        permuted[key] = np.asarray(s[key], float)[perm]
    out = evaluate(jit_controller, solver, **s)
    out_p = evaluate(jit_controller, solver, **permuted)
    assert_same_answers(solver, out["status"][perm], out_p["status"], out["u"][perm],
                        out_p["u"])


@pytest.mark.parametrize("solver", SOLVERS)
def test_reached_and_padding_agents_idle(jit_controller, solver):
    # 2 real agents + 1 real obstacle, padded to the canonical 3 agents / 2 obstacles.
    scen = make_scenario(starts=[[0.0, 0.0], [0.6, 0.0]], goals=[[2.0, 2.0], [0.6, 0.0]],
                         obstacles=[[0.0, -1.0]])
    params = make_params(scen, solver)
    assert params.agent_mask.tolist() == [True, True, False]
    pad_agent, pad_obstacle = np.asarray(params.starts[2]), np.asarray(params.obstacles[1])

    def controls(pad_pos, pad_vel, pad_obs):
        state = make_state(params, [[0.0, 0.0], [0.6, 0.0], pad_pos],
                           [[2.0, 2.0], [0.6, 0.0], pad_pos], [[0.0, -1.0], pad_obs],
                           velocities=[[0.0, 0.0], [0.0, 0.0], pad_vel],
                           reached=[False, True, True])
        out = jit_controller(state, jnp.ones((3, 4)), params)
        return {k: np.asarray(v) for k, v in out.items()}

    out = controls(pad_agent, [0.0, 0.0], pad_obstacle)
    # Reached agent 1 and padding agent 2: u = 0, delta = 0, status SOLVED.
    np.testing.assert_array_equal(out["u"][1:], 0.0)
    np.testing.assert_array_equal(out["delta"][1:], 0.0)
    np.testing.assert_array_equal(out["status"], qp.SOLVED)
    assert np.abs(out["u"][0]).max() > 0.1
    # The reached agent is still a body agent 0 must avoid; padding is nobody.
    assert out["mask"][0, 1:1 + N_AGENTS].tolist() == [False, True, False]
    assert out["mask"][0, 1 + N_AGENTS:1 + N_AGENTS + N_OBSTACLES].tolist() == [True, False]
    assert not out["mask"][2, 1:1 + N_AGENTS + N_OBSTACLES].any()  # padding senses nobody
    # Even dragged right next to agent 0 and rushing at it, padding changes nothing.
    out_near = controls([0.0, 0.35], [0.0, -50.0], [0.3, 0.6])
    for key in OUTPUT_KEYS:
        np.testing.assert_array_equal(out_near[key][0], out[key][0], err_msg=key)


@pytest.mark.parametrize("solver", SOLVERS)
def test_infeasible_agent_gets_zero(jit_controller, solver):
    # Agent 1 is 0.02 m from contact and rushes at agent 0 at 100 m/s: agent 0 would need
    # u_x <= -99.98, outside the box. Agent 1 and 2 are fine.
    out = evaluate(jit_controller, solver, [[0.0, 0.0], [0.32, 0.0], [5.0, 5.0]],
                   [[-2.0, 1.0], [2.0, 0.0], [5.0, 4.0]], [[-5.0, 5.0], [5.0, -5.0]],
                   [[0.0, 0.0], [-100.0, 0.0], [0.0, 0.0]], np.full((3, 4), [0.1, 0.1, 1, 1]))
    assert out["status"].tolist() == [qp.INFEASIBLE, qp.SOLVED, qp.SOLVED]
    np.testing.assert_array_equal(out["u"][0], 0.0)
    assert out["delta"][0] == 0.0
    assert np.abs(out["u"][1:]).max() > 0.1
