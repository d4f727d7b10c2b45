"""Tests of the learned CLF target (issue 26, ``PolicyConfig.outputs`` "target").

Checked against independent truth: an offset w of 0 gives today's controls bit for bit;
an offset w gives the controls of an environment whose goals are d + w (a second,
hand-built state) while the CBF rows and the box stay those of the true state; the offset
lies in the disk of radius target_max for any network output, and its map is smooth
with slope target_max at z = 0 (finite differences); agent i's offset does not change
when an agent beyond sigma moves (decentralisation); reaching and rewards use the true
goal; a lone agent that no CBF gain frees from behind a disk (the static trap) reaches
its goal under a hand-written steering rule; the robot controller, the exported artifact
and the rollout record carry the offset.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import agent0_observation, make_params, make_scenario, make_state, perturbed
from flax import struct
from hypothesis import given, settings
from hypothesis import strategies as st

from jcbf import policies
from jcbf.common.errors import InputError
from jcbf.config import PolicyConfig
from jcbf.model import env, qp
from jcbf.model.cbf_params import CBFParams, OutputField
from jcbf.model.controller import agent_problems, clf_cbf_controls, faded_offsets, own_targets
from jcbf.policies.outputs import bounded_offset
from jcbf.robot import RobotController

SCENARIO = make_scenario(starts=[[-1.0, -1.0], [1.0, -1.2], [0.0, 1.5]],
                         goals=[[1.2, 1.0], [-1.0, 1.2], [0.0, -1.5]],
                         obstacles=[[0.0, 0.0], [2.0, 1.5]])
PARAMS = make_params(SCENARIO)
TARGET = PolicyConfig(hidden=16, outputs=("gains", "target"), target_max=0.4)
NET = perturbed(policies.init(jax.random.PRNGKey(0), PARAMS, TARGET), 1)
THETA = jnp.asarray([[2.0, 0.7, 1.3, 1.8]] * 3, jnp.float32)
GOALS = [[1.2, 1.0], [-1.0, 1.2], [0.0, -1.5]]
controls = jax.jit(clf_cbf_controls)


def _state(positions=((-1.0, -1.0), (-0.6, -0.9), (0.0, 1.5)), goals=GOALS):
    return make_state(PARAMS, positions, goals, [[0.0, 0.0], [2.0, 1.5]],
                      velocities=[[0.1, 0.0], [0.0, 0.2], [0, 0]])


def _with(offsets) -> CBFParams:
    return CBFParams.from_array(THETA, {"clf_offsets": jnp.asarray(offsets, jnp.float32)})


@pytest.mark.parametrize("target_max", [0.0, -0.1, float("inf"), float("nan")])
def test_config_refuses_a_bad_bound(target_max):
    with pytest.raises(InputError) as err:
        PolicyConfig(outputs=("gains", "target"), target_max=target_max)
    assert err.value.field == "target_max"


def test_action_size_and_declaration():
    assert policies.action_size(TARGET) == 6
    both = dataclasses.replace(TARGET, outputs=("gains", "margin", "target"))
    assert policies.action_size(both) == 7
    (field,) = policies.output_fields(TARGET)
    assert (field.key, field.per, field.shape, field.unit) == ("clf_offsets", "agent",
                                                               (2,), "m")
    assert (field.low, field.high) == (-0.4, 0.4)
    with pytest.raises(InputError, match="shape"):
        OutputField("clf_offsets", shape=())


def test_zero_offset_gives_todays_controls_bit_for_bit():
    state = _state()
    plain = controls(state, THETA, PARAMS)
    zero = controls(state, _with(np.zeros((3, 2))), PARAMS)
    for name in ("u", "status", "delta"):
        np.testing.assert_array_equal(getattr(zero, name), getattr(plain, name))
    # And z = 0 maps to w = 0 exactly, so the untrained mean steers nowhere else.
    assert np.all(np.asarray(bounded_offset(jnp.zeros((3, 2)), 0.4)) == 0.0)


def test_an_offset_moves_the_clf_target_and_nothing_else():
    """The controls under offsets w equal those of a state whose goals are d + w; the CBF
    rows and the box are the true state's, bit for bit; only the CLF row changes."""
    state = _state()
    w = np.asarray([[0.0, 0.3], [-0.2, 0.1], [0.35, -0.1]], np.float32)
    steered = controls(state, _with(w), PARAMS)
    moved = _state(goals=np.asarray(GOALS, np.float32) + w)
    reference = controls(moved, THETA, PARAMS)
    np.testing.assert_allclose(steered.u, reference.u, rtol=1e-6, atol=1e-7)
    np.testing.assert_array_equal(steered.status, reference.status)
    np.testing.assert_allclose(own_targets(state, _with(w), PARAMS), moved.goals)
    with_w, without = agent_problems(state, _with(w), PARAMS), agent_problems(state, THETA,
                                                                            PARAMS)
    for name in ("cbf_g", "cbf_h", "cbf_mask", "u_max", "xi"):
        np.testing.assert_array_equal(getattr(with_w, name), getattr(without, name))
    assert not np.allclose(with_w.clf_a, without.clf_a)
    assert not np.allclose(steered.u, controls(state, THETA, PARAMS).u)


