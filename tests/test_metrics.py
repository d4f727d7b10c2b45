"""Tests of jcbf.rollout.metrics against trajectories whose metrics are worked out by hand."""

from __future__ import annotations

import json
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from jcbf.rollout.metrics import (
    METRIC_KEYS,
    NO_PAIR_CLEARANCE,
    batch_metrics,
    episode_metrics,
    metrics_from_record,
    summarize,
)
from jcbf.rollout.records import validate_record

DT = 0.05
U_MAX = 0.5
R_AGENT = 0.15
R_OBSTACLE = 0.5
TRAJ_KEYS = ("positions", "controls", "feasible", "reached")
_jit_metrics = jax.jit(episode_metrics)


def metrics(ep: dict, **kw) -> dict[str, float]:
    """episode_metrics (jitted: compiling beats running eagerly) on an episode dict."""
    out = _jit_metrics(
        ep["positions"],
        ep["controls"],
        ep["feasible"],
        ep["reached"],
        ep["goals"],
        ep["obstacles"],
        ep["agent_radii"],
        ep["obstacle_radii"],
        ep.get("u_max", U_MAX),
        **kw,
    )
    assert set(out) == set(METRIC_KEYS)
    return {k: float(v) for k, v in out.items()}


def episode(
    positions,
    goals,
    reached=None,
    controls=None,
    feasible=None,
    obstacles=None,
    obstacle_radii=None,
    agent_radii=None,
) -> dict:
    """An episode dict from positions [T+1, N, 2]; unspecified parts get neutral values."""
    positions = np.asarray(positions, dtype=np.float32)
    t1, n, _ = positions.shape
    obstacles = np.zeros((0, 2), np.float32) if obstacles is None else np.asarray(obstacles)
    m = obstacles.shape[0]
    return {
        "positions": positions,
        "controls": (
            np.diff(positions, axis=0) / DT if controls is None else np.asarray(controls)
        ).astype(np.float32),
        "feasible": np.ones((t1 - 1, n), bool) if feasible is None else np.asarray(feasible),
        "reached": np.zeros((t1, n), bool) if reached is None else np.asarray(reached),
        "goals": np.asarray(goals, np.float32).reshape(n, 2),
        "obstacles": obstacles.astype(np.float32).reshape(m, 2),
        "agent_radii": np.full(n, R_AGENT, np.float32)
        if agent_radii is None
        else np.asarray(agent_radii, np.float32),
        "obstacle_radii": np.full(m, R_OBSTACLE, np.float32)
        if obstacle_radii is None
        else np.asarray(obstacle_radii, np.float32),
    }


def straight_episode(frozen_steps: int = 5) -> dict:
    """One agent at full speed along +x: 10 steps of 0.025 m to its goal (0.25, 0)."""
    x = np.concatenate([np.arange(11) * U_MAX * DT, np.full(frozen_steps, 10 * U_MAX * DT)])
    positions = np.stack([x, np.zeros_like(x)], axis=-1)[:, None, :]
    t = len(x) - 1
    controls = np.zeros((t, 1, 2))
    controls[:10, 0, 0] = U_MAX
    reached = (np.arange(t + 1) >= 10)[:, None]
    return episode(positions, [[0.25, 0.0]], reached=reached, controls=controls)


