"""The ORCA baseline (jcbf.baselines.orca): its obstacle polygons, its episodes on jcbf's
layouts, its records and its command line, with and without pyrvo."""

from __future__ import annotations

import json
import math

import jax
import numpy as np
import pytest
from conftest import make_scenario

from jcbf.baselines import orca
from jcbf.cli import orca as orca_cli
from jcbf.common.errors import InputError
from jcbf.config import PerceptionConfig
from jcbf.model import env
from jcbf.policies import FixedCBF
from jcbf.rollout.records import controller_of, load_rollout
from jcbf.rollout.scan import rollout
from jcbf.scenarios import write_scenario_file

SWAP = make_scenario([[-1.5, 0.02], [1.5, -0.02]], [[1.5, 0.02], [-1.5, -0.02]],
                     [[0.0, 1.2]], max_steps=200, perturb=0.05)


def test_circumscribed_polygon_contains_the_disk():
    centre, radius, sides = (0.3, -1.0), 0.5, 12
    poly = np.asarray(orca.circumscribed_polygon(centre, radius, sides))
    assert poly.shape == (sides, 2)
    np.testing.assert_allclose(np.linalg.norm(poly - centre, axis=1),
                               radius / math.cos(math.pi / sides))
    # Every edge is tangent to the disk: its midpoint is at distance r.
    mids = (poly + np.roll(poly, -1, axis=0)) / 2
    np.testing.assert_allclose(np.linalg.norm(mids - centre, axis=1), radius)
    # Counterclockwise (RVO2's obstacle convention): positive signed area.
    x, y = poly[:, 0], poly[:, 1]
    assert 0.5 * np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y) > 0


def test_config_names_the_field():
    with pytest.raises(InputError, match="time_horizon"):
        orca.ORCAConfig(time_horizon=0.0)
    with pytest.raises(InputError, match="polygon_sides"):
        orca.ORCAConfig(polygon_sides=2)


def test_episode_starts_from_jcbfs_layout_and_respects_the_model():
    pytest.importorskip("pyrvo")
    params = env.make_env_params(SWAP)
    traj = orca.orca_episode(params, seed=3)
    # The same layout as jcbf's own episode of seed 3.
    jcbf = jax.device_get(rollout(jax.random.PRNGKey(3), params, FixedCBF(np.ones(4)), 2))
    np.testing.assert_allclose(traj.positions[0], jcbf.positions[0], atol=1e-6)
    np.testing.assert_allclose(traj.goals, jcbf.goals, atol=1e-6)
    t = int(traj.length)
    speed = np.linalg.norm(traj.controls[:t], axis=-1)
    assert np.all(speed <= float(params.u_max) + 1e-4)
    # Reached agents stand still from then on; the swap gets both home, never touching.
    assert traj.reached[t].all() and t < SWAP.max_steps
    for i in range(2):
        first = int(np.argmax(traj.reached[:, i]))
        np.testing.assert_array_equal(traj.positions[first:, i] - traj.positions[first, i], 0.0)
    gap = np.linalg.norm(traj.positions[: t + 1, 0] - traj.positions[: t + 1, 1], axis=-1)
    assert gap.min() >= 0.3 - 1e-3
    assert np.all(np.isnan(traj.cbf_params))


def test_cli_writes_records_and_eval(tmp_path, capsys):
    pytest.importorskip("pyrvo")
    scenario_file = tmp_path / "swap.json"
    write_scenario_file(SWAP, scenario_file)
    out = tmp_path / "orca"
    code = orca_cli.main(["--scenario-file", str(scenario_file), "--episodes", "2",
                          "--first-seed", "4", "--figures", "1", "--html", "--out", str(out)])
    assert code == 0
    printed = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert printed["controller"] == "orca" and printed["episode_success"] == 1.0
    result = json.loads((out / "eval.json").read_text())
    assert result["seeds"] == [4, 5] and result["orca"]["time_horizon"] == 0.5
    assert result["metrics"]["cause_reached"]["mean"] == 2.0
    record = load_rollout(out / "episode_004.npz")
    assert controller_of(record) == "orca"
    assert (out / "episode_004.html").exists() and (out / "episode_004.png").exists()