@settings(max_examples=40, deadline=None)
@given(w=st.lists(st.floats(-4.0, 4.0, allow_nan=False, width=32), min_size=2, max_size=2),
       x=st.lists(st.floats(-10.0, 10.0, allow_nan=False, width=32), min_size=2,
                  max_size=2))
def test_no_fade_keeps_the_offset_bit_for_bit(w, x):
    w, x = np.asarray(w, np.float32), np.asarray(x, np.float32)
    assert np.array_equal(np.asarray(faded_offsets(w, x, jnp.float32(0.0))), w)


def test_the_fade_by_hand():
    """r = 0.5 m: f = 0 within r of the goal, 0.5 at 0.75 m, 1 from 2 r = 1 m on, the
    same in every direction; its gradient in p - d is finite at the goal itself."""
    w = jnp.asarray([0.4, -0.2], jnp.float32)
    for distance, f in ((0.0, 0.0), (0.3, 0.0), (0.5, 0.0), (0.75, 0.5), (1.0, 1.0),
                        (3.0, 1.0)):
        for angle in (0.0, 2.0):
            x = distance * jnp.asarray([np.cos(angle), np.sin(angle)], jnp.float32)
            np.testing.assert_allclose(faded_offsets(w, x, jnp.float32(0.5)), f * w,
                                       atol=1e-6)
    grad = jax.grad(lambda x: jnp.sum(faded_offsets(w, x, jnp.float32(0.5))))(
        jnp.zeros(2, jnp.float32))
    assert np.all(np.isfinite(grad))


def test_near_its_goal_an_agent_steers_to_its_goal_whatever_the_offset():
    """With target_fade r, an agent within r of its goal gets the controls it gets with
    no offset at all, bit for bit, under large offsets; an agent far from its goal is
    still steered (its target is d + w, the first test's state)."""
    faded = PARAMS.replace(target_fade=jnp.float32(0.5))
    goals = np.asarray(GOALS, np.float32)
    state = _state(positions=((-1.0, -1.0), tuple(goals[1] + [0.3, -0.2]), (0.0, 1.5)))
    w = np.asarray([[0.0, 0.3], [-0.4, 0.4], [0.35, -0.1]], np.float32)
    steered = controls(state, _with(w), faded)
    plain = controls(state, THETA, faded)
    np.testing.assert_array_equal(steered.u[1], plain.u[1])
    np.testing.assert_array_equal(own_targets(state, _with(w), faded)[1], goals[1])
    moved = controls(_state(positions=tuple(map(tuple, np.asarray(state.positions))),
                            goals=goals + w * np.asarray([[1.0], [0.0], [1.0]])),
                     THETA, faded)
    np.testing.assert_allclose(steered.u[0], moved.u[0], rtol=1e-6, atol=1e-7)
    assert not np.allclose(steered.u[0], plain.u[0])


