"""Tests of jcbf.rollout.safety: each cause on a hand-built record, and the reciprocal model's
claim (no new agent overlaps while the QPs are solved) on closed-loop episodes."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from conftest import make_scenario

from jcbf import rollout
from jcbf.config import ControllerConfig
from jcbf.model import env
from jcbf.rollout import safety


def record(positions, controls, feasible, cbf_params, dt, obstacles=(), obstacle_radii=()):
    positions = np.asarray(positions, float)
    n = positions.shape[1]
    return {
        "positions": positions, "controls": np.asarray(controls, float),
        "feasible": np.asarray(feasible, bool),
        "cbf_params": np.broadcast_to(np.asarray(cbf_params, float),
                                      (len(controls), n, 4)),
        "reached": np.zeros(positions.shape[:2], bool),
        "goals": positions[-1], "obstacles": np.asarray(obstacles, float).reshape(-1, 2),
        "agent_radii": np.full(n, 0.15), "obstacle_radii": np.asarray(obstacle_radii, float),
        "dt": dt, "u_max": 0.5, "sigma": 2.0, "xi": 10.0, "eps": 1.0, "goal_tol": 0.1,
    }


def test_neighbour_turning_around_is_a_prediction_failure():
    # h = 0.32^2 - 0.3^2 > 0; the agents close at 1 m/s: hdot = -0.64 < -alpha = -0.0124.
    r = record([[[0.0, 0.0], [0.32, 0.0]], [[0.025, 0.0], [0.295, 0.0]]],
               [[[0.5, 0.0], [-0.5, 0.0]]], [[True, True]], [1, 1, 1, 1], dt=0.05)
    c = safety.collision_causes(r)
    assert (c["new_agent_feasible"], c["prediction"], c["discretisation"]) == (1, 1, 0)
    assert c["round_off"] == 0
    np.testing.assert_allclose(c["max_depth_agent"], 0.03, rtol=1e-9)


def test_overshooting_step_is_a_discretisation_failure():
    # hdot = 2 (-0.5)(0.25) = -0.25 >= -alpha = -10 * 0.16, but a 1 s step overshoots.
    r = record([[[0.0, 0.0], [0.5, 0.0]], [[0.25, 0.0], [0.5, 0.0]]],
               [[[0.25, 0.0], [0.0, 0.0]]], [[True, True]], [10, 10, 1, 1], dt=1.0)
    c = safety.collision_causes(r)
    assert (c["new_agent_feasible"], c["prediction"], c["discretisation"]) == (1, 0, 1)


def test_obstacle_row_violation_is_a_solver_failure_and_infeasible_steps_are_excluded():
    obstacle = dict(obstacles=[[1.0, 0.0]], obstacle_radii=[0.5])
    path = [[[0.3, 0.0], [-3.0, 0.0]], [[0.4, 0.0], [-3.0, 0.0]]]
    moves = [[[0.5, 0.0], [0.0, 0.0]]]
    c = safety.collision_causes(record(path, moves, [[True, True]], [1, 1, 1, 1], dt=0.2,
                                       **obstacle))
    assert (c["new_obstacle_feasible"], c["obstacle_solver"]) == (1, 1)
    c = safety.collision_causes(record(path, moves, [[False, True]], [1, 1, 1, 1], dt=0.2,
                                       **obstacle))
    assert c["new_obstacle"] == 1 and c["new_obstacle_feasible"] == 0


def test_grazing_contact_is_round_off():
    # Sliding along the boundary: 1e-9 m inside after the step.
    r = record([[[0.0, 0.0], [0.3 + 1e-9, 0.0]], [[0.0, 0.0], [0.3 - 1e-9, 0.0]]],
               [[[0.0, 0.0], [0.0, 0.0]]], [[True, True]], [1, 1, 1, 1], dt=0.05)
    c = safety.collision_causes(r)
    assert (c["new_agent_feasible"], c["round_off"], c["prediction"]) == (1, 1, 0)


def test_persisting_overlap_is_not_a_new_event():
    r = record([[[0.0, 0.0], [0.25, 0.0]], [[0.0, 0.0], [0.25, 0.0]],
                [[0.0, 0.0], [0.25, 0.0]]],
               [[[0.0, 0.0], [0.0, 0.0]]] * 2, [[True, True]] * 2, [1, 1, 1, 1], dt=0.05)
    c = safety.collision_causes(r)
    assert c["new_agent"] == 0 and c["overlap_steps"] == 2
    np.testing.assert_allclose(c["min_clearance"], -0.05, rtol=1e-9)


# Four agents swapping through the same point: the velocity model's predictions fail
# there (measured: overlaps with solved QPs), the reciprocal model's must not.
SWAP = make_scenario([[-1.2, 0.0], [1.2, 0.0], [0.0, -1.2], [0.0, 1.2]],
                     [[1.2, 0.0], [-1.2, 0.0], [0.0, 1.2], [0.0, -1.2]], max_steps=150,
                     perturb=0.05)
SEEDS = range(8)
THETA = jnp.array([[10.0, 10.0, 1.0, 1.0]])


def _causes(model):
    params = env.make_env_params(SWAP, ControllerConfig(neighbour_model=model))
    traj, _ = rollout.compiled_fixed_cbf_rollouts(rollout.episode_keys(SEEDS), params, THETA,
                                                  num_steps=SWAP.max_steps)
    traj = jax.device_get(traj)
    rows = [safety.collision_causes(rollout.to_record(
        jax.tree.map(lambda x, s=s: x[0, s], traj), params)) for s in range(len(SEEDS))]
    return safety.total_causes(rows)


def test_reciprocal_model_removes_agent_overlaps_that_the_velocity_model_has():
    velocity, reciprocal = _causes("velocity"), _causes("reciprocal")
    assert velocity["prediction"] > 0  # the scenario does exercise the failure
    # Grazing contacts at float32 round-off remain; nothing deeper does.
    assert reciprocal["prediction"] == 0 and reciprocal["discretisation"] == 0
    assert reciprocal["max_depth_agent"] < safety.DEPTH_TOLERANCE
    assert reciprocal["min_clearance"] > -safety.DEPTH_TOLERANCE
