"""Perception models (jcbf.model.perception): what robots sense, never the true state.

Level 0 must change nothing, bit for bit, through the whole sensed path (policy and QP);
noise, delay and drops are seeded and reproducible; each model does what it says on a
hand-made history; the fallbacks equal the neighbour models they name.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import USER_CODEGEN, make_scenario

from jcbf.common.errors import InputError
from jcbf.config import ControllerConfig, PerceptionConfig, PolicyConfig
from jcbf.model import env, perception
from jcbf.policies import FixedCBF, OnlineCBF, gnn
from jcbf.rollout.runner import compiled_episodes, compiled_perception_episodes, episodes
from jcbf.rollout.scan import episode_keys

# Four agents that meet in the middle, with one obstacle: agent rows and obstacle rows.
SCENARIO = make_scenario([[-1.0, 0.1], [1.0, -0.1], [0.1, 1.0], [-0.1, -1.0]],
                         [[1.0, 0.1], [-1.0, -0.1], [0.1, -1.0], [-0.1, 1.0]],
                         [[1.6, 1.6]], max_steps=60, perturb=0.05)
PARAMS = env.make_env_params(SCENARIO, ControllerConfig())
SEEDS = [0, 1, 2]
THETA = jnp.asarray([[1.0, 1.0, 1.5, 1.5]], jnp.float32)


def run(policy, perception_config=None, params=PARAMS, seeds=SEEDS, play=compiled_episodes):
    level = (None if perception_config is None
             else perception.perception_params(perception_config))
    return jax.device_get(play(episode_keys(seeds), params, policy, 60, perception=level))


# The episodes compiled with the users' CPU emitters, for bit-for-bit claims between two
# differently written programs (tests/conftest.py).
users_episodes = jax.jit(episodes, static_argnames=("num_steps", "policy_axis"),
                         compiler_options=USER_CODEGEN)


def view(key, history, obstacles, config):
    return perception.perceive(key, history, obstacles, perception.perception_params(
        config, history.positions.shape[0]))


def online_policy():
    config = PolicyConfig(hidden=16)
    net = gnn.init(jax.random.PRNGKey(3), PARAMS, config)
    return OnlineCBF(net_params=net, env_params=PARAMS, config=config, deterministic=False)


def assert_same(a, b):
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


# The online case runs the same QP rows on the sensed view as the fixed one, and the
# policy's graph too; the fixed case alone is in make test-slow.
@pytest.mark.parametrize("make_policy", [
    pytest.param(lambda: FixedCBF(THETA[0]), marks=pytest.mark.slow), online_policy],
    ids=["fixed", "online-sampled"])
def test_level_zero_changes_nothing_bit_for_bit(make_policy):
    policy = make_policy()
    assert PerceptionConfig().perfect
    plain = run(policy, play=users_episodes)
    assert_same(plain, run(policy, PerceptionConfig(), play=users_episodes))
    # ...also with the reciprocal fallback chosen but no message dropped.
    assert_same(plain, run(policy, PerceptionConfig(drop_fallback="reciprocal"),
                           play=users_episodes))


@pytest.mark.parametrize("level", [dict(position_noise=0.05), dict(velocity_noise=0.1),
                                   dict(drop=0.5), dict(delay=3)])
def test_models_are_seeded_reproducible_and_change_the_episodes(level):
    policy = online_policy()
    config = PerceptionConfig(**level)
    first, again = run(policy, config), run(policy, config)
    assert_same(first, again)
    base = run(policy)
    assert not np.array_equal(first[0].positions, base[0].positions)
    # The layouts are the seeds' own: the perception stream is separate.
    np.testing.assert_array_equal(first[0].positions[:, 0], base[0].positions[:, 0])


def test_noise_acts_on_sensing_only_the_dynamics_stay_true():
    traj, _ = run(FixedCBF(THETA[0]), PerceptionConfig(position_noise=0.1, velocity_noise=0.1))
    p, u = np.asarray(traj.positions), np.asarray(traj.controls)
    np.testing.assert_allclose(p[:, 1:], p[:, :-1] + float(PARAMS.dt) * u, atol=1e-6)


def _history(num_agents=3, delay=2):
    """A history whose step-k-ago positions are k + agent index / 10, velocities -k."""
    hist = perception.init_history(jnp.zeros((num_agents, 2)), jnp.zeros((num_agents, 2)),
                                   delay)
    for k in range(delay, -1, -1):  # push the oldest first
        p = jnp.full((num_agents, 2), float(k)) + jnp.arange(num_agents)[:, None] / 10
        hist = perception.push_history(hist, p, jnp.full((num_agents, 2), -float(k)))
    return hist


def test_delay_shows_neighbours_as_they_were_k_steps_ago():
    hist = _history(delay=2)
    seen = view(jax.random.PRNGKey(0), hist, jnp.zeros((1, 2)), PerceptionConfig(delay=2))
    p = np.asarray(seen.positions)
    for i in range(3):
        for j in range(3):
            expected = (0.0 if i == j else 2.0) + j / 10  # own now, others 2 steps old
            np.testing.assert_allclose(p[i, j], [expected, expected], atol=1e-7)
    v = np.asarray(seen.velocities)
    assert v[0, 0, 0] == 0.0 and v[0, 1, 0] == -2.0
    # A shorter delay reads the same (longer) history nearer the front.
    seen = view(jax.random.PRNGKey(0), hist, jnp.zeros((1, 2)), PerceptionConfig(delay=1))
    np.testing.assert_allclose(np.asarray(seen.positions)[0, 1], [1.1, 1.1], atol=1e-7)


def test_init_history_fills_the_delay_with_the_start():
    p0 = jnp.arange(6.0).reshape(3, 2)
    hist = perception.init_history(p0, jnp.zeros((3, 2)), 4)
    seen = view(jax.random.PRNGKey(0), hist, jnp.zeros((0, 2)), PerceptionConfig(delay=4))
    np.testing.assert_array_equal(np.asarray(seen.positions),
                                  np.broadcast_to(np.asarray(p0), (3, 3, 2)))


def test_noise_statistics_and_exact_own_state():
    n, m = 40, 30
    hist = perception.init_history(jnp.zeros((n, 2)), jnp.zeros((n, 2)), 0)
    config = PerceptionConfig(position_noise=0.05, velocity_noise=0.2)
    seen = view(jax.random.PRNGKey(1), hist, jnp.zeros((m, 2)), config)
    off = ~np.eye(n, dtype=bool)
    p, v, o = (np.asarray(x) for x in (seen.positions, seen.velocities, seen.obstacles))
    # 1,560 x 2 draws: the sample std is within 5 % of the asked one (about 4 sigmas).
    assert abs(p[off].std() / 0.05 - 1) < 0.05 and abs(p[off].mean()) < 0.005
    assert abs(v[off].std() / 0.2 - 1) < 0.05
    assert abs(o.std() / 0.05 - 1) < 0.05
    assert np.all(p[~off] == 0.0) and np.all(v[~off] == 0.0)  # own state exact
    # Each observer draws its own noise: two observers see agent 0 differently.
    assert not np.allclose(p[1, 0], p[2, 0])


def test_drops_lose_velocities_never_positions_nor_own():
    n = 50
    hist = perception.init_history(jnp.ones((n, 2)), jnp.ones((n, 2)), 0)
    seen = view(jax.random.PRNGKey(2), hist, jnp.zeros((0, 2)), PerceptionConfig(drop=0.3))
    known = np.asarray(seen.velocity_known)
    off = ~np.eye(n, dtype=bool)
    assert np.all(known[~off]) and abs((~known[off]).mean() - 0.3) < 0.03
    v = np.asarray(seen.velocities)
    assert np.all(v[~known] == 0.0) and np.all(v[known] == 1.0)
    assert np.all(np.asarray(seen.positions) == 1.0)


def test_stacked_levels_play_in_one_program_as_they_do_alone():
    configs = [PerceptionConfig(), PerceptionConfig(position_noise=0.05, delay=2),
               PerceptionConfig(drop=0.5, margin=0.05)]
    policy = online_policy()
    together = jax.device_get(compiled_perception_episodes(
        episode_keys(SEEDS), PARAMS, policy, 60, perception.stack_levels(configs)))
    for k, config in enumerate(configs):
        alone = run(policy, config)
        # A longer history (delay capacity 2) must not change a level's episodes.
        # (vmapped over levels XLA may reassociate a sum: equal to float32 rounding.)
        np.testing.assert_allclose(together[0].positions[k], alone[0].positions, atol=1e-5)


def test_every_message_dropped_with_reciprocal_fallback_is_the_reciprocal_model():
    reciprocal = env.make_env_params(SCENARIO, ControllerConfig(neighbour_model="reciprocal"))
    policy = FixedCBF(THETA[0])
    dropped = run(policy, PerceptionConfig(drop=1.0, drop_fallback="reciprocal"))
    model = run(policy, params=reciprocal)
    np.testing.assert_allclose(dropped[0].positions, model[0].positions, atol=1e-6)


def test_margin_keeps_a_larger_clearance():
    head_on = make_scenario([[-0.5, 0.0], [0.5, 0.0]], [[0.5, 0.0], [-0.5, 0.0]],
                            max_steps=60, perturb=0.02)
    params = env.make_env_params(head_on, ControllerConfig())
    policy = FixedCBF(jnp.asarray([10.0, 10.0, 1.0, 1.0]))  # aggressive: they pass close
    _, plain = run(policy, params=params)
    _, wide = run(policy, PerceptionConfig(margin=0.1), params=params)
    # Each agent keeps its own radius + 0.1 from the other's true disk: the pair keeps
    # 0.1 m more than the radii, less the discrete-time slack of an aggressive CBF
    # (measured: 8 mm at zeta = 10; without margin it ends below 1 cm).
    assert np.all(wide["min_clearance"] > 0.1 - 1e-2)
    assert np.all(wide["min_clearance"] > plain["min_clearance"] + 0.05)


@pytest.mark.parametrize("field, value", [
    ("position_noise", -0.1), ("velocity_noise", float("nan")), ("delay", -1),
    ("delay", 1.5), ("drop", 1.2), ("drop_fallback", "guess"), ("margin", -0.01)])
def test_bad_perception_config_names_the_field(field, value):
    with pytest.raises(InputError, match=f"^{field} "):
        dataclasses.replace(PerceptionConfig(), **{field: value})