def _clf_approach_seconds(r0: float, r1: float, xi: float = 10.0, eps: float = 1.0) -> float:
    """By hand: the paper's CLF-QP alone (min |u|^2 + xi delta^2, 2 e.u + eps |e|^2 <=
    delta, no other row active, box slack) gives u = -a e with a = 2 xi eps |e|^2 /
    (1 + 4 xi |e|^2), so d|e|/dt = -a |e| and the time from r0 to r1 m is
    (1 / (4 xi eps)) (1 / r1^2 - 1 / r0^2) + (2 / eps) ln(r0 / r1) s (continuous time)."""
    return (1.0 / r1 ** 2 - 1.0 / r0 ** 2) / (4.0 * xi * eps) + 2.0 / eps * np.log(r0 / r1)


@pytest.mark.parametrize("start", [1.0, 0.5])
def test_within_the_fade_the_paper_clf_takes_its_closed_form_time(start):
    """What a fade radius r costs an agent at the end of its way (docs/stability,
    ordering_passage): inside r its CLF row is the paper's, and with the defaults (xi =
    10, eps = 1) a lone agent takes 7.1 s from 1 m and 5.6 s from 0.5 m to the goal's
    0.1 m tolerance. Checked against the hand integral above, within 3% (dt = 0.05 s
    Euler steps against continuous time), whatever the CBF gains."""
    from jcbf.policies import FixedCBF
    from jcbf.rollout.scan import rollout

    lone = make_scenario([[start, 0.0]], [[0.0, 0.0]], [[6.0, 6.0]], max_steps=200)
    params = make_params(lone, pad=False)
    assert (float(params.xi), float(params.eps)) == (10.0, 1.0)  # the paper's defaults
    expected = _clf_approach_seconds(start, float(params.goal_tol))
    play = jax.jit(rollout, static_argnums=3)
    for theta in ((1.0, 1.0, 1.0, 1.0), (10.0, 10.0, 2.0, 2.0)):
        played = play(jax.random.PRNGKey(0), params, FixedCBF(jnp.asarray(theta, jnp.float32)),
                      200)
        reached = np.asarray(played.reached)[:, 0]
        assert reached.any()
        seconds = int(np.argmax(reached)) * float(params.dt)
        assert seconds == pytest.approx(expected, rel=0.03), (theta, seconds, expected)


@settings(max_examples=30, deadline=None)
@given(z=st.lists(st.floats(-1e4, 1e4, allow_nan=False, width=32), min_size=2,
                  max_size=2),
       bound=st.floats(1e-3, 2.0, allow_nan=False))
def test_the_offset_lies_in_its_disk(z, bound):
    w = np.asarray(bounded_offset(jnp.asarray(z, jnp.float32), bound))
    assert np.all(np.isfinite(w))
    assert np.linalg.norm(w) <= np.float32(bound) * (1 + 1e-6)
    # Same direction as z (the map is radial).
    if np.linalg.norm(z) > 1e-3:
        cos = np.dot(w, z) / (np.linalg.norm(w) * np.linalg.norm(z) + 1e-30)
        assert cos > 1 - 1e-5


def test_the_offset_map_is_smooth_at_zero():
    """dw/dz = target_max * I at z = 0 (jax.jacfwd), and it agrees with central finite
    differences at z = 0 and at a generic point, in float64."""
    with jax.enable_x64(True):
        f = lambda z: bounded_offset(z, 0.4)
        np.testing.assert_allclose(jax.jacfwd(f)(jnp.zeros(2, jnp.float64)),
                                   0.4 * np.eye(2), atol=1e-12)
        for z0 in (np.zeros(2), np.asarray([0.7, -1.3])):
            h = 1e-6
            fd = np.stack([(np.asarray(f(jnp.asarray(z0 + h * e)))
                            - np.asarray(f(jnp.asarray(z0 - h * e)))) / (2 * h)
                           for e in np.eye(2)], axis=1)
            np.testing.assert_allclose(jax.jacfwd(f)(jnp.asarray(z0)), fd, atol=1e-7)


