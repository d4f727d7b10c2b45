"""The interacting `singularity` and the dense `cross_dense`: the properties that make
them test the paper's claims (issue 13), checked on the seeded layouts themselves."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jcbf.config import ControllerConfig
from jcbf.model import env, qp
from jcbf.model.controller import agent_problems
from jcbf.rollout.scan import episode_keys
from jcbf.scenarios import get_scenario

# The experiments' two seed ranges (search 1000.., test 0..), 20 each.
SEEDS = list(range(20)) + list(range(1000, 1020))


def reset_states(scenario, seeds):
    """The initial states of `seeds`, drawn exactly as every rollout draws them."""
    params = env.make_env_params(scenario, ControllerConfig())
    keys = jax.vmap(lambda k: jax.random.split(k)[0])(episode_keys(seeds))
    return params, jax.vmap(lambda k: env.reset(k, params))(keys)


def line_offsets(starts, goals, obstacles):
    """[N, M] distance (m) of every obstacle centre from each agent's start-goal segment."""
    ab = goals - starts
    t = np.clip(np.einsum("nmk,nk->nm", obstacles[None] - starts[:, None], ab)
                / np.sum(ab * ab, -1)[:, None], 0.0, 1.0)
    closest = starts[:, None] + t[..., None] * ab[:, None]
    return np.linalg.norm(closest - obstacles[None], axis=-1)


def test_singularity_every_straight_line_runs_through_an_obstacle_centre():
    scenario = get_scenario("singularity")
    _, states = reset_states(scenario, SEEDS)
    jitter = scenario.perturb
    for k in range(len(SEEDS)):
        offsets = line_offsets(np.asarray(states.positions[k]), np.asarray(states.goals[k]),
                               np.asarray(states.obstacles[k]))
        # Hand bound: start and goal each move <= jitter per axis, so the segment moves
        # <= jitter * sqrt(2) at every point.
        assert np.all(offsets.min(axis=1) <= jitter * np.sqrt(2) + 1e-6)
        # ...and that obstacle sits between start and goal, blocking the line.
        assert np.all(offsets.min(axis=1) < scenario.obstacle_radii[0])
    # The jitter is independent per agent (not a common shift): the lines are not all
    # displaced by the same vector.
    displacement = np.asarray(states.positions) - scenario.starts[None]
    assert np.ptp(displacement, axis=1).max() > 1e-3


def test_singularity_obstacle_gap_is_closed_to_an_agent():
    s = get_scenario("singularity")
    gap = np.linalg.norm(s.obstacles[0] - s.obstacles[1]) - s.obstacle_radii.sum()
    assert gap == pytest.approx(0.2)
    assert gap < 2 * s.agent_radii.max()


def test_singularity_agents_sense_each_other_at_the_start_in_every_seed():
    scenario = get_scenario("singularity")
    params, states = reset_states(scenario, SEEDS)
    p = np.asarray(states.positions)  # [S, N, 2]
    dist = np.linalg.norm(p[:, :, None] - p[:, None], axis=-1)
    dist[:, np.arange(p.shape[1]), np.arange(p.shape[1])] = np.inf
    assert np.all(dist.min(axis=(1, 2)) < float(params.sigma))


def active_agent_rows(scenario, seeds, cbf_params, num_steps):
    """[S] bool: in some step of the fixed-CBF episode, some agent's agent-agent CBF row
    holds with equality at its QP solution (a binding row, not one merely in range)."""
    params, states = reset_states(scenario, seeds)
    n = scenario.num_agents
    theta = jnp.broadcast_to(jnp.asarray(cbf_params, jnp.float32), (n, 4))

    def body(state, _):
        problems = agent_problems(state, theta, params)
        sol = jax.vmap(lambda prob: qp.solve(prob, params.solver))(problems)
        lhs = jnp.einsum("nkd,nd->nk", problems.cbf_g[:, :n], sol.u)
        slack = problems.cbf_h[:, :n] - lhs
        moving = (sol.status == qp.SOLVED) & ~state.reached & ~state.done
        binding = (problems.cbf_mask[:, :n] & (jnp.abs(slack) < 1e-4)
                   & moving[:, None]).any()
        next_state, _, _, _ = env.step(state, theta, params)
        next_state = jax.tree.map(lambda a, b: jnp.where(state.done, a, b), state,
                                  next_state)
        return next_state, binding

    def episode(state):
        return jax.lax.scan(body, state, None, length=num_steps)[1].any()

    return np.asarray(jax.jit(jax.vmap(episode))(states))


# The grid's conservative corner and (about) the best collision-free combination of the
# 10 x 10 search: an agent-agent row binds in every seed.
@pytest.mark.parametrize("cbf_params", [(0.1, 0.1, 1.0, 1.0), (0.28, 0.28, 1.22, 1.22)])
def test_singularity_agent_rows_become_active_in_every_seed(cbf_params):
    assert active_agent_rows(get_scenario("singularity"), SEEDS, cbf_params, 300).all()


def test_singularity_agent_rows_become_active_with_aggressive_cbfs_too():
    # Measured: 39 of the 40 seeds at zeta = 1 and 37 at zeta = 10 (there an agent can
    # slip round its obstacle on the obstacle row alone before its pair meets it).
    for cbf_params in [(1.0, 1.0, 1.5, 1.5), (10.0, 10.0, 2.0, 2.0)]:
        active = active_agent_rows(get_scenario("singularity"), SEEDS, cbf_params, 300)
        assert active.mean() >= 0.9


def test_collinear_singularity_agents_never_interact():
    scenario = get_scenario("singularity_collinear")
    assert not active_agent_rows(scenario, SEEDS[:4], (1.0, 1.0, 1.5, 1.5), 300).any()


def test_cross_dense_layout():
    s = get_scenario("cross_dense")
    assert s.num_agents == 8 and s.num_obstacles == 4
    # Straight across along its road: one coordinate kept, the other negated.
    travel = s.goals - s.starts
    assert np.all(np.isclose(travel, 0.0).sum(axis=1) == 1)
    np.testing.assert_allclose(np.abs(travel).sum(axis=1), 4.4)
    directions = {tuple(np.sign(t)) for t in travel}
    assert len(directions) == 4
    # Roads between obstacle surfaces: 2 * 0.9 - 2 * 0.5 = 0.8 m, two agents abreast.
    road = 2 * np.abs(s.obstacles[0, 0]) - 2 * s.obstacle_radii[0]
    assert road == pytest.approx(0.8)
    assert 2 * 2 * s.agent_radii.max() < road < 3 * 2 * s.agent_radii.max()
