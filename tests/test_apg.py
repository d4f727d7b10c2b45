"""The APG trainer (jcbf.train.apg): its gradient against central finite differences in
float64, one trace per update, bit-identical resume, finite gradients on degenerate
geometry, and the CLI."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import assert_resume_is_bit_identical, make_scenario, make_state, train_run

from jcbf.cli import train as train_cli
from jcbf.config import APGConfig, PolicyConfig, SolverConfig, TrainConfig
from jcbf.model import env, qp
from jcbf.runs import checkpoint
from jcbf.train.apg import update as apg
from jcbf.train.runner import build_runner
from jcbf.train.sharding import env_mesh, shard_runner

# 2 agents crossing near 1 obstacle: their CBF rows bind within a few steps.
SCENARIO = make_scenario([[-0.8, 0.3], [0.8, -0.3]], [[0.8, 0.3], [-0.8, -0.3]],
                         [[0.0, 0.0]], max_steps=40, perturb=0.05)
POLICY = PolicyConfig(hidden=8)
APG = APGConfig(num_envs=4, horizon=5, critic_epochs=1, critic_minibatches=2)
CONFIG = dataclasses.replace(TrainConfig(), scenario=None, scenario_file="tiny.json",
                             updates=4, checkpoint_every=2, eval_episodes=0, algo="apg",
                             apg=APG, policy=POLICY)


def _f64(tree):
    return jax.tree.map(lambda x: x.astype(jnp.float64)
                        if hasattr(x, "dtype") and jnp.issubdtype(x.dtype, jnp.floating)
                        else x, tree)


def test_window_gradient_matches_central_differences_in_float64():
    """d(-J)/d(one policy parameter), H = 5, 2 agents and 1 obstacle, float64."""
    with jax.enable_x64(True):
        params = _f64(env.make_env_params(SCENARIO))
        config = dataclasses.replace(APG, num_envs=1, critic_minibatches=1)
        runner = apg.init_apg_runner(jax.random.PRNGKey(3), params, config, POLICY)
        runner = _f64(runner.replace(env_state=runner.env_state.replace(
            t=jnp.zeros_like(runner.env_state.t))))
        actor, critic = apg.split_params(runner.net_params)
        # A policy that moves the CBF parameters: a visible bias on the head.
        actor["actor_mean"]["bias"] = jnp.array([0.4, -0.3, 0.5, 0.2])
        key = jax.random.PRNGKey(0)

        def window_loss(bias):
            a = dict(actor, actor_mean=dict(actor["actor_mean"], bias=bias))
            return apg._window(a, critic, runner, params, config, POLICY, key)[0]

        # One program for the value and the gradient (the differences use its value).
        value_and_grad = jax.jit(jax.value_and_grad(window_loss))
        loss = lambda b: value_and_grad(b)[0]  # noqa: E731
        bias = actor["actor_mean"]["bias"]
        grad = value_and_grad(bias)[1]
        eps = 1e-6
        for k in range(4):
            e = jnp.zeros(4).at[k].set(eps)
            fd = (loss(bias + e) - loss(bias - e)) / (2 * eps)
            np.testing.assert_allclose(float(grad[k]), float(fd), rtol=1e-4, atol=1e-9)
        assert float(jnp.max(jnp.abs(grad))) > 1e-6  # the window's return does depend on it


def _avals(tree):
    return [(x.shape, x.dtype) for x in jax.tree.leaves(tree)]


@pytest.fixture(scope="module")
def straight(tmp_path_factory):
    return train_run(CONFIG, SCENARIO, tmp_path_factory.mktemp("apg"))


def test_update_keeps_its_types_and_moves_both_networks(straight):
    """The run's 4 updates call one ahead-of-time compiled executable
    (jcbf.train.compile), which refuses any other shape, dtype or weak type: so the
    update's output state has its input's types and a jit of it traces once. Its
    metrics are finite and both networks move; log_std takes no part."""
    _, runner, rows = straight
    params = env.training_env_params(SCENARIO, CONFIG.controller)  # what train() plays
    start = apg.init_apg_runner(jax.random.PRNGKey(CONFIG.seed), params, APG, POLICY)
    assert _avals(runner) == _avals(start) and int(runner.update) == 4
    for name in ("actor_loss", "grad_norm", "value_loss", "infeasible_rate", "frozen_rate",
                 "clamped_rate", "corner_rate", "weak_rate"):
        assert all(np.isfinite(row[name]) for row in rows), name
    assert all(row["grad_finite"] == 1.0 for row in rows)
    before_actor, before_critic = apg.split_params(start.net_params)
    after_actor, after_critic = apg.split_params(runner.net_params)
    moved = lambda a, b: any(not np.array_equal(x, y) for x, y in
                             zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True))
    assert moved(before_actor["actor"], after_actor["actor"])
    assert moved(before_critic, after_critic)
    np.testing.assert_array_equal(before_actor["log_std"], after_actor["log_std"])


def test_resume_is_bit_identical(straight, tmp_path):
    _, runner, rows = straight
    assert_resume_is_bit_identical(CONFIG, SCENARIO, runner, tmp_path)
    assert checkpoint.available_steps(checkpoint.manager(tmp_path, create=False)) == [2, 4]
    assert rows[-1]["env_steps"] == 4 * APG.num_envs * APG.horizon


DEGENERATE = {  # positions [2, 2], obstacle [1, 2] (cf. tests/test_degenerate.py)
    "touching_obstacle": ([[-0.65, 0.0], [0.8, -0.3]], [[0.0, 0.0]]),
    "touching_agent": ([[0.0, 0.6], [0.3, 0.6]], [[0.0, -1.0]]),
    "inside_obstacle": ([[0.1, 0.0], [0.8, -0.3]], [[0.0, 0.0]]),
    "coincident_agents": ([[0.5, 0.5], [0.5, 0.5]], [[-1.0, -1.0]]),
    "at_goal": ([[0.8, 0.3], [0.0, 1.0]], [[0.0, 0.0]]),  # agent 0 on its goal
}


def test_gradients_are_finite_on_degenerate_states(straight):
    """Every case through the trained run's own update (the executable its fixture
    compiled, no new program): an update whose window starts from these states has a
    finite actor loss and gradient (``grad_finite``: the update zeroes a non-finite
    gradient and says so), and the logged rates see the cases: overlaps clamp alpha(h),
    at_goal agents are frozen."""
    params = env.training_env_params(SCENARIO, CONFIG.controller)  # what train() plays
    runner = build_runner(CONFIG, params)
    states = [make_state(params, p, SCENARIO.goals, o) for p, o in DEGENERATE.values()]
    # APG.num_envs environments per update: the cases in two batches, the second padded
    # with the first cases again.
    order = list(range(len(states)))
    batches = [order[:APG.num_envs], (order[APG.num_envs:] + order)[:APG.num_envs]]
    clamped = frozen = 0.0
    for batch in batches:
        start = shard_runner(runner.replace(env_state=jax.tree.map(
            lambda *x: jnp.stack(x), *[states[i] for i in batch])), env_mesh())
        update, _ = apg.compile_apg_update(start, params, APG, POLICY)
        _, metrics = update(start, params)
        assert float(metrics["grad_finite"]) == 1.0, batch
        assert np.isfinite(float(metrics["actor_loss"])), batch
        assert np.isfinite(float(metrics["grad_norm"])), batch
        clamped += float(metrics["clamped_rate"])
        frozen += float(metrics["frozen_rate"])
    assert clamped > 0 and frozen > 0


def _qp(g, h, goal):
    goal = jnp.asarray(goal, jnp.float32)
    return qp.CLFCBFQP(clf_a=-2.0 * goal, clf_b=-jnp.sum(goal**2),
                       cbf_g=jnp.asarray(g, jnp.float32), cbf_h=jnp.asarray(h, jnp.float32),
                       cbf_mask=jnp.ones(len(h), bool), u_max=jnp.float32(0.5),
                       xi=jnp.float32(10.0))


def test_degenerate_active_sets_by_hand():
    """Goal far to the north-east: u* is the box corner (0.5, 0.5). A CBF row
    u_x + u_y <= 1 through that corner makes three tight polygon rows, one of them (at
    least) with a zero multiplier; moved away (<= 3) it is slack; a row u_x <= 0.2 alone
    with the goal due east is a regular active set."""
    solver = SolverConfig()
    flags = jax.jit(lambda p: apg.degenerate_active_set(p, solver))
    corner, weak = flags(_qp([[1.0, 1.0]], [1.0], [5.0, 5.0]))
    assert bool(corner) and bool(weak)
    corner, weak = flags(_qp([[1.0, 1.0]], [3.0], [5.0, 5.0]))
    assert not bool(corner) and not bool(weak)
    problem = _qp([[1.0, 0.0]], [0.2], [5.0, 0.0])
    np.testing.assert_allclose(jax.jit(lambda p: qp.solve(p, solver).u)(problem), [0.2, 0.0],
                               atol=1e-6)
    corner, weak = flags(problem)
    assert not bool(corner) and not bool(weak)


def test_cli_maps_algo_flags():
    parser = train_cli.build_parser()
    args = parser.parse_args(["--scenario", "poc", "--out", "x", "--algo", "apg",
                              "--horizon", "16", "--num-envs", "64"])
    config = train_cli.config_from_args(args, TrainConfig())
    assert config.algo == "apg" and config.apg.horizon == 16 and config.apg.num_envs == 64
    assert config.ppo.num_envs == TrainConfig().ppo.num_envs
    assert config.env_steps_per_update == 64 * 16
    assert train_cli.main(["--scenario", "poc", "--out", "x", "--horizon", "16"]) == 2
