"""Tests of jcbf.robot: one robot's controller equals the batched environment for that
agent, padding and truncation, observations from plain data, refused bad observations,
and a controller read from a run folder.

Everything compiles once per module: the robot's core for the default slots (8, 8) and
for (2, 1), fixed and online; the batched reference for a fixed CBF and for the GNN.
The random states have 4 agents and 3 obstacles (padded to 5 and 4) in a 5 m square,
so that each agent senses some of the others (sigma = 2 m) and not others.
"""

from __future__ import annotations

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import make_scenario, perturbed, write_untrained_run

from jcbf import policies
from jcbf.common.errors import InputError
from jcbf.config import ControllerConfig, PolicyConfig
from jcbf.model import env, qp
from jcbf.model.controller import clf_cbf_controls
from jcbf.robot import (
    Neighbour,
    Observation,
    Obstacle,
    RobotController,
    agent_views,
    fixed_command,
    local_params,
    pad_observation,
)
from jcbf.robot import core as robot_core
from jcbf.robot.observation import fast_arrays
from jcbf.robot.padding import observation_arrays

SCENARIO = make_scenario(starts=[[-1.5, 1.5], [0.0, 1.5], [1.5, 1.5], [0.0, -1.5]],
                         goals=[[1.5, -1.5], [0.0, -1.5], [-1.5, -1.5], [0.0, 1.5]],
                         obstacles=[[-1.0, 0.0], [0.5, 0.0], [2.5, 0.0]])
N_REAL, M_REAL, N_PAD, M_PAD = 4, 3, 5, 4
VELOCITY = ControllerConfig()
RECIPROCAL = ControllerConfig(neighbour_model="reciprocal")
POLICY = PolicyConfig(hidden=16)
THETA = np.array([2.0, 0.7, 1.3, 1.8], np.float32)
KEY = jax.random.PRNGKey(0)
TOL = dict(rtol=1e-6, atol=1e-6)


def env_params(config: ControllerConfig) -> env.EnvParams:
    return env.make_env_params(SCENARIO, config, num_agents=N_PAD, num_obstacles=M_PAD)


NET = perturbed(policies.init(jax.random.PRNGKey(1), env_params(VELOCITY), POLICY), 2)


@jax.jit
def batched(policy, state, params):
    """The batched environment's computation: every agent's CBF parameters and controls."""
    theta = policy(KEY, state)
    controls = clf_cbf_controls(state, theta, params)
    return theta, controls.u, controls.status, controls.delta


def random_state(seed: int, params: env.EnvParams):
    """A random state (and params with random radii): positions in a 5 m square, some
    agents at their goals, obstacle radii 0.2-0.6 m; padding left where it was."""
    rng = np.random.default_rng(seed)
    n, m = N_REAL, M_REAL
    positions = np.array(params.starts, np.float64)
    positions[:n] = rng.uniform(-2.5, 2.5, (n, 2))
    goals = np.array(params.goals, np.float64)
    goals[:n] = rng.uniform(-3.0, 3.0, (n, 2))
    at_goal = rng.random(n) < 0.3
    goals[:n][at_goal] = positions[:n][at_goal] + rng.uniform(-0.05, 0.05, (at_goal.sum(), 2))
    velocities = np.zeros_like(positions)
    velocities[:n] = rng.uniform(-0.5, 0.5, (n, 2))
    obstacles = np.array(params.obstacles, np.float64)
    obstacles[:m] = rng.uniform(-3.0, 3.0, (m, 2))
    agent_radii = np.array(params.agent_radii)
    agent_radii[:n] = rng.uniform(0.1, 0.2, n)
    obstacle_radii = np.array(params.obstacle_radii)
    obstacle_radii[:m] = rng.uniform(0.2, 0.6, m)
    return _state(params, positions, velocities, goals, obstacles, agent_radii,
                  obstacle_radii)