def random_episode(rng, n=3, m=2, t=30, goal_tol=0.1) -> dict:
    """A plausible untrimmed episode: noisy goal-seeking, frozen after reaching (sticky)."""
    starts = rng.uniform(-1.0, 1.0, (n, 2))
    goals = starts + rng.uniform(-0.6, 0.6, (n, 2))
    positions = np.zeros((t + 1, n, 2))
    positions[0] = starts
    controls = np.zeros((t, n, 2))
    feasible = rng.random((t, n)) > 0.15
    reached = np.zeros((t + 1, n), bool)
    reached[0] = np.linalg.norm(goals - starts, axis=-1) < goal_tol
    for k in range(t):
        u = np.clip(3.0 * (goals - positions[k]) + rng.normal(0, 0.3, (n, 2)), -U_MAX, U_MAX)
        u = np.where((feasible[k] & ~reached[k])[:, None], u, 0.0)
        controls[k] = u
        positions[k + 1] = positions[k] + DT * u
        reached[k + 1] = reached[k] | (np.linalg.norm(goals - positions[k + 1], axis=-1) < goal_tol)
    return episode(
        positions,
        goals,
        reached=reached,
        controls=controls,
        feasible=feasible,
        obstacles=rng.uniform(-1.5, 1.5, (m, 2)),
        obstacle_radii=rng.uniform(0.2, 0.6, m),
        agent_radii=rng.uniform(0.1, 0.2, n),
    )


def assert_metrics_close(a: dict, b: dict, atol=1e-5):
    for key in METRIC_KEYS:
        assert a[key] == pytest.approx(b[key], abs=atol), key


# --- hand-made trajectories -------------------------------------------------------------


def test_straight_full_speed_episode():
    got = metrics(straight_episode())
    assert got["success"] == 1.0
    assert got["episode_success"] == 1.0
    assert got["spl"] == pytest.approx(1.0, abs=1e-6)
    # |u| = 0.5 at each of the 10 steps before reaching; the frozen steps do not count.
    assert got["pct_speed"] == pytest.approx(0.5 / (math.sqrt(2) * 0.5), abs=1e-6)
    assert got["path_length"] == pytest.approx(0.25, abs=1e-6)
    assert got["steps_to_goal"] == 10.0
    assert got["collisions"] == 0.0
    assert got["infeasible_rate"] == 0.0
    # One agent, no obstacles: no pair to measure.
    assert got["min_clearance"] == NO_PAIR_CLEARANCE


def test_detour_twice_the_straight_distance_halves_spl():
    # Goal 1 m along x; the agent goes 0.5 up, 1 across, 0.5 down: path 2 m.
    steps = [(0.0, 0.1)] * 5 + [(0.1, 0.0)] * 10 + [(0.0, -0.1)] * 5
    positions = np.concatenate([np.zeros((1, 2)), np.cumsum(steps, axis=0)])[:, None, :]
    reached = (np.arange(21) >= 20)[:, None]
    got = metrics(episode(positions, [[1.0, 0.0]], reached=reached))
    assert got["path_length"] == pytest.approx(2.0, abs=1e-5)
    assert got["spl"] == pytest.approx(0.5, abs=1e-6)
    assert got["steps_to_goal"] == 20.0


def test_agent_that_never_reaches():
    positions = np.zeros((6, 1, 2))
    positions[:, 0, 0] = np.arange(6) * U_MAX * DT
    controls = np.tile([[[U_MAX, 0.0]]], (5, 1, 1))
    ep = episode(positions, [[1.0, 0.0]], controls=controls)
    got = metrics(ep)
    assert got["spl"] == 0.0
    assert got["success"] == 0.0
    assert got["episode_success"] == 0.0
    assert got["steps_to_goal"] == 5.0  # default max_steps = T
    assert metrics(ep, max_steps=500)["steps_to_goal"] == 500.0
    assert got["pct_speed"] == pytest.approx(1 / math.sqrt(2), abs=1e-6)


def test_one_of_two_agents_reaches():
    positions = np.zeros((11, 2, 2))
    positions[:, 0, 0] = np.arange(11) * 0.025  # reaches (0.25, 0) at t = 10
    positions[:, 1, 1] = 3.0  # parked far away, never reaches
    reached = np.zeros((11, 2), bool)
    reached[10, 0] = True
    got = metrics(episode(positions, [[0.25, 0.0], [1.0, 3.0]], reached=reached))
    assert got["success"] == 0.5
    assert got["episode_success"] == 0.0
    assert got["spl"] == pytest.approx(0.5, abs=1e-6)
    assert got["path_length"] == pytest.approx(0.125, abs=1e-6)
    # Agent 1 has zero speed on all its 10 steps, agent 0 full x-speed 0.5 m/s on 10.
    assert got["pct_speed"] == pytest.approx(0.5 * (1 / math.sqrt(2)), abs=1e-6)


