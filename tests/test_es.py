"""The ES trainer (jcbf.train.es): ranks and fitness against hand values, the estimator
against a known gradient, and a short run that moves only the mean head and resumes bit
for bit."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import assert_resume_is_bit_identical, make_scenario, train_run

from jcbf import train
from jcbf.cli import train as train_cli
from jcbf.common.errors import InputError
from jcbf.config import ESConfig, PolicyConfig, TrainConfig
from jcbf.model import env
from jcbf.train import es

# Two agents swapping head-on, 1 m apart (a 0.04 m offset): the agent rows bind where they
# meet, so how far they get (the fitness) depends on the gains.
SCENARIO = make_scenario([[-0.5, 0.02], [0.5, -0.02]], [[0.5, 0.02], [-0.5, -0.02]],
                         [[0.0, 1.4]], max_steps=40, perturb=0.05)
ES = ESConfig(population=4, episodes=2, sigma=0.01)
CONFIG = dataclasses.replace(TrainConfig(), scenario=None, scenario_file="tiny.json",
                             updates=4, checkpoint_every=2, eval_episodes=0, algo="es",
                             es=ES, policy=PolicyConfig(hidden=8))


def test_centred_ranks_hand_values():
    np.testing.assert_allclose(es.centred_ranks(jnp.array([3.0, 1.0, 2.0])), [0.5, -0.5, 0.0])
    # Ties share their mean rank: the two 1s hold ranks 1 and 2 of 0..3, so 1.5 each.
    np.testing.assert_allclose(es.centred_ranks(jnp.array([1.0, 1.0, 0.0, 5.0])),
                               [0.0, 0.0, -0.5, 0.5])
    np.testing.assert_allclose(es.centred_ranks(jnp.array([2.0, 2.0, 0.0])),
                               [0.25, 0.25, -0.5])
    np.testing.assert_allclose(es.centred_ranks(jnp.zeros(4)), 0.0)


def test_fitness_hand_values():
    metrics = {"episode_success": jnp.array([1.0, 0.0, 1.0]),
               "success": jnp.array([1.0, 0.75, 1.0]),
               "spl": jnp.array([0.8, 0.5, 0.9]),
               "deep_collisions": jnp.array([0.0, 0.0, 3.0]),
               "remaining": jnp.array([0.0, 0.5, 0.0])}
    np.testing.assert_allclose(es.fitness(metrics, collision_weight=2.0),
                               [2.08, 0.75, 2.09 - 2.0], rtol=1e-6)


def test_ascent_direction_follows_a_known_gradient():
    """f(x) = -|x - c|^2 at x = 0 has gradient 2c; antithetic ranked perturbations
    estimate its direction (cosine near 1 with many members)."""
    target = jnp.array([1.0, -2.0, 0.5, 0.0, 3.0])
    half = jax.random.normal(jax.random.PRNGKey(0), (256, 5))
    directions = jnp.concatenate([half, -half])
    sigma = 0.1
    scores = -jnp.sum((sigma * directions - target) ** 2, axis=1)
    ascent = es.ascent_direction(scores, directions, sigma)
    cosine = jnp.dot(ascent, target) / (jnp.linalg.norm(ascent) * jnp.linalg.norm(target))
    assert float(cosine) > 0.95
    # Scale-free: any increasing map of the scores gives the same estimate.
    np.testing.assert_allclose(es.ascent_direction(jnp.exp(scores), directions, sigma),
                               ascent, rtol=1e-6)


def test_config_and_flags():
    with pytest.raises(InputError, match="population"):
        ESConfig(population=5)
    with pytest.raises(InputError, match="sigma"):
        ESConfig(sigma=0.0)
    parser = train_cli.build_parser()
    args = parser.parse_args(["--scenario", "poc", "--out", "x", "--algo", "es",
                              "--population", "8", "--es-episodes", "3", "--es-sigma", "0.01",
                              "--learning-rate", "1e-4"])
    config = train_cli.config_from_args(args, TrainConfig())
    assert config.es == ESConfig(population=8, episodes=3, sigma=0.01, learning_rate=1e-4)
    assert config.ppo == TrainConfig().ppo and config.num_envs == 24
    assert train_cli.main(["--scenario", "poc", "--out", "x", "--population", "8"]) == 2
    args = parser.parse_args(["--scenario", "poc", "--out", "x", "--algo", "es",
                              "--es-distance", "geodesic", "--es-geodesic-grid", "32"])
    config = train_cli.config_from_args(args, TrainConfig())
    assert (config.es.distance, config.es.geodesic_grid) == ("geodesic", 32)
    with pytest.raises(InputError, match="^distance "):
        ESConfig(distance="manhattan")
    with pytest.raises(InputError, match="geodesic_grid"):
        ESConfig(geodesic_grid=4)


def test_geodesic_remaining_is_the_ratio_of_the_paths_around_the_disk():
    """One agent pressed against a disk between it and its goal, then a step sideways and
    a little back: the straight-line remaining grows, the geodesic one shrinks, by the
    exact tangent-arc-tangent lengths (tests/test_geodesic.py)."""
    from test_geodesic import around_disk

    pressed, aside, goal = [0.0, 0.7], [0.45, 0.75], [0.0, -2.0]
    scenario = make_scenario([pressed], [goal], [[0.0, 0.0]], perturb=0.0)
    params = env.make_env_params(scenario)
    starts, goals = jnp.array([pressed]), jnp.array([goal])
    obstacles = jnp.asarray(scenario.obstacles, jnp.float32)
    fields = es.geodesic_fields(starts, goals, obstacles, params, 96)
    got = float(es.geodesic_remaining(fields, starts, jnp.array([aside]), goals, params))
    exact = around_disk(aside, goal, (0.0, 0.0), 0.65) / around_disk(pressed, goal,
                                                                       (0.0, 0.0), 0.65)
    assert exact < 1.0 and abs(got - exact) < 0.03
    np.testing.assert_allclose(float(es.geodesic_remaining(fields, starts, starts, goals,
                                                           params)), 1.0, rtol=1e-6)


def test_geodesic_fitness_is_the_straight_one_where_nothing_is_in_the_way(straight):
    """The swap's agents meet each other, not the obstacle (1.4 m off their line): the
    first update's geodesic remaining (the same episodes: same start and key) is the
    straight-line one, to the grid's error."""
    _, _, rows = straight
    params = env.training_env_params(SCENARIO, CONFIG.controller)
    config = dataclasses.replace(es.resolve_horizon(ES, params), distance="geodesic",
                                 geodesic_grid=48)
    start = train.build_runner(dataclasses.replace(CONFIG, es=config), params)
    update, _ = es.compile_es_update(start, params, config, CONFIG.policy)
    _, metrics = update(start, params)
    assert 0.0 < rows[0]["remaining"] < 1.0
    assert abs(float(metrics["remaining"]) - rows[0]["remaining"]) < 0.05
    assert float(metrics["success"]) == rows[0]["success"]  # the same episodes