def squeezed_state(params: env.EnvParams):
    """Agent 0 between two overlapping neighbours closing in at u_max from both sides:
    its CBF rows ask u_x >= 0.5 and u_x <= -0.5, an infeasible QP whatever the
    parameters."""
    positions = np.array(params.starts, np.float64)
    positions[:N_REAL] = [[0.0, 0.0], [-0.2, 0.0], [0.2, 0.0], [0.0, 2.5]]
    velocities = np.zeros_like(positions)
    velocities[1:3] = [[0.5, 0.0], [-0.5, 0.0]]
    goals = np.array(params.goals, np.float64)
    goals[:N_REAL] = [[0.0, 2.0], [2.0, 0.0], [-2.0, 0.0], [0.0, -2.0]]
    obstacles = np.array(params.obstacles, np.float64)
    obstacles[:M_REAL] = [[0.0, -1.5], [3.0, 3.0], [-2.0, 2.0]]
    return _state(params, positions, velocities, goals, obstacles,
                  np.array(params.agent_radii), np.array(params.obstacle_radii))


def _state(params, positions, velocities, goals, obstacles, agent_radii, obstacle_radii):
    f32 = lambda x: jnp.asarray(np.asarray(x, np.float32))
    params = params.replace(agent_radii=f32(agent_radii), obstacle_radii=f32(obstacle_radii))
    p, d = f32(positions), f32(goals)
    reached = (np.linalg.norm(np.asarray(p) - np.asarray(d), axis=1) <= float(params.goal_tol))
    state = env.EnvState(positions=p, velocities=f32(velocities), goals=d, starts=p,
                         obstacles=f32(obstacles),
                         reached=jnp.asarray(reached | ~np.asarray(params.agent_mask)),
                         t=jnp.zeros((), jnp.int32), done=jnp.zeros((), bool))
    return state, params


def observation_of(state, params, i: int) -> Observation:
    """What agent i of the environment reports: every other real agent and every real
    obstacle (those beyond sigma included: the controller must leave them out)."""
    p, v = np.asarray(state.positions, float), np.asarray(state.velocities, float)
    r, o, ro = (np.asarray(x, float) for x in (params.agent_radii, state.obstacles,
                                                params.obstacle_radii))
    am, om = np.asarray(params.agent_mask), np.asarray(params.obstacle_mask)
    return Observation(
        position=p[i], velocity=v[i], goal=np.asarray(state.goals, float)[i], radius=r[i],
        neighbours=[Neighbour(p[j], v[j], r[j]) for j in range(len(p)) if j != i and am[j]],
        obstacles=[Obstacle(o[k], ro[k]) for k in range(len(o)) if om[k]])


def senses(state, params, i: int) -> tuple[int, int]:
    """How many agents / obstacles agent i senses within sigma (float64)."""
    p = np.asarray(state.positions, float)
    sigma = float(params.sigma)
    d_a = np.linalg.norm(p[:N_REAL] - p[i], axis=1)
    d_o = (np.linalg.norm(np.asarray(state.obstacles, float)[:M_REAL] - p[i], axis=1)
           - np.asarray(params.obstacle_radii, float)[:M_REAL])
    return int(np.sum(d_a <= sigma)) - 1, int(np.sum(d_o <= sigma))


