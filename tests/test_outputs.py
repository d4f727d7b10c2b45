"""Tests of jcbf.policies.outputs: the learned radius margin (issue 27).

Checked against independent truth: a zero margin gives today's controls bit for bit; a
margin m gives the controls of an agent whose radius is R + m in its own rows (a second,
hand-built environment); the margin lies in [0, margin_max] for any network output;
agent i's margin does not change when an agent beyond sigma moves (decentralisation);
the robot controller with a margin policy equals the batched environment for agent 0.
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
from jcbf.config import PolicyConfig
from jcbf.model.cbf_params import CBFParams
from jcbf.model.controller import clf_cbf_controls, own_radii
from jcbf.robot import RobotController

SCENARIO = make_scenario(starts=[[-1.0, -1.0], [1.0, -1.2], [0.0, 1.5]],
                         goals=[[1.2, 1.0], [-1.0, 1.2], [0.0, -1.5]],
                         obstacles=[[0.0, 0.0], [2.0, 1.5]])
PARAMS = make_params(SCENARIO)
MARGIN = PolicyConfig(hidden=16, outputs=("gains", "margin"), margin_max=0.2)
NET = perturbed(policies.init(jax.random.PRNGKey(0), PARAMS, MARGIN), 1)
THETA = jnp.asarray([[2.0, 0.7, 1.3, 1.8]] * 3, jnp.float32)
controls = jax.jit(clf_cbf_controls)


def _state(positions=((-1.0, -1.0), (-0.6, -0.9), (0.0, 1.5))):
    return make_state(PARAMS, positions, [[1.2, 1.0], [-1.0, 1.2], [0.0, -1.5]],
                      [[0.0, 0.0], [2.0, 1.5]], velocities=[[0.1, 0.0], [0.0, 0.2], [0, 0]])


@pytest.mark.parametrize(("outputs", "margin_max"), [
    (("margin",), 0.1), (("gains", "gains"), 0.1), (("gains", "steer"), 0.1), ((), 0.1),
    ("gains", 0.1), (("gains", "margin"), 0.0), (("gains", "margin"), float("nan"))])
def test_config_refuses_bad_outputs(outputs, margin_max):
    with pytest.raises(InputError) as err:
        PolicyConfig(outputs=outputs, margin_max=margin_max)
    assert err.value.field in ("outputs", "margin_max")


def test_config_reads_a_list_and_sizes_the_action():
    assert PolicyConfig(outputs=["gains", "margin"]).outputs == ("gains", "margin")
    assert policies.action_size(PolicyConfig()) == 4
    assert policies.action_size(MARGIN) == 5
    assert policies.output_fields(PolicyConfig()) == ()
    (field,) = policies.output_fields(MARGIN)
    assert (field.key, field.low, field.high, field.unit) == ("radius_margins", 0.0, 0.2, "m")


def test_zero_margin_gives_todays_controls_bit_for_bit():
    state = _state()
    plain = controls(state, THETA, PARAMS)
    zero = controls(state, CBFParams.from_array(THETA, {"radius_margins": jnp.zeros(3)}),
                    PARAMS)
    for name in ("u", "status", "delta"):
        np.testing.assert_array_equal(getattr(zero, name), getattr(plain, name))


def test_a_margin_is_a_larger_own_radius():
    """Agent i's controls with margin m_i equal those of an environment in which agent
    i's radius is R_i + m_i, in i's own rows (only its own: agent j's rows keep R_i)."""
    state = _state()
    margins = jnp.asarray([0.05, 0.1, 0.0], jnp.float32)
    with_margin = controls(state, CBFParams.from_array(THETA, {"radius_margins": margins}),
                           PARAMS)
    np.testing.assert_allclose(own_radii(PARAMS, CBFParams.from_array(
        THETA, {"radius_margins": margins})), PARAMS.agent_radii + margins)
    for i in range(2):
        grown = PARAMS.replace(agent_radii=PARAMS.agent_radii.at[i].add(margins[i]))
        reference = controls(state, THETA, grown)
        np.testing.assert_allclose(with_margin.u[i], reference.u[i], rtol=1e-6, atol=1e-7)
        assert int(with_margin.status[i]) == int(reference.status[i])
    # The margin changed something (agents 0 and 1 are 0.4 m apart and approaching).
    assert not np.allclose(with_margin.u[0], controls(state, THETA, PARAMS).u[0])


@settings(max_examples=25, deadline=None)
@given(z=st.floats(-1e4, 1e4, allow_nan=False, width=32),
       margin_max=st.floats(1e-3, 1.0, allow_nan=False))
def test_the_margin_the_qp_sees_is_within_its_bounds(z, margin_max):
    config = dataclasses.replace(MARGIN, margin_max=margin_max)
    params = policies.cbf_params_from_z(jnp.full((3, 5), z, jnp.float32), config)
    margin = np.asarray(params.extras["radius_margins"])
    assert np.all(margin >= 0.0) and np.all(margin <= np.float32(margin_max))
    # What the rows see, R + m - R, up to float32 rounding of R + m (R = 0.15 m).
    seen = np.asarray(own_radii(PARAMS, params) - PARAMS.agent_radii)
    assert np.all(seen >= 0.0) and np.all(seen <= np.float32(margin_max) + 1e-7)


margin_of = jax.jit(lambda net, state: policies.OnlineCBF(
    net, PARAMS, MARGIN)(jax.random.PRNGKey(0), state).extras["radius_margins"])


def test_the_margin_is_decentralised():
    """Agent 0's margin depends on what it senses only: moving agent 2 (beyond sigma of
    agent 0 before and after) changes nothing of it, bit for bit; moving agent 1 (within)
    changes it."""
    base = np.asarray(margin_of(NET, _state()))
    far = np.asarray(margin_of(NET, _state(((-1.0, -1.0), (-0.6, -0.9), (1.5, 2.0)))))
    near = np.asarray(margin_of(NET, _state(((-1.0, -1.0), (-0.2, -0.5), (0.0, 1.5)))))
    assert base[0] == far[0]
    assert base[0] != near[0]
    assert np.all((0 <= base) & (base <= 0.2))


def test_robot_controller_with_a_margin_equals_the_batched_environment():
    state = _state()
    policy = policies.OnlineCBF(NET, PARAMS, MARGIN)
    theta = jax.jit(lambda key, s: policy(key, s))(jax.random.PRNGKey(0), state)
    reference = controls(state, theta, PARAMS)
    robot = RobotController(NET, MARGIN, max_neighbours=2, max_obstacles=2)
    obs = agent0_observation(state, PARAMS)
    cmd = robot.act(obs)
    np.testing.assert_allclose(cmd.u, reference.u[0], rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(cmd.outputs["radius_margins"],
                               theta.extras["radius_margins"][0], rtol=1e-5)
    assert set(cmd.to_dict()["outputs"]) == {"radius_margins"}
    assert [f.key for f in robot.output_fields] == ["radius_margins"]


def test_episode_record_carries_the_margin():
    from jcbf.rollout.scan import rollout, to_record

    policy = policies.OnlineCBF(NET, PARAMS, MARGIN)
    traj = jax.jit(rollout, static_argnums=3)(jax.random.PRNGKey(0), PARAMS, policy, 5)
    record = to_record(traj, PARAMS)
    margins = np.asarray(record["radius_margins"])
    assert margins.shape == (5, 3) and np.all((0 <= margins) & (margins <= 0.2))


def test_exported_artifact_declares_and_returns_the_margin(tmp_path):
    from jcbf.export import export_controller
    from jcbf.export.loader import load

    robot = RobotController(NET, MARGIN, max_neighbours=2, max_obstacles=1)
    schema = export_controller(robot, tmp_path / "ctrl", platforms=("cpu",))
    assert [f["key"] for f in schema["policy_outputs"]] == ["radius_margins"]
    assert schema["output"]["size"] == 10
    obs = {"position": [0.0, 0.0], "velocity": [0.0, 0.0], "goal": [2.0, 0.0],
           "radius": 0.15,
           "neighbours": [{"position": [0.5, 0.1], "velocity": [-0.2, 0.0], "radius": 0.15}],
           "obstacles": [{"centre": [1.0, -0.8], "radius": 0.4}]}
    mine, theirs = robot.act(obs).to_dict(), load(tmp_path / "ctrl").act(obs)
    assert set(theirs["outputs"]) == {"radius_margins"}
    np.testing.assert_allclose(theirs["outputs"]["radius_margins"],
                               mine["outputs"]["radius_margins"], rtol=1e-6)
    np.testing.assert_allclose(theirs["u"], mine["u"], rtol=1e-5, atol=1e-6)
    assert 0.0 <= mine["outputs"]["radius_margins"] <= 0.2