offset_of = jax.jit(lambda net, state: policies.OnlineCBF(
    net, PARAMS, TARGET)(jax.random.PRNGKey(0), state).extras["clf_offsets"])


def test_the_offset_is_decentralised():
    """Agent 0's offset depends on what it senses only: moving agent 2 (beyond sigma of
    agent 0 before and after) changes nothing of it, bit for bit; moving agent 1 does."""
    base = np.asarray(offset_of(NET, _state()))
    far = np.asarray(offset_of(NET, _state(((-1.0, -1.0), (-0.6, -0.9), (1.5, 2.0)))))
    near = np.asarray(offset_of(NET, _state(((-1.0, -1.0), (-0.2, -0.5), (0.0, 1.5)))))
    np.testing.assert_array_equal(base[0], far[0])
    assert not np.array_equal(base[0], near[0])
    assert np.all(np.linalg.norm(base, axis=-1) <= 0.4 * (1 + 1e-6))


def test_offsets_are_translation_invariant():
    """Shifting the whole layout (agents, goals, obstacles) by a constant leaves every
    offset unchanged: the offset lives in the features' frame."""
    shift = np.asarray([0.75, -0.5], np.float32)
    base = _state()
    moved = make_state(PARAMS, np.asarray(base.positions) + shift,
                       np.asarray(GOALS, np.float32) + shift,
                       np.asarray([[0.0, 0.0], [2.0, 1.5]], np.float32) + shift,
                       velocities=[[0.1, 0.0], [0.0, 0.2], [0, 0]])
    np.testing.assert_allclose(offset_of(NET, moved), offset_of(NET, base), atol=2e-6)


def test_reaching_and_rewards_keep_the_true_goal():
    """An agent at its true goal (reached) stays still whatever its offset, and the
    reward is the hand formula of DESIGN with the true goal d_i."""
    goals = np.asarray(GOALS, np.float32)
    state = _state(positions=((-1.0, -1.0), (-0.6, -0.9), tuple(goals[2])))
    state = state.replace(reached=jnp.asarray([False, False, True]))
    w = np.asarray([[0.0, 0.3], [-0.2, 0.1], [0.35, -0.1]], np.float32)
    nxt, reward, _, info = jax.jit(env.step)(state, _with(w), PARAMS)
    np.testing.assert_array_equal(nxt.positions[2], state.positions[2])
    assert bool(nxt.reached[2])
    p, v = np.asarray(state.positions), np.asarray(nxt.velocities)
    to_goal = goals - p
    for i in range(2):
        assert bool(info["feasible"][i])
        expected = np.dot(to_goal[i] / np.linalg.norm(to_goal[i]), v[i])
        np.testing.assert_allclose(reward[i], expected, rtol=1e-5, atol=1e-6)
    assert float(reward[2]) == 0.0


@struct.dataclass
class _Detour:
    """Hand-written steering for one agent behind a disk at the origin: aim 0.5 m to the
    side while left of the disk's centre, at the goal afterwards."""

    theta: jax.Array

    @property
    def output_fields(self):
        return policies.output_fields(TARGET)

    def __call__(self, key, state, sensed=None, tables=None):
        side = jnp.where(state.positions[:, :1] < 0.0, 1.0, 0.0) * jnp.asarray([0.0, 0.5])
        gains = jnp.broadcast_to(self.theta, (state.positions.shape[0], 4))
        return CBFParams.from_array(gains, {"clf_offsets": side.astype(jnp.float32)})