@pytest.fixture(scope="module")
def straight(tmp_path_factory):
    return train_run(CONFIG, SCENARIO, tmp_path_factory.mktemp("es"))


def test_update_moves_only_the_mean_head(straight):
    _, runner, rows = straight
    params = env.training_env_params(SCENARIO, CONFIG.controller)
    start = train.build_runner(dataclasses.replace(CONFIG, es=es.resolve_horizon(ES, params)),
                               params)
    assert int(runner.update) == 4
    for group, before in start.net_params["params"].items():
        after = runner.net_params["params"][group]
        moved = any(not np.array_equal(a, b) for a, b in zip(
            jax.tree.leaves(before), jax.tree.leaves(after), strict=True))
        assert moved == (group in es.PERTURBED), group
    for row in rows:
        assert row["episodes"] == ES.population * ES.episodes
        assert row["env_steps"] % (ES.population * ES.episodes * SCENARIO.max_steps) == 0
        for name in ("fitness_mean", "fitness_max", "episode_success", "success"):
            assert np.isfinite(row[name]), name
        assert row["fitness_max"] >= row["fitness_mean"]


def test_resume_is_bit_identical(straight, tmp_path):
    _, runner, _ = straight
    assert_resume_is_bit_identical(CONFIG, SCENARIO, runner, tmp_path)


def test_es_learns_shares_on_top_of_a_run_without_them(straight, tmp_path):
    """A share head fine-tuned by ES from a run trained without shares (PPO cannot train
    them): the source's groups load bit for bit, the shares start at the fresh network's
    (~1/2, the reciprocal rows), and ES's update moves the shares' g too, while every
    share stays a valid split (s_ij + s_ji <= 1 on every edge)."""
    import shutil

    from jcbf import policies, runs
    from jcbf.config import ControllerConfig
    from jcbf.runs.policy import load_policy

    source = tmp_path / "source"  # the fixture's run, made a whole run folder as the CLI does
    shutil.copytree(straight[0], source)
    runs.write_run_files(source, CONFIG, SCENARIO)
    policy = dataclasses.replace(CONFIG.policy, outputs=("gains", "share"))
    config = dataclasses.replace(
        CONFIG, policy=policy, init_from=str(source), init_step=4,
        controller=ControllerConfig(neighbour_model="reciprocal"))
    params = env.training_env_params(SCENARIO, config.controller)
    config = dataclasses.replace(config, es=es.resolve_horizon(ES, params))
    start = train.build_runner(config, params)
    fresh = train.build_runner(dataclasses.replace(config, init_from=None), params)
    loaded, _, _ = load_policy(source, 4)
    groups = start.net_params["params"]
    assert set(groups) == set(loaded["params"]) | {"share"}
    for group, values in loaded["params"].items():
        for a, b in zip(jax.tree.leaves(values), jax.tree.leaves(groups[group]), strict=True):
            np.testing.assert_array_equal(a, b)
    for a, b in zip(jax.tree.leaves(fresh.net_params["params"]["share"]),
                    jax.tree.leaves(groups["share"]), strict=True):
        np.testing.assert_array_equal(a, b)
    update, _ = es.compile_es_update(start, params, config.es, policy)
    after, _ = update(start, params)
    for group in groups:
        moved = any(not np.array_equal(a, b) for a, b in zip(
            jax.tree.leaves(groups[group]),
            jax.tree.leaves(after.net_params["params"][group]), strict=True))
        assert moved == (group in es.PERTURBED), group
    state = jax.tree.map(lambda x: x[0], after.env_state)
    shares = np.asarray(policies.OnlineCBF(after.net_params, params, policy)(
        jax.random.PRNGKey(0), state).extras["pair_shares"])
    assert np.all(shares + shares.T <= 1.0) and np.all(shares >= 0.0)
    # Another policy change than the share output is still refused.
    with pytest.raises(InputError, match="init_from"):
        train.build_runner(dataclasses.replace(config, policy=dataclasses.replace(
            policy, hidden=16)), params)