def pass_by_episode(obstacle_y=None) -> dict:
    """Agent 0 parked at the origin; agent 1 passes along the x axis (radii 0.15 each)."""
    x1 = np.array([1.0, 0.5, 0.25, 0.2, 0.25, 0.5])
    positions = np.zeros((6, 2, 2))
    positions[:, 1, 0] = x1
    obstacles = None if obstacle_y is None else [[0.0, obstacle_y]]
    return episode(positions, [[0.0, 0.0], [1.0, 0.0]], obstacles=obstacles)


def test_agent_agent_collisions_at_known_steps():
    got = metrics(pass_by_episode())
    # Distances 0.25, 0.2, 0.25 < 0.3 at t = 2, 3, 4.
    assert got["collisions"] == 3.0
    assert got["min_clearance"] == pytest.approx(0.2 - 0.3, abs=1e-6)


def test_deep_collisions_count_only_overlaps_beyond_a_millimetre():
    # Radii 0.15 + 0.15: distances 0.2995 (0.5 mm deep), 0.2985 (1.5 mm), 0.25 (50 mm),
    # 0.3 (touching) and 0.31 (clear) at t = 0..4.
    x1 = np.array([0.2995, 0.2985, 0.25, 0.3, 0.31])
    positions = np.zeros((5, 2, 2))
    positions[:, 1, 0] = x1
    got = metrics(episode(positions, [[0.0, 0.0], [1.0, 0.0]]))
    assert got["collisions"] == 3.0
    assert got["deep_collisions"] == 2.0


def test_agent_obstacle_collisions_at_known_steps():
    # Obstacle (r = 0.5) at (0, -0.61): agent 0 is 0.61 < 0.65 away at all 6 times; agent 1
    # collides only at x = 0.2 (distance sqrt(0.04 + 0.3721) = 0.642); at x = 0.25 it is
    # 0.659 away.
    got = metrics(pass_by_episode(obstacle_y=-0.61))
    assert got["collisions"] == 3.0 + 6.0 + 1.0
    assert got["min_clearance"] == pytest.approx(-0.1, abs=1e-6)
    # Far obstacle: agent 0 is 1 m from it, clearance 0.35, no extra collision.
    far = metrics(pass_by_episode(obstacle_y=-1.0))
    assert far["collisions"] == 3.0
    assert far["min_clearance"] == pytest.approx(-0.1, abs=1e-6)


def test_each_pair_counted_once_per_time():
    positions = np.zeros((2, 3, 2))  # three agents on one point at t = 0, 1
    got = metrics(episode(positions, np.ones((3, 2))))
    assert got["collisions"] == 3.0 * 2.0
    assert got["min_clearance"] == pytest.approx(-0.3, abs=1e-6)


def test_infeasible_steps_counted_only_before_reaching():
    positions = np.zeros((11, 2, 2))
    positions[:, 1, 0] = 5.0
    reached = np.zeros((11, 2), bool)
    reached[4:, 0] = True  # agent 0 is in from t = 4
    feasible = np.ones((10, 2), bool)
    feasible[[1, 2, 6, 7], 0] = False  # steps 6, 7 come after reaching: not counted
    feasible[[0, 9], 1] = False
    ep = episode(positions, [[0.0, 0.0], [9.0, 9.0]], reached=reached, feasible=feasible)
    # Agent-steps before reaching: 4 (agent 0) + 10 (agent 1); infeasible: 2 + 2.
    assert metrics(ep)["infeasible_rate"] == pytest.approx(4 / 14, abs=1e-6)
    # Up to T_real = 5: 4 + 5 agent-steps, infeasible 2 + 1.
    assert metrics(ep, num_steps=5)["infeasible_rate"] == pytest.approx(3 / 9, abs=1e-6)