def test_a_steering_rule_frees_the_static_trap():
    """A lone agent on the line behind a disk is trapped under every fixed CBF (the
    static-trap theorem; tests/test_static_trap.py): here under the grid's corners. The
    same agent with the same gains and a steering offset reaches its goal."""
    from jcbf.policies import FixedCBF
    from jcbf.rollout.scan import rollout

    lone = make_scenario([[-2.0, 0.0]], [[2.0, 0.0]], [[0.0, 0.0]], max_steps=300)
    params = make_params(lone, pad=False)
    play = jax.jit(rollout, static_argnums=3)
    for theta in ((1.0, 1.0, 1.0, 1.0), (10.0, 10.0, 2.0, 2.0), (0.1, 0.1, 1.0, 1.0)):
        theta = jnp.asarray(theta, jnp.float32)
        fixed = play(jax.random.PRNGKey(0), params, FixedCBF(theta), 300)
        steered = play(jax.random.PRNGKey(0), params, _Detour(theta), 300)
        assert not bool(np.asarray(fixed.reached)[-1, 0])
        assert bool(np.asarray(steered.reached)[int(steered.length), 0])
        assert np.all(np.asarray(steered.feasible)[:int(steered.length)])


def test_robot_controller_and_artifact_carry_the_offset(tmp_path):
    from jcbf.export import export_controller
    from jcbf.export.loader import load

    state = _state()
    policy = policies.OnlineCBF(NET, PARAMS, TARGET)
    theta = jax.jit(lambda key, s: policy(key, s))(jax.random.PRNGKey(0), state)
    reference = controls(state, theta, PARAMS)
    robot = RobotController(NET, TARGET, max_neighbours=2, max_obstacles=2)
    obs = agent0_observation(state, PARAMS)
    cmd = robot.act(obs)
    np.testing.assert_allclose(cmd.u, reference.u[0], rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(cmd.outputs["clf_offsets"],
                               theta.extras["clf_offsets"][0], rtol=1e-5, atol=1e-7)
    assert int(reference.status[0]) == qp.SOLVED
    schema = export_controller(robot, tmp_path / "ctrl", platforms=("cpu",))
    assert schema["output"]["size"] == 11
    (spec,) = [s for s in schema["outputs"] if s["name"] == "clf_offsets"]
    assert spec["shape"] == [2] and spec["offset"] == 9
    theirs = load(tmp_path / "ctrl").act(obs)
    np.testing.assert_allclose(theirs["outputs"]["clf_offsets"], cmd.outputs["clf_offsets"],
                               rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(theirs["u"], cmd.u, rtol=1e-5, atol=1e-6)


def test_episode_record_carries_the_clf_target():
    from jcbf.rollout.records import validate_record
    from jcbf.rollout.scan import rollout, to_record

    policy = policies.OnlineCBF(NET, PARAMS, TARGET)
    traj = jax.jit(rollout, static_argnums=3)(jax.random.PRNGKey(0), PARAMS, policy, 5)
    record = to_record(traj, PARAMS)
    validate_record(record)
    assert "clf_offsets" not in record
    offsets = record["clf_targets"] - record["goals"][None]
    assert offsets.shape == (5, 3, 2)
    assert np.all(np.linalg.norm(offsets, axis=-1) <= 0.4 + 1e-6)
    np.testing.assert_allclose(offsets, np.asarray(traj.outputs["clf_offsets"])[:5, :3],
                               atol=1e-6)
    # With a fade the record holds the point the CLF row used: the goal within r of it.
    near = PARAMS.replace(target_fade=jnp.float32(10.0))
    traj = jax.jit(rollout, static_argnums=3)(jax.random.PRNGKey(0), near, policy, 5)
    record = to_record(traj, near)
    np.testing.assert_array_equal(record["clf_targets"],
                                  np.broadcast_to(record["goals"], (5, 3, 2)))