def test_cli_without_pyrvo_says_how_to_install(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(orca, "available", lambda: False)
    code = orca_cli.main(["--scenario", "poc", "--out", str(tmp_path / "x")])
    assert code == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: ") and "pip install -e '.[baselines]'" in err
    assert len(err.splitlines()) == 1


@pytest.mark.parametrize("argv, message", [
    (["--time-horizon", "0"], "--time-horizon"),
    (["--noise", "-1"], "--noise"),
    (["--episodes", "0"], "--episodes"),
])
def test_cli_rejects_bad_input(argv, message, tmp_path, capsys):
    code = orca_cli.main(["--scenario", "poc", "--out", str(tmp_path / "x"), *argv])
    assert code == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: ") and message in err and len(err.splitlines()) == 1


def test_search_ranks_collision_free_first_then_success_then_spl():
    def result(success, spl, clearance):
        return {"episode_success": np.array(success), "spl": np.array(spl),
                "min_clearance": np.array(clearance)}

    results = [result([1.0, 1.0], [0.9, 0.9], [0.01, -0.05]),  # best success, collides
               result([0.5, 0.5], [0.7, 0.7], [0.01, 0.02]),
               result([0.5, 0.5], [0.8, 0.8], [0.0, -0.0005]),  # within the tolerance
               result([0.0, 0.5], [0.9, 0.9], [0.1, 0.1])]
    assert orca.rank(results) == 2
    # Nothing collision-free: the success ranking among all.
    assert orca.rank([result([0.2], [0.1], [-1.0]), result([0.4], [0.1], [-1.0])]) == 1
    grid = orca.search_grid(2.0)
    assert len(grid) == len(orca.SEARCH_TIME_HORIZONS) * len(orca.SEARCH_NOISES)
    assert all(c.neighbour_dist == 2.0 and c.time_horizon == c.obstacle_time_horizon
               for c in grid)


# Sensing levels: one that changes nothing (its fallback only acts on dropped messages,
# and none drop), so it runs the per-agent private simulators of sensed ORCA with exact
# views; and a noisy, late one.
INERT = PerceptionConfig(drop_fallback="reciprocal")
NOISY = PerceptionConfig(position_noise=0.02, velocity_noise=0.05, delay=2, drop=0.2)


def test_sensed_orca_with_exact_views_follows_the_shared_simulator():
    """Two independent paths: every agent's private simulator holding the true state
    must give the velocities the one shared simulator gives (RVO2 computes in float32;
    the private path integrates in float64, so they agree to round-off over a while)."""
    pytest.importorskip("pyrvo")
    params = env.make_env_params(SWAP)
    shared = orca.orca_episode(params, seed=1, num_steps=60)
    private = orca.orca_episode(params, seed=1, num_steps=60, perception=INERT)
    np.testing.assert_allclose(private.positions, shared.positions, atol=1e-4)
    assert np.abs(shared.controls).max() > 0.1  # the agents moved


def test_sensed_orca_is_reproducible_and_sees_the_noise():
    pytest.importorskip("pyrvo")
    params = env.make_env_params(SWAP)
    a = orca.orca_episode(params, seed=2, num_steps=80, perception=NOISY)
    b = orca.orca_episode(params, seed=2, num_steps=80, perception=NOISY)
    np.testing.assert_array_equal(a.positions, b.positions)
    exact = orca.orca_episode(params, seed=2, num_steps=80)
    assert np.abs(a.positions - exact.positions).max() > 1e-3
    np.testing.assert_array_equal(a.positions[0], exact.positions[0])  # same layout


def _two_agents_sensed(level):
    """A private view: agent 0 at rest at the origin bound for +x, agent 1 coming
    head-on at u_max from 1 m ahead."""
    pyrvo = pytest.importorskip("pyrvo")
    sensed = orca._SensedORCA(pyrvo, orca.ORCAConfig(noise=0.0), level, seed=0,
                              real=np.array([0, 1]), radii=np.array([0.15, 0.15]),
                              obstacles=np.zeros((0, 2)), obstacle_radii=np.zeros(0),
                              u_max=0.5, dt=0.05)
    pos = np.array([[0.0, 0.0], [1.0, 0.0]])
    vel = np.array([[0.0, 0.0], [-0.5, 0.0]])
    return sensed, pos, vel


def test_a_dropped_message_is_a_neighbour_at_rest():
    sensed, pos, vel = _two_agents_sensed(PerceptionConfig(drop=1.0))
    dropped = sensed.velocity(0, pos, vel, pos, vel, np.array([0.5, 0.0]))
    exact, _, _ = _two_agents_sensed(INERT)
    at_rest = vel.copy()
    at_rest[1] = 0.0
    np.testing.assert_allclose(dropped, exact.velocity(0, pos, vel, pos, at_rest,
                                                       np.array([0.5, 0.0])), atol=1e-6)
    # And a head-on neighbour seen moving is avoided harder than one seen at rest.
    moving = exact.velocity(0, pos, vel, pos, vel, np.array([0.5, 0.0]))
    assert moving[0] < dropped[0] - 1e-3


def test_a_margin_grows_only_the_observers_own_radius():
    sensed, pos, vel = _two_agents_sensed(PerceptionConfig(margin=0.2))
    # Agent 1 at rest 0.7 m ahead: with radii 0.15 + 0.15 + 0.2 the time-horizon cone
    # is wider, so going straight at it is slowed more than without the margin.
    pos[1] = [0.7, 0.0]
    vel[1] = 0.0
    wide = sensed.velocity(0, pos, vel, pos, vel, np.array([0.5, 0.0]))
    exact, _, _ = _two_agents_sensed(INERT)
    narrow = exact.velocity(0, pos, vel, pos, vel, np.array([0.5, 0.0]))
    assert wide[0] < narrow[0] - 1e-3