def test_agent_starting_at_its_goal_and_no_obstacles_has_no_nan():
    positions = np.full((8, 1, 2), 0.3)
    ep = episode(positions, [[0.3, 0.3]], reached=np.ones((8, 1), bool))
    got = metrics(ep)
    assert all(math.isfinite(v) for v in got.values())
    assert got["spl"] == 1.0  # l = 0: SPL is S
    assert got["pct_speed"] == 0.0  # no step before reaching
    assert got["steps_to_goal"] == 0.0
    assert got["path_length"] == 0.0
    assert got["infeasible_rate"] == 0.0


def test_gradients_are_finite_for_stationary_agents():
    ep = pass_by_episode(obstacle_y=-1.0)
    ep["goals"] = ep["positions"][0].copy()  # l = 0 for both agents

    def total(positions, goals, controls):
        out = episode_metrics(
            positions,
            controls,
            ep["feasible"],
            ep["reached"],
            goals,
            ep["obstacles"],
            ep["agent_radii"],
            ep["obstacle_radii"],
            U_MAX,
        )
        return out["spl"] + out["path_length"] + out["min_clearance"] + out["pct_speed"]

    grads = jax.jit(jax.grad(total, argnums=(0, 1, 2)))(
        jnp.asarray(ep["positions"]), jnp.asarray(ep["goals"]), jnp.zeros_like(ep["controls"])
    )
    for g in grads:
        assert np.all(np.isfinite(np.asarray(g)))


def test_zero_u_max_stays_finite():
    got = metrics({**straight_episode(), "u_max": 0.0})
    assert all(math.isfinite(v) for v in got.values())


# --- masks, truncation, batching ----------------------------------------------------


def test_padding_agents_and_obstacles_are_ignored():
    ep = random_episode(np.random.default_rng(0))
    plain = metrics(ep)
    n, m = ep["goals"].shape[0], ep["obstacles"].shape[0]
    t1 = ep["positions"].shape[0]
    # The padding agent sits on agent 0 and never reaches; the padding obstacle sits on
    # agent 1's start: either would change every metric if it counted.
    padded = {
        "positions": np.concatenate([ep["positions"], ep["positions"][:, :1]], axis=1),
        "controls": np.concatenate([ep["controls"], np.ones((t1 - 1, 1, 2))], axis=1),
        "feasible": np.concatenate([ep["feasible"], np.zeros((t1 - 1, 1), bool)], axis=1),
        "reached": np.concatenate([ep["reached"], np.zeros((t1, 1), bool)], axis=1),
        "goals": np.concatenate([ep["goals"], [[50.0, 50.0]]]),
        "obstacles": np.concatenate([ep["obstacles"], ep["positions"][0, 1:2]]),
        "agent_radii": np.concatenate([ep["agent_radii"], [1.0]]),
        "obstacle_radii": np.concatenate([ep["obstacle_radii"], [1.0]]),
    }
    agent_mask = np.arange(n + 1) < n
    obstacle_mask = np.arange(m + 1) < m
    got = metrics(padded, agent_mask=agent_mask, obstacle_mask=obstacle_mask)
    assert_metrics_close(got, plain)
    assert metrics(padded)["collisions"] > plain["collisions"]  # the padding does matter


def test_all_obstacles_masked_equals_no_obstacles():
    ep = random_episode(np.random.default_rng(1))
    none = metrics({**ep, "obstacles": np.zeros((0, 2)), "obstacle_radii": np.zeros(0)})
    masked = metrics(ep, obstacle_mask=np.zeros(ep["obstacles"].shape[0], bool))
    assert_metrics_close(masked, none)