CASES = {
    "fixed": (VELOCITY, lambda: policies.FixedCBF(jnp.asarray(THETA)),
              lambda config: RobotController.fixed(THETA, config)),
    "fixed_reciprocal": (RECIPROCAL, lambda: policies.FixedCBF(jnp.asarray(THETA)),
                         lambda config: RobotController.fixed(THETA, config)),
    "online": (VELOCITY, None, lambda config: RobotController(NET, POLICY, config)),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_robot_equals_batched_environment_for_every_agent(case):
    config, make_fixed, make_robot = CASES[case]
    robot = make_robot(config)
    statuses, sensed = set(), set()
    for seed in [*range(8), -1]:
        base = env_params(config)
        state, params = random_state(seed, base) if seed >= 0 else squeezed_state(base)
        policy = (make_fixed() if make_fixed is not None else
                  policies.OnlineCBF(NET, params, POLICY, deterministic=True))
        theta, u, status, delta = jax.device_get(batched(policy, state, params))
        for i in range(N_REAL):
            cmd = robot.act(observation_of(state, params, i))
            where = f"seed {seed}, agent {i}"
            np.testing.assert_allclose(cmd.cbf_params, theta[i], **TOL, err_msg=where)
            np.testing.assert_allclose(cmd.u, u[i], **TOL, err_msg=where)
            np.testing.assert_allclose(cmd.delta, delta[i], **TOL, err_msg=where)
            assert cmd.solver_status == status[i], where
            reached = bool(state.reached[i])
            assert cmd.status == ("reached" if reached else qp.STATUS_NAMES[status[i]]), where
            assert not cmd.truncated
            statuses.add(cmd.status)
            sensed.add(senses(state, params, i))
    # The states exercise what they should: every verdict (the reciprocal rows always
    # admit u = 0, so only the velocity model's squeeze is infeasible), partial
    # neighbourhoods.
    verdicts = {"solved", "reached"} | ({"infeasible"} if config is VELOCITY else set())
    assert statuses == verdicts
    assert any(0 < a < N_REAL - 1 for a, _ in sensed) and any(0 < o < M_REAL
                                                              for _, o in sensed)


def test_vmap_of_the_core_is_the_batched_controller():
    state, params = random_state(3, env_params(VELOCITY))
    base = local_params(VELOCITY, N_PAD - 1, M_PAD)
    run = jax.jit(jax.vmap(fixed_command, in_axes=(None, 0, None)))
    out = jax.device_get(run(THETA, agent_views(state, params), base))
    theta, u, status, delta = jax.device_get(
        batched(policies.FixedCBF(jnp.asarray(THETA)), state, params))
    real = slice(0, N_REAL)
    np.testing.assert_allclose(out.u[real], u[real], **TOL)
    np.testing.assert_allclose(out.delta[real], delta[real], **TOL)
    np.testing.assert_array_equal(out.status[real], status[real])
    np.testing.assert_allclose(out.cbf_params, theta, **TOL)


# -- padding and truncation ---------------------------------------------------------------

ORIGIN = dict(position=[0.0, 0.0], velocity=[0.1, 0.0], goal=[3.0, 0.0], radius=0.15)
# Centre distances 1.5, 0.5, 3.0 (beyond sigma), 1.0, 1.9.
NEIGHBOURS = [Neighbour([0.0, 1.5], [0.0, -0.2], 0.15), Neighbour([0.5, 0.0], [0.0, 0.0], 0.15),
              Neighbour([3.0, 0.0], [0.0, 0.0], 0.15), Neighbour([-0.6, 0.8], [0.1, 0.0], 0.2),
              Neighbour([0.0, -1.9], [0.0, 0.3], 0.15)]
# Surface distances 1.2 (centre 2.2), 1.4 (centre 1.5), 4.5 (beyond sigma).
OBSTACLES = [Obstacle([2.2, 0.0], 1.0), Obstacle([0.0, 1.5], 0.1), Obstacle([5.0, 0.0], 0.5)]


@pytest.fixture(scope="module")
def small():
    """A fixed-CBF controller with 2 neighbour slots and 1 obstacle slot."""
    return RobotController.fixed(THETA, max_neighbours=2, max_obstacles=1)


def _same(a, b):
    np.testing.assert_array_equal(a.u, b.u)
    np.testing.assert_array_equal(a.cbf_params, b.cbf_params)
    assert (a.status, a.solver_status, a.delta) == (b.status, b.solver_status, b.delta)


def test_truncation_keeps_the_nearest_and_says_so(small):
    obs = Observation(**ORIGIN, neighbours=NEIGHBOURS, obstacles=OBSTACLES)
    padding = pad_observation(obs, 2, 1, sigma=2.0)
    # Nearest by centre distance for robots, by surface distance for obstacles (the
    # obstacle whose centre is farther but whose surface is nearer wins), given order kept.
    assert padding.kept_neighbours.tolist() == [1, 3]
    assert padding.kept_obstacles.tolist() == [0]
    assert (padding.dropped_neighbours, padding.dropped_obstacles) == (2, 1)
    assert padding.truncated
    view = padding.view
    np.testing.assert_array_equal(view.neighbour_mask, [True, True])
    np.testing.assert_allclose(view.neighbour_positions, [[0.5, 0.0], [-0.6, 0.8]])
    np.testing.assert_allclose(view.obstacle_centres, [[2.2, 0.0]])

    cmd = small.act(obs)
    assert cmd.truncated
    kept = Observation(**ORIGIN, neighbours=[NEIGHBOURS[1], NEIGHBOURS[3]],
                       obstacles=[OBSTACLES[0]])
    cmd_kept = small.act(kept)
    assert not cmd_kept.truncated
    _same(cmd, cmd_kept)


def test_items_beyond_sigma_take_no_slot(small):
    obs = Observation(**ORIGIN, neighbours=[NEIGHBOURS[k] for k in (2, 1, 0)],
                      obstacles=[OBSTACLES[2], OBSTACLES[1]])
    padding = pad_observation(obs, 2, 1, sigma=2.0)
    assert not padding.truncated
    assert padding.kept_neighbours.tolist() == [1, 2]
    assert padding.kept_obstacles.tolist() == [1]
    cmd = small.act(obs)
    assert not cmd.truncated
    _same(cmd, small.act(Observation(**ORIGIN, neighbours=[NEIGHBOURS[1], NEIGHBOURS[0]],
                                     obstacles=[OBSTACLES[1]])))


def test_empty_observation_and_fewer_items_than_slots(small):
    padding = pad_observation(Observation(**ORIGIN), 2, 1, sigma=2.0)
    assert not padding.view.neighbour_mask.any() and not padding.view.obstacle_mask.any()
    cmd = small.act(Observation(**ORIGIN))
    assert cmd.status == "solved" and not cmd.truncated
    assert cmd.u[0] > 0.4  # free to head for the goal at about u_max
    at_goal = small.act({**ORIGIN, "goal": [0.05, 0.0]})
    assert at_goal.status == "reached" and at_goal.solver_status == qp.SOLVED
    np.testing.assert_array_equal(at_goal.u, [0.0, 0.0])


# -- observations as plain data and their checks --------------------------------------------


def _good() -> dict:
    return {"position": [0.0, 0.0], "velocity": [0.1, 0.0], "goal": [3.0, 0.0],
            "radius": 0.15,
            "neighbours": [{"position": [0.5, 0.0], "velocity": [0.0, 0.1], "radius": 0.15},
                           {"position": [0.0, 1.0], "velocity": [0.0, 0.0], "radius": 0.15},
                           {"position": [-1.0, 0.0], "velocity": [0.0, 0.0], "radius": 0.15}],
            "obstacles": [{"centre": [1.5, 0.5], "radius": 0.5}]}


def test_dict_and_json_observations_are_accepted(small):
    data = _good()
    obs = Observation.from_dict(data)
    via_json = Observation.from_json(json.dumps(data))
    assert via_json.to_dict() == obs.to_dict() == Observation.from_dict(obs.to_dict()).to_dict()
    cmd = small.act(obs)
    _same(cmd, small.act(data))
    _same(cmd, small.act(json.loads(json.dumps(obs.to_dict()))))
    out = json.loads(json.dumps(cmd.to_dict()))
    assert out["status"] == cmd.status and out["truncated"] is True
    assert set(out["cbf_params"]) == {"zeta_a", "zeta_o", "eta_a", "eta_o"}
    # Omitted lists mean nothing sensed.
    bare = {k: data[k] for k in ("position", "velocity", "goal", "radius")}
    assert Observation.from_dict(bare).neighbours == ()


def _set(path, value):
    def change(data):
        *parents, last = path
        target = data
        for key in parents:
            target = target[key]
        if value is DELETE:
            del target[last]
        else:
            target[last] = value
        return data
    return change


DELETE = object()
NAN, INF = float("nan"), float("inf")
BAD = [  # (test id, the field the error must name, the change to a good observation)
    ("nan", "position", _set(["position"], [NAN, 0.0])),
    ("inf", "velocity", _set(["velocity"], [0.0, INF])),
    ("shape", "goal", _set(["goal"], [1.0, 2.0, 3.0])),
    ("zero_own_radius", "radius", _set(["radius"], 0.0)),
    ("negative_own_radius", "radius", _set(["radius"], -0.1)),
    ("string_radius", "radius", _set(["radius"], "0.15")),
    ("beyond_float32", "position", _set(["position"], [1e39, 0.0])),
    ("not_a_list", "neighbours", _set(["neighbours"], {"position": [1.0, 0.0]})),
    ("neighbour_nan", "neighbours[1].position", _set(["neighbours", 1, "position"],
                                                     [0.0, NAN])),
    ("neighbour_at_own_position", "neighbours[2].position",
     _set(["neighbours", 2, "position"], [0.0, 0.0])),
    ("neighbour_velocity_shape", "neighbours[0].velocity",
     _set(["neighbours", 0, "velocity"], [0.1])),
    ("neighbour_negative_radius", "neighbours[0].radius",
     _set(["neighbours", 0, "radius"], -0.15)),
    ("neighbour_missing_radius", "neighbours[1].radius",
     _set(["neighbours", 1, "radius"], DELETE)),
    ("neighbour_unknown_key", "neighbours[0].speed", _set(["neighbours", 0, "speed"], 1.0)),
    ("obstacle_inf", "obstacles[0].centre", _set(["obstacles", 0, "centre"], [INF, 0.0])),
    ("obstacle_negative_radius", "obstacles[0].radius",
     _set(["obstacles", 0, "radius"], -0.5)),
    ("obstacle_unknown_key", "obstacles[0].center",
     _set(["obstacles", 0, "center"], [1.0, 1.0])),
    ("missing_goal", "goal", _set(["goal"], DELETE)),
    ("unknown_key", "heading", _set(["heading"], 0.0)),
]


@pytest.mark.parametrize(("field", "change"), [pytest.param(f, c, id=i) for i, f, c in BAD])
def test_bad_observation_is_refused_naming_the_field(small, field, change):
    with pytest.raises(InputError) as err:
        small.act(change(_good()))
    assert err.value.field == field, str(err.value)
    assert str(err.value).startswith(field)


def test_observation_built_directly_is_checked_too():
    with pytest.raises(InputError, match=r"^neighbours\[0\]\.position "):
        Observation(**ORIGIN, neighbours=[Neighbour([1e-10, 0.0], [0.0, 0.0], 0.15)])
    with pytest.raises(InputError, match=r"^obstacles\[1\] "):
        Observation(**ORIGIN, obstacles=[OBSTACLES[0], (1.0, 2.0)])


@pytest.mark.parametrize(("kwargs", "field"), [
    (dict(cbf_params=(0.0, 1.0, 1.0, 1.0)), "zeta_a"),
    (dict(cbf_params=(1.0, 1.0, 1.0, 0.5)), "eta_o"),
    (dict(cbf_params=(1.0, 1.0, 1.0)), "cbf_params"),
    (dict(cbf_params={"zeta_a": 1.0}), "cbf_params"),
    (dict(cbf_params=THETA, max_neighbours=0), "max_neighbours"),
    (dict(cbf_params=THETA, max_obstacles=1.5), "max_obstacles"),
    (dict(cbf_params=THETA, controller_config={"sigma": 2.0}), "controller_config"),
])
def test_bad_controller_arguments_are_refused(kwargs, field):
    with pytest.raises(InputError) as err:
        RobotController.fixed(**kwargs)
    assert err.value.field == field


def test_default_slots_follow_the_policy():
    knn = PolicyConfig(hidden=16, max_agent_neighbours=12, max_obstacle_neighbours=3)
    robot = RobotController(NET, knn)
    assert (robot.max_neighbours, robot.max_obstacles) == (12, 8)
    named = RobotController.fixed({"zeta_a": 1, "zeta_o": 2, "eta_a": 1, "eta_o": 2})
    np.testing.assert_array_equal(named.fixed_cbf_params, [1, 2, 1, 2])


# -- from a run folder ---------------------------------------------------------------------

TINY = make_scenario([[-0.7, 0.5], [0.7, -0.5]], [[0.7, 0.5], [-0.7, -0.5]], [[0.0, 0.0]],
                     max_steps=5, name="tiny")


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    """A run folder as jcbf.train writes it, with one checkpoint (step 3) of an untrained
    runner (no PPO update is compiled: the checkpoint's format is what matters here)."""
    path = tmp_path_factory.mktemp("run")
    config, net = write_untrained_run(path, TINY, POLICY, step=3, num_envs=2)
    return path, config, net


def test_from_run_loads_the_trained_policy_and_its_controller(run_dir):
    path, config, net = run_dir
    robot = RobotController.from_run(path)
    assert robot.source == {"policy": "online", "run": str(path), "step": 3}
    assert robot.policy_config == POLICY and robot.controller_config == config.controller
    assert (robot.max_neighbours, robot.max_obstacles) == (8, 8)
    reference = RobotController(net, POLICY, config.controller)
    obs = Observation.from_dict(_good())
    _same(robot.act(obs), reference.act(obs))
    with pytest.raises(InputError) as err:
        RobotController.from_run(path, step=7)
    assert err.value.field == "step"


def test_from_run_refuses_what_is_not_a_run(tmp_path):
    for target in (tmp_path, tmp_path / "missing"):
        with pytest.raises(InputError) as err:
            RobotController.from_run(target)
        assert err.value.field == "run_dir"


# -- the fast path: vectorised checks, one packed buffer in and out (issue 27) ------------


@pytest.mark.parametrize(("field", "change"), [pytest.param(f, c, id=i) for i, f, c in BAD])
def test_fast_checks_accept_nothing_the_field_checks_refuse(field, change):
    """Every broken observation falls through the fast checks (to the per-field checks
    that name the field)."""
    assert fast_arrays(change(_good())) is None


def _random_dict(rng) -> dict:
    def vec(scale=3.0):
        return [float(x) for x in rng.uniform(-scale, scale, 2)]
    return {"position": vec(), "velocity": vec(0.5), "goal": vec(), "radius": 0.15,
            "neighbours": [{"position": vec(), "velocity": vec(0.5),
                            "radius": float(rng.uniform(0, 0.3))}
                           for _ in range(rng.integers(0, 6))],
            "obstacles": [{"centre": vec(), "radius": float(rng.uniform(0, 0.8))}
                          for _ in range(rng.integers(0, 4))]}


def test_fast_checks_give_the_field_checks_values():
    rng = np.random.default_rng(0)
    for _ in range(50):
        data = _random_dict(rng)
        fast = fast_arrays(data)
        slow = observation_arrays(Observation.from_dict(data))
        assert fast is not None
        for a, b in zip(fast, slow, strict=True):
            np.testing.assert_array_equal(np.asarray(a, np.float64).reshape(np.shape(b)), b)
    # Valid but unusual forms (tuples, numpy numbers, integer radii) are left to the
    # field checks, which accept them.
    data = _random_dict(rng)
    assert fast_arrays({**data, "radius": np.float32(0.15)}) is None
    assert fast_arrays({**data, "neighbours": tuple(data["neighbours"])}) is None
    assert fast_arrays({**data, "radius": 1}) is not None


def test_packed_observation_round_trip_and_layout():
    k, m = 3, 2
    layout = robot_core.input_layout(k, m)
    assert robot_core.input_size(k, m) == 7 + 6 * k + 4 * m
    ends = [offset + int(np.prod(shape, dtype=int)) for _, offset, shape in layout]
    assert [offset for _, offset, _ in layout[1:]] == ends[:-1]  # contiguous, in order
    rng = np.random.default_rng(1)
    padding = pad_observation(Observation.from_dict(_random_dict(rng)), k, m, sigma=2.0)
    view = padding.view
    again = robot_core.unpack_observation(robot_core.pack_observation(view), k, m, np)
    for name, _, _ in layout:
        np.testing.assert_array_equal(getattr(again, name), getattr(view, name))
    assert view.neighbour_mask.dtype == bool


def test_act_is_the_core_on_the_padded_view(small):
    """The packed, ahead-of-time compiled call gives the jitted core's command."""
    rng = np.random.default_rng(2)
    for _ in range(5):
        data = _random_dict(rng)
        cmd = small.act(data)
        out = jax.device_get(small.act_padded(small.pad(data).view))
        np.testing.assert_array_equal(cmd.u, out.u)
        np.testing.assert_array_equal(cmd.cbf_params, out.cbf_params)
        assert cmd.solver_status == int(out.status) and cmd.delta == float(out.delta)