@pytest.mark.parametrize("k", [0, 1, 17, 30])
def test_num_steps_equals_trimming(k):
    ep = random_episode(np.random.default_rng(2), t=30)
    trimmed = {
        **ep,
        "positions": ep["positions"][: k + 1],
        "controls": ep["controls"][:k],
        "feasible": ep["feasible"][:k],
        "reached": ep["reached"][: k + 1],
    }
    expected = metrics(trimmed)  # max_steps defaults to the trimmed T = k
    assert_metrics_close(metrics(ep, num_steps=k, max_steps=k), expected)

    # Same under jit, with the length traced.
    jitted = jax.jit(
        lambda pos, ctl, fea, rea, k: episode_metrics(
            pos,
            ctl,
            fea,
            rea,
            ep["goals"],
            ep["obstacles"],
            ep["agent_radii"],
            ep["obstacle_radii"],
            U_MAX,
            num_steps=k,
            max_steps=k,
        )
    )
    got = jitted(ep["positions"], ep["controls"], ep["feasible"], ep["reached"], k)
    assert_metrics_close({kk: float(v) for kk, v in got.items()}, expected)


def test_batch_metrics_equals_per_episode_calls():
    rng = np.random.default_rng(3)
    eps = [random_episode(rng) for _ in range(4)]
    num_steps = np.array([30, 12, 25, 1])
    stacked = {key: np.stack([e[key] for e in eps]) for key in eps[0]}
    batch = jax.jit(
        lambda s, k: batch_metrics(
            s["positions"],
            s["controls"],
            s["feasible"],
            s["reached"],
            s["goals"],
            s["obstacles"],
            s["agent_radii"],
            s["obstacle_radii"],
            U_MAX,
            num_steps=k,
            max_steps=500,
        )
    )(stacked, num_steps)
    for key in METRIC_KEYS:
        assert batch[key].shape == (4,)
    for b, ep in enumerate(eps):
        single = metrics(ep, num_steps=int(num_steps[b]), max_steps=500)
        assert_metrics_close({k: float(v[b]) for k, v in batch.items()}, single)


def test_batch_metrics_shared_radii_and_masks():
    rng = np.random.default_rng(4)
    eps = [random_episode(rng) for _ in range(3)]
    for e in eps:
        e["agent_radii"] = eps[0]["agent_radii"]
        e["obstacle_radii"] = eps[0]["obstacle_radii"]
    stacked = {key: np.stack([e[key] for e in eps]) for key in TRAJ_KEYS + ("goals", "obstacles")}
    mask = np.array([True, False, True])
    batch = jax.jit(batch_metrics)
    shared = batch(
        *(stacked[k] for k in TRAJ_KEYS),
        stacked["goals"],
        stacked["obstacles"],
        eps[0]["agent_radii"],
        eps[0]["obstacle_radii"],
        U_MAX,
        agent_mask=mask,
    )
    per = batch(
        *(stacked[k] for k in TRAJ_KEYS),
        stacked["goals"],
        stacked["obstacles"],
        np.stack([e["agent_radii"] for e in eps]),
        np.stack([e["obstacle_radii"] for e in eps]),
        np.full(3, U_MAX),
        agent_mask=np.tile(mask, (3, 1)),
    )
    for key in METRIC_KEYS:
        np.testing.assert_allclose(shared[key], per[key], atol=1e-6)


# --- geometric properties ---------------------------------------------------------------

N_H, M_H, T_H = 3, 2, 25
coords = hnp.arrays(np.float64, (N_H, 2), elements=st.floats(-2.0, 2.0))


def geometric_episode(starts, goal_offsets, obstacles, seed) -> dict:
    rng = np.random.default_rng(seed)
    ep = random_episode(rng, n=N_H, m=M_H, t=T_H)
    # Rebuild the motion from the drawn geometry, reusing the random controls' pattern.
    goals = starts + goal_offsets
    positions = np.zeros((T_H + 1, N_H, 2))
    positions[0] = starts
    reached = np.zeros((T_H + 1, N_H), bool)
    reached[0] = np.linalg.norm(goal_offsets, axis=-1) < 0.1
    controls = np.zeros((T_H, N_H, 2))
    for k in range(T_H):
        u = np.clip(3.0 * (goals - positions[k]) + rng.normal(0, 0.3, (N_H, 2)), -U_MAX, U_MAX)
        u = np.where((ep["feasible"][k] & ~reached[k])[:, None], u, 0.0)
        controls[k] = u
        positions[k + 1] = positions[k] + DT * u
        reached[k + 1] = reached[k] | (np.linalg.norm(goals - positions[k + 1], axis=-1) < 0.1)
    return {
        **ep,
        "positions": positions,
        "controls": controls,
        "reached": reached,
        "goals": goals,
        "obstacles": obstacles,
    }


def jit_metrics(ep) -> dict[str, float]:
    out = _jit_metrics(
        *(ep[k] for k in TRAJ_KEYS),
        ep["goals"],
        ep["obstacles"],
        ep["agent_radii"],
        ep["obstacle_radii"],
        U_MAX,
    )
    return {k: float(v) for k, v in out.items()}


@settings(max_examples=40, deadline=None)
@given(
    starts=coords,
    goal_offsets=hnp.arrays(np.float64, (N_H, 2), elements=st.floats(-0.8, 0.8)),
    obstacles=hnp.arrays(np.float64, (M_H, 2), elements=st.floats(-3.0, 3.0)),
    seed=st.integers(0, 2**16),
    angle=st.floats(-math.pi, math.pi),
    shift=hnp.arrays(np.float64, (2,), elements=st.floats(-10.0, 10.0)),
)
def test_spl_bounded_and_rigid_motion_invariant(
    starts, goal_offsets, obstacles, seed, angle, shift
):
    ep = geometric_episode(starts, goal_offsets, obstacles, seed)
    base = jit_metrics(ep)
    assert all(math.isfinite(v) for v in base.values())
    assert 0.0 <= base["spl"] <= 1.0 + 1e-6
    assert 0.0 <= base["success"] <= 1.0

    rot = np.array([[math.cos(angle), -math.sin(angle)], [math.sin(angle), math.cos(angle)]])
    moved = {
        **ep,
        "positions": ep["positions"] @ rot.T + shift,
        "controls": ep["controls"] @ rot.T,  # velocities rotate, do not translate
        "goals": ep["goals"] @ rot.T + shift,
        "obstacles": ep["obstacles"] @ rot.T + shift,
    }
    got = jit_metrics(moved)
    # Collision counts are thresholds of distances and may flip on rounding at a boundary;
    # the continuous metrics must agree to float32 precision at these coordinates.
    for key in (
        "spl",
        "path_length",
        "pct_speed",
        "min_clearance",
        "success",
        "episode_success",
        "infeasible_rate",
        "steps_to_goal",
    ):
        assert got[key] == pytest.approx(base[key], abs=2e-4), key


# --- records and summaries ----------------------------------------------------------


def test_metrics_from_record_by_hand():
    # Agent 0: straight to (0.25, 0) in 10 steps; agent 1: stuck behind an infeasible QP at
    # (0, 1) for all 10 steps, 0.25 m from its goal. Obstacle (r = 0.5) at (1, 1).
    t = 10
    positions = np.zeros((t + 1, 2, 2))
    positions[:, 0, 0] = np.arange(t + 1) * 0.025
    positions[:, 1, 1] = 1.0
    controls = np.zeros((t, 2, 2))
    controls[:, 0, 0] = U_MAX
    feasible = np.ones((t, 2), bool)
    feasible[:, 1] = False
    reached = np.zeros((t + 1, 2), bool)
    reached[t, 0] = True
    record = {
        "positions": positions,
        "controls": controls,
        "cbf_params": np.tile([1.0, 1.0, 1.0, 1.0], (t, 2, 1)),
        "feasible": feasible,
        "reached": reached,
        "goals": np.array([[0.25, 0.0], [0.25, 1.0]]),
        "obstacles": np.array([[1.0, 1.0]]),
        "agent_radii": np.array([0.15, 0.15]),
        "obstacle_radii": np.array([0.5]),
        "dt": np.float64(DT),
        "u_max": np.float64(U_MAX),
        "sigma": np.float64(2.0),
        "xi": np.float64(10.0),
        "eps": np.float64(1.0),
        "goal_tol": np.float64(0.1),
    }
    validate_record(record)
    got = metrics_from_record(record)
    assert all(isinstance(v, float) for v in got.values())
    assert got["success"] == 0.5
    assert got["episode_success"] == 0.0
    assert got["spl"] == pytest.approx(0.5, abs=1e-6)
    assert got["path_length"] == pytest.approx(0.125, abs=1e-6)
    assert got["pct_speed"] == pytest.approx(0.5 / math.sqrt(2), abs=1e-6)
    assert got["infeasible_rate"] == pytest.approx(10 / 20, abs=1e-6)
    assert got["steps_to_goal"] == 10.0
    assert got["collisions"] == 0.0
    # Closest pair: agent 1 (0, 1) and the obstacle (1, 1): 1 - 0.65. Agents: agent 0 at
    # (0.25, 0) vs (0, 1): sqrt(1.0625) - 0.3 = 0.7308 > 0.35.
    assert got["min_clearance"] == pytest.approx(0.35, abs=1e-6)


def test_summarize_is_json_ready():
    batch = {"spl": jnp.array([0.5, 1.0, 0.0]), "collisions": np.array([0.0, 2.0, 4.0])}
    out = summarize(batch)
    assert out["spl"]["mean"] == pytest.approx(0.5)
    assert out["spl"]["std"] == pytest.approx(np.std([0.5, 1.0, 0.0]))
    assert out["collisions"] == {"mean": 2.0, "std": pytest.approx(np.sqrt(8 / 3))}
    assert json.loads(json.dumps(out)) == out
    assert all(type(v) is float for d in out.values() for v in d.values())


def test_summarize_of_batch_metrics():
    rng = np.random.default_rng(5)
    eps = [random_episode(rng) for _ in range(3)]
    stacked = {key: np.stack([e[key] for e in eps]) for key in eps[0]}
    out = summarize(
        jax.jit(batch_metrics)(
            *(
                stacked[k]
                for k in (*TRAJ_KEYS, "goals", "obstacles", "agent_radii", "obstacle_radii")
            ),
            U_MAX,
        )
    )
    assert set(out) == set(METRIC_KEYS)
    with pytest.raises(ValueError, match="spl"):
        summarize({"spl": np.zeros(0)})


def test_stepwise_and_vectorised_pair_gaps_agree(monkeypatch):
    """The per-step reduction (large episodes) and the all-at-once one (small) give the
    same collision counts and minimum clearance, on positions with overlaps."""
    from jcbf.rollout import metrics as m
    rng = np.random.default_rng(0)
    t, n = 30, 6
    positions = rng.uniform(-1.0, 1.0, (t + 1, n, 2))
    args = (positions, np.zeros((t, n, 2)), np.ones((t, n), bool),
            np.zeros((t + 1, n), bool), positions[-1], np.array([[0.0, 0.0], [0.5, 0.5]]),
            np.full(n, 0.15), np.full(2, 0.3), 0.5)
    whole = m.episode_metrics(*args)
    monkeypatch.setattr(m, "VECTORISED_GAPS", 0)
    stepwise = m.episode_metrics(*args)
    assert float(whole["collisions"]) > 0
    for key in ("collisions", "deep_collisions", "min_clearance"):
        assert float(whole[key]) == float(stepwise[key]), key
