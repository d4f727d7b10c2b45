"""Tests of jcbf.rollout and jcbf.rollout.records: episodes, batched rollouts, files, CLI."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import make_params, make_scenario

from jcbf import policies, rollout
from jcbf.cli import rollout as rollout_cli
from jcbf.common.errors import InputError
from jcbf.model import env, qp
from jcbf.rollout import metrics, records
from jcbf.scenarios import NAMED_SCENARIOS

REPO = Path(__file__).resolve().parents[1]

# DESIGN 4, written out: the rollout file's keys.
DESIGN_KEYS = {
    "positions", "controls", "cbf_params", "feasible", "reached", "goals", "obstacles",
    "agent_radii", "obstacle_radii", "dt", "u_max", "sigma", "xi", "eps", "goal_tol",
}
# DESIGN 2, written out: the metrics every rollout reports.
DESIGN_METRICS = {
    "success", "episode_success", "spl", "pct_speed", "collisions", "min_clearance",
    "infeasible_rate", "steps_to_goal",
}

NUM_STEPS = 40
GOAL_TOL = 0.3
# 2 agents and 1 obstacle (padded to the canonical 3 / 2), goals 0.45 m away with a
# 0.3 m tolerance, so that the episode ends well before NUM_STEPS; starts jitter.
SMALL = make_scenario(starts=[[-0.3, 0.0], [0.3, 0.0]], goals=[[-0.3, 0.45], [0.3, -0.45]],
                      obstacles=[[1.2, 0.2]], perturb=0.05, max_steps=NUM_STEPS)
THETA = np.array([1.0, 2.0, 1.0, 1.5], np.float32)


@pytest.fixture(scope="module")
def params():
    return make_params(SMALL, goal_tol=GOAL_TOL)


@pytest.fixture(scope="module")
def trajectory(params):
    traj = rollout.compiled_rollout(jax.random.PRNGKey(0), params,
                                    policies.FixedCBF(jnp.asarray(THETA)), NUM_STEPS)
    return jax.block_until_ready(traj)


def hand_record(t=3, n=2, m=1, seed=0):
    rng = np.random.default_rng(seed)
    return {
        "positions": rng.normal(size=(t + 1, n, 2)),
        "controls": rng.normal(size=(t, n, 2)),
        "cbf_params": rng.uniform(0.1, 2, size=(t, n, 4)),
        "feasible": rng.random((t, n)) > 0.3,
        "reached": rng.random((t + 1, n)) > 0.5,
        "goals": rng.normal(size=(n, 2)),
        "obstacles": rng.normal(size=(m, 2)),
        "agent_radii": np.full(n, 0.15),
        "obstacle_radii": np.full(m, 0.5),
        "dt": np.float64(0.05), "u_max": np.float64(0.5), "sigma": np.float64(2.0),
        "xi": np.float64(10.0), "eps": np.float64(1.0), "goal_tol": np.float64(0.1),
    }


# ---------------------------------------------------------------------------------------
# Rollout files
# ---------------------------------------------------------------------------------------


def test_rollout_keys_are_the_design_keys():
    assert set(records.ROLLOUT_KEYS) == DESIGN_KEYS
    assert len(records.ROLLOUT_KEYS) == len(DESIGN_KEYS)


def test_hand_record_round_trip(tmp_path):
    rec = hand_record()
    path = records.save_rollout(tmp_path / "r.npz", rec)
    with np.load(path) as raw:
        assert set(raw.files) == DESIGN_KEYS
    back = records.load_rollout(path)
    assert set(back) == DESIGN_KEYS
    for key, value in rec.items():
        np.testing.assert_array_equal(back[key], value, err_msg=key)
        assert back[key].dtype == np.asarray(value).dtype, key
    assert not any(p.name.endswith(".tmp") for p in tmp_path.iterdir())


@pytest.mark.parametrize("change", ["extra", "missing", "shape", "dtype"])
def test_bad_records_refused(tmp_path, change):
    rec = hand_record()
    if change == "extra":
        rec["rewards"] = np.zeros((3, 2))
    elif change == "missing":
        del rec["goal_tol"]
    elif change == "shape":
        rec["controls"] = rec["controls"][:-1]
    else:
        rec["feasible"] = rec["feasible"].astype(np.float64)
    with pytest.raises(InputError):
        records.save_rollout(tmp_path / "r.npz", rec)
    assert not list(tmp_path.iterdir())


def test_load_refuses_missing_and_foreign_files(tmp_path):
    with pytest.raises(InputError):
        records.load_rollout(tmp_path / "nope.npz")
    (tmp_path / "junk.npz").write_text("not a zip")
    with pytest.raises(InputError):
        records.load_rollout(tmp_path / "junk.npz")
    np.savez(tmp_path / "other.npz", positions=np.zeros((2, 1, 2)))
    with pytest.raises(InputError):
        records.load_rollout(tmp_path / "other.npz")


def test_real_record_validates_and_round_trips(tmp_path, trajectory, params):
    rec = rollout.to_record(trajectory, params)
    records.validate_record(rec)
    assert set(rec) == DESIGN_KEYS
    back = records.load_rollout(records.save_rollout(tmp_path / "real.npz", rec))
    for key in DESIGN_KEYS:
        np.testing.assert_array_equal(back[key], rec[key], err_msg=key)


def test_real_record_content(trajectory, params):
    rec = rollout.to_record(trajectory, params)
    t = int(trajectory.length)
    n, m = SMALL.num_agents, SMALL.num_obstacles
    assert 0 < t < NUM_STEPS, "the episode should end early (all reached)"
    # Trimmed to the real length and to the real agents / obstacles.
    assert rec["positions"].shape == (t + 1, n, 2)
    assert rec["controls"].shape == (t, n, 2) and rec["cbf_params"].shape == (t, n, 4)
    assert rec["feasible"].shape == (t, n) and rec["reached"].shape == (t + 1, n)
    assert rec["obstacles"].shape == (m, 2) and rec["obstacle_radii"].shape == (m,)
    # The applied controls are the single-integrator steps.
    dt = float(rec["dt"])
    np.testing.assert_allclose(rec["controls"], np.diff(rec["positions"], axis=0) / dt,
                               atol=1e-4)
    assert np.all(np.abs(rec["controls"]) <= float(rec["u_max"]) + 1e-6)
    # Zero where infeasible or reached; parameters are the constant ones.
    idle = ~rec["feasible"] | rec["reached"][:-1]
    np.testing.assert_array_equal(rec["controls"][idle], 0.0)
    np.testing.assert_array_equal(rec["cbf_params"], np.broadcast_to(THETA, (t, n, 4)))
    # reached[t] is "within goal_tol at some time <= t" (sticky), recomputed here.
    dist = np.linalg.norm(rec["positions"] - rec["goals"], axis=-1)
    np.testing.assert_array_equal(rec["reached"],
                                  np.logical_or.accumulate(dist <= GOAL_TOL + 1e-7, axis=0))
    # The episode ends exactly when the last agent reaches.
    assert rec["reached"][t].all() and not rec["reached"][t - 1].all()
    # The constants used, and the layout of this seed (perturbed within 0.05 m per axis).
    assert {k: float(rec[k]) for k in ("dt", "u_max", "sigma", "xi", "eps", "goal_tol")} == \
        pytest.approx(dict(dt=0.05, u_max=0.5, sigma=2.0, xi=10.0, eps=1.0, goal_tol=GOAL_TOL))
    assert np.all(np.abs(rec["positions"][0] - SMALL.starts) <= SMALL.perturb + 1e-6)
    np.testing.assert_allclose(rec["obstacles"], SMALL.obstacles, atol=1e-6)
    np.testing.assert_allclose(rec["agent_radii"], 0.15, atol=1e-7)


def test_trajectory_frozen_after_done(trajectory):
    t = int(trajectory.length)
    pos = np.asarray(trajectory.positions)
    np.testing.assert_array_equal(pos[t:], np.broadcast_to(pos[t], pos[t:].shape))
    np.testing.assert_array_equal(np.asarray(trajectory.controls)[t:], 0.0)
    np.testing.assert_array_equal(np.asarray(trajectory.rewards)[t:], 0.0)
    np.testing.assert_array_equal(np.asarray(trajectory.status)[t:], qp.SOLVED)
    assert np.asarray(trajectory.reached)[t:].all()


def test_fixed_cbf_rollouts_match_single_rollouts(params):
    keys = jax.random.split(jax.random.PRNGKey(7), 2)
    thetas = jnp.array([[1.0, 1.0, 1.0, 1.0], [5.0, 0.5, 2.0, 1.0]])
    batch, batch_metrics = rollout.compiled_fixed_cbf_rollouts(keys, params, thetas,
                                                               num_steps=NUM_STEPS)
    assert batch.positions.shape[:2] == (2, 2)
    assert not np.allclose(batch.positions[0, 0, 0], batch.positions[0, 1, 0])  # seeds differ
    for p in range(2):
        for s in range(2):
            single = rollout.compiled_rollout(keys[s], params, policies.FixedCBF(thetas[p]),
                                              NUM_STEPS)
            single_metrics = rollout.trajectory_metrics(single, params)
            assert int(batch.length[p, s]) == int(single.length)
            np.testing.assert_allclose(batch.positions[p, s], single.positions, atol=1e-6)
            np.testing.assert_array_equal(batch.status[p, s], single.status)
            np.testing.assert_array_equal(batch.cbf_params[p, s],
                                          np.broadcast_to(thetas[p], single.cbf_params.shape))
            for key, value in single_metrics.items():
                np.testing.assert_allclose(batch_metrics[key][p, s], value, atol=1e-6,
                                           err_msg=key)


def test_trajectory_metrics_match_record_metrics(trajectory, params):
    # Scoring the untrimmed, padded trajectory = scoring the trimmed record.
    from_traj = rollout.trajectory_metrics(trajectory, params)
    from_record = metrics.metrics_from_record(rollout.to_record(trajectory, params))
    assert DESIGN_METRICS <= set(from_record)
    for key in DESIGN_METRICS:
        assert float(from_traj[key]) == pytest.approx(from_record[key], abs=1e-5), key


# ---------------------------------------------------------------------------------------
# CLI
# ---------------------------------------------------------------------------------------

TINY = {"name": "tiny", "agent_radius": 0.15, "obstacle_radius": 0.5,
        "starts": [[-1.0, 0.0], [1.0, 0.05]], "goals": [[1.0, 0.0], [-1.0, 0.0]],
        "obstacles": [[0.0, 1.0]], "max_steps": 500, "perturb": 0.0}


def cli(*args, timeout=180):
    return subprocess.run([sys.executable, "-m", "jcbf.rollout", *map(str, args)],
                          capture_output=True, text=True, cwd=REPO, timeout=timeout)


@pytest.fixture
def tiny_file(tmp_path):
    path = tmp_path / "tiny.json"
    path.write_text(json.dumps(TINY))
    return path


@pytest.fixture(scope="module")
def cli_run(tmp_path_factory):
    """One CLI episode of the tiny head-on swap (30 steps): (result, record path)."""
    tmp = tmp_path_factory.mktemp("cli")
    scenario_file = tmp / "tiny.json"
    scenario_file.write_text(json.dumps(TINY))
    out = tmp / "r.npz"
    res = cli("--scenario-file", scenario_file, "--zeta", 1, "--eta", 1, "--out", out,
              "--max-steps", 30)
    return res, out


def test_cli_writes_record_and_prints_metrics(cli_run):
    res, out = cli_run
    assert res.returncode == 0, res.stderr
    assert out.is_file()
    printed = json.loads(res.stdout.strip().splitlines()[-1])
    assert DESIGN_METRICS <= set(printed)
    rec = records.load_rollout(out)
    assert set(rec) == DESIGN_KEYS
    t = rec["controls"].shape[0]
    assert t == printed["steps"] and t <= 30
    assert rec["positions"].shape[1] == 2 and rec["obstacles"].shape == (1, 2)
    np.testing.assert_array_equal(rec["cbf_params"], 1.0)
    recomputed = metrics.metrics_from_record(rec)
    for key in DESIGN_METRICS:
        assert math.isfinite(printed[key])
        assert printed[key] == pytest.approx(recomputed[key], abs=1e-5), key


def resolve_from_record(rec, t, i):
    """Agent i's QP at step t rebuilt from the record alone (DESIGN 1 and 4, NumPy), and
    solved by the independent reference solver (Clarabel). Returns (x or None, feasible)."""
    from jcbf.bench.clarabel_qp import reference_solve

    p = rec["positions"][t]
    v = rec["controls"][t - 1] if t > 0 else np.zeros_like(p)  # v(t) = u(t - 1), v(0) = 0
    za, zo, ea, eo = rec["cbf_params"][t, i]
    r, ro = rec["agent_radii"], rec["obstacle_radii"]
    sigma, eps, u_max = float(rec["sigma"]), float(rec["eps"]), float(rec["u_max"])
    e = p[i] - rec["goals"][i]
    rows, rhs = [[*(2 * e), -1.0]], [-eps * e @ e]
    for j in range(len(p)):
        off = p[i] - p[j]
        if j != i and np.linalg.norm(off) <= sigma:
            h = off @ off - (r[i] + r[j]) ** 2
            rows.append([*(-2 * off), 0.0])
            rhs.append(-2 * off @ v[j] + za * max(h, 0.0) ** ea)
    for k, o in enumerate(rec["obstacles"]):
        off = p[i] - o
        if np.linalg.norm(off) - ro[k] <= sigma:
            h = off @ off - (r[i] + ro[k]) ** 2
            rows.append([*(-2 * off), 0.0])
            rhs.append(zo * max(h, 0.0) ** eo)
    rows += [[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0]]
    rhs += [u_max] * 4
    q = np.array([2.0, 2.0, 2.0 * float(rec["xi"])])
    return reference_solve(q, np.array(rows, float), np.array(rhs, float),
                           np.ones(len(rows), bool))


def test_cli_record_alone_reproduces_every_control(cli_run):
    # DESIGN 4: the file alone lets anyone re-solve every QP; an independent solver on
    # rows rebuilt here from the file gives the applied controls.
    _, out = cli_run
    rec = records.load_rollout(out)
    t_len, n = rec["feasible"].shape
    checked = 0
    for t in range(t_len):
        for i in range(n):
            if rec["reached"][t, i]:
                continue
            x, feasible = resolve_from_record(rec, t, i)
            if rec["feasible"][t, i]:
                assert feasible and x is not None, (t, i)
                np.testing.assert_allclose(rec["controls"][t, i], x[:2], atol=2e-3,
                                           err_msg=f"t={t} agent={i}")
                checked += 1
            else:
                np.testing.assert_array_equal(rec["controls"][t, i], 0.0)
    assert checked >= t_len  # nearly all agent-steps are feasible ones
    # The agents interact: some CBF row was active (u differs from the CLF-only optimum).
    assert rec["controls"][:, :, 1].std() > 1e-3


def _regular_file(tmp_path):
    blocker = tmp_path / "a_file"
    blocker.write_text("x")
    return blocker / "sub" / "r.npz"


BAD = {
    "zeta zero": lambda tmp, f: ["--zeta", "0"],
    "zeta negative": lambda tmp, f: ["--zeta", "-1"],
    "zeta nan": lambda tmp, f: ["--zeta", "nan"],
    "eta below one": lambda tmp, f: ["--eta", "0.5"],
    "negative seed": lambda tmp, f: ["--seed", "-1"],
    "max steps zero": lambda tmp, f: ["--max-steps", "0"],
    "unknown scenario": lambda tmp, f: ["--scenario", "no_such_scenario"],
    "out not npz": lambda tmp, f: ["--out", str(tmp / "r.txt")],
    "out unwritable": lambda tmp, f: ["--out", str(_regular_file(tmp))],
    "malformed file": lambda tmp, f: ["--scenario-file", str(_write(tmp / "bad.json",
                                                                    '{"name": "x", '))],
    "missing file": lambda tmp, f: ["--scenario-file", str(tmp / "missing.json")],
    "overlapping starts": lambda tmp, f: ["--scenario-file", str(_write(
        tmp / "ov.json", json.dumps({**TINY, "starts": [[0.0, 0.0], [0.1, 0.0]]})))],
}


def _write(path, text):
    path.write_text(text)
    return path


def _bad_input_argv(tmp_path, tiny_file, case):
    override = BAD[case](tmp_path, tiny_file)
    args = {"--scenario-file": str(tiny_file), "--zeta": "1", "--eta": "1",
            "--out": str(tmp_path / "r.npz"), "--max-steps": "5"}
    if "--scenario" in override:
        del args["--scenario-file"]
    args.update(dict(zip(override[::2], override[1::2], strict=True)))
    return [x for kv in args.items() for x in kv]


# In the test process (an escaping exception fails the test, as a traceback would): the
# CLI's own handling of each case. The real interpreter's exit status and stderr are
# checked once, below, for one case and for the seed that overflows PRNGKey.
@pytest.mark.parametrize("case", list(BAD))
def test_cli_bad_input_exits_2_with_one_line(tmp_path, tiny_file, case, capsys):
    code = rollout_cli.main(_bad_input_argv(tmp_path, tiny_file, case))
    out, err = capsys.readouterr()
    assert code == 2, (out, err)
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("error: ")
    assert out == ""
    assert not (tmp_path / "r.npz").exists()


def test_cli_bad_input_in_a_real_process(tmp_path, tiny_file):
    res = cli(*_bad_input_argv(tmp_path, tiny_file, "zeta zero"))
    assert res.returncode == 2, (res.stdout, res.stderr)
    assert res.stderr.strip().splitlines() == [res.stderr.strip()]
    assert res.stderr.startswith("error: --zeta") and "Traceback" not in res.stderr
    assert res.stdout == ""
    assert not (tmp_path / "r.npz").exists()


# PRNGKey(seed) aliases seeds >= 2**32 onto smaller ones (without x64) and overflows,
# with a traceback, from 2**63: the CLI must refuse them (2**64 in a real process).
@pytest.mark.parametrize("seed", [2**32, 2**64])
def test_cli_out_of_range_seed_exits_2(tmp_path, tiny_file, seed, capsys):
    argv = ["--scenario-file", str(tiny_file), "--zeta", "1", "--eta", "1", "--seed",
            str(seed), "--out", str(tmp_path / "r.npz"), "--max-steps", "1"]
    assert rollout_cli.main(argv) == 2
    assert len(capsys.readouterr().err.strip().splitlines()) == 1
    if seed == 2**64:
        res = cli(*argv)
        assert res.returncode == 2, res.stderr[-500:]
        assert len(res.stderr.strip().splitlines()) == 1
        assert "Traceback" not in res.stderr


@pytest.mark.slow
@pytest.mark.parametrize("name", list(NAMED_SCENARIOS))
def test_named_scenario_completes_with_fixed_cbf(tmp_path, name):
    out = tmp_path / f"{name}.npz"
    res = cli("--scenario", name, "--zeta", 1, "--eta", 1, "--out", out, timeout=1200)
    assert res.returncode == 0, res.stderr
    printed = json.loads(res.stdout.strip().splitlines()[-1])
    rec = records.load_rollout(out)
    scenario = NAMED_SCENARIOS[name]()
    t = rec["controls"].shape[0]
    assert t == printed["steps"]
    # Complete: either every agent reached its goal, or the episode ran to max_steps.
    assert rec["reached"][-1].all() or t == scenario.max_steps
    assert printed["episode_success"] == float(rec["reached"][-1].all())
    recomputed = metrics.metrics_from_record(rec)
    for key in DESIGN_METRICS:
        assert printed[key] == pytest.approx(recomputed[key], abs=1e-5), key


# ---------------------------------------------------------------------------------------
# RandomCBF (the random-CBF baseline)
# ---------------------------------------------------------------------------------------

ZETA_LO, ZETA_HI, ETA_LO, ETA_HI = 0.1, 10.0, 1.0, 2.0


@jax.jit
def _random_draws(key, state, ts):
    """RandomCBF parameters [len(ts), N, 4] at steps ts (period 10)."""
    policy = policies.RandomCBF(key)
    return jax.vmap(lambda t: policy(None, state.replace(t=t)))(ts)


@pytest.fixture(scope="module")
def policy_state(params):
    return env.reset(jax.random.PRNGKey(0), params)


def test_random_cbf_within_ranges_and_linear_uniform(policy_state):
    key = rollout.random_policy_keys([0])[0]
    draws = np.asarray(_random_draws(key, policy_state, jnp.arange(0, 2000, 10)))
    assert draws.shape == (200, 3, 4) and draws.dtype == np.float32
    zeta, eta = draws[..., :2], draws[..., 2:]
    assert zeta.min() >= ZETA_LO and zeta.max() <= ZETA_HI
    assert eta.min() >= ETA_LO and eta.max() <= ETA_HI
    # Uniform on the linear ranges (1200 draws each): mean ~5.05 (a log-uniform zeta would
    # average ~2.15) and ~1.5, both ends reached.
    assert zeta.mean() == pytest.approx((ZETA_LO + ZETA_HI) / 2, abs=0.35)
    assert eta.mean() == pytest.approx(1.5, abs=0.035)
    assert zeta.min() < 0.6 and zeta.max() > 9.5 and eta.min() < 1.05 and eta.max() > 1.95


def test_random_cbf_held_for_a_period_and_redrawn(policy_state):
    key = rollout.random_policy_keys([0])[0]
    draws = np.asarray(_random_draws(key, policy_state, jnp.arange(40)))
    blocks = draws.reshape(4, 10, 3, 4)
    # Constant within each period of 10 steps...
    np.testing.assert_array_equal(blocks, np.broadcast_to(blocks[:, :1], blocks.shape))
    # ... and every value changes from one period to the next.
    assert np.all(blocks[1:, 0] != blocks[:-1, 0])
    # Different across agents and across the four components.
    first = blocks[0, 0]
    assert np.all(first[0] != first[1]) and np.all(first[1] != first[2])
    assert first[0, 0] != first[0, 1] and first[0, 2] != first[0, 3]
    # Deterministic for a key, different for another key.
    np.testing.assert_array_equal(draws, _random_draws(key, policy_state, jnp.arange(40)))
    other = np.asarray(_random_draws(rollout.random_policy_keys([1])[0], policy_state,
                                     jnp.arange(40)))
    assert np.all(other != draws)
    # The per-step key is ignored.
    policy = policies.RandomCBF(key)
    np.testing.assert_array_equal(policy(jax.random.PRNGKey(5), policy_state),
                                  policy(jax.random.PRNGKey(6), policy_state))


def test_random_cbf_period_is_a_static_field(policy_state):
    key = rollout.random_policy_keys([0])[0]
    policy = policies.RandomCBF(key, period=3)
    assert jax.tree.leaves(policy) == [key]  # period is not a pytree leaf
    at = lambda t: np.asarray(policy(None, policy_state.replace(t=jnp.int32(t))))
    np.testing.assert_array_equal(at(0), at(2))
    assert np.all(at(2) != at(3))
    np.testing.assert_array_equal(at(3), at(5))
    # Period 10 at step 3 is period 3's step 0: the same fold_in(key, 0) draw.
    np.testing.assert_array_equal(at(0), policies.RandomCBF(key)(None, policy_state))


def test_random_policy_keys_differ_from_the_episode_keys():
    seeds = [0, 1, 7]
    keys = np.asarray(rollout.random_policy_keys(seeds))
    assert keys.shape == (3, 2)
    for seed, key in zip(seeds, keys, strict=True):
        episode_key = jax.random.PRNGKey(seed)
        np.testing.assert_array_equal(key, jax.random.fold_in(episode_key, 1))
        assert not np.array_equal(key, episode_key)
        reset_key = jax.random.split(episode_key)[0]  # what rollout resets the layout with
        assert not np.array_equal(key, reset_key)
    assert len({tuple(k) for k in keys}) == 3


def test_random_cbf_rollouts_match_single_rollouts(params):
    seeds = [0, 1]
    keys, policy_keys = rollout.episode_keys(seeds), rollout.random_policy_keys(seeds)
    batch, batch_metrics = rollout.compiled_random_cbf_rollouts(keys, policy_keys, params,
                                                                num_steps=NUM_STEPS)
    assert batch.positions.shape[:2] == (2, NUM_STEPS + 1)
    for s in range(2):
        policy = policies.RandomCBF(policy_keys[s])
        single = rollout.compiled_rollout(keys[s], params, policy, NUM_STEPS)
        t = int(single.length)
        assert int(batch.length[s]) == t
        np.testing.assert_allclose(batch.positions[s], single.positions, atol=1e-6)
        np.testing.assert_array_equal(batch.cbf_params[s], single.cbf_params)
        for key, value in rollout.trajectory_metrics(single, params).items():
            np.testing.assert_allclose(batch_metrics[key][s], value, atol=1e-6, err_msg=key)
        # The parameters applied at step t are the policy's draw for t.
        state0 = env.reset(jax.random.split(keys[s])[0], params)
        expected = _random_draws(policy_keys[s], state0, jnp.arange(NUM_STEPS))
        np.testing.assert_array_equal(np.asarray(single.cbf_params)[:t],
                                      np.asarray(expected)[:t])
    with pytest.raises(ValueError, match="period"):
        rollout.random_cbf_rollouts(keys, policy_keys, params, NUM_STEPS, period=0)


# The random policy through the CLI: `make test-slow`. test_cli_writes_record_and_prints_metrics
# stays the rollout CLI's fast smoke; RandomCBF rollouts are unit-tested above.
@pytest.mark.slow
def test_cli_random_policy(tmp_path, tiny_file, capsys):
    out = tmp_path / "r.npz"
    code = rollout_cli.main(["--scenario-file", str(tiny_file), "--policy", "random", "--seed",
                         "3", "--max-steps", "25", "--out", str(out)])
    captured = capsys.readouterr()
    assert code == 0, captured.err
    printed = json.loads(captured.out.strip().splitlines()[-1])
    assert printed["policy"] == "random" and printed["period"] == 10
    assert "cbf_params" not in printed
    rec = records.load_rollout(out)
    theta = rec["cbf_params"]
    t = theta.shape[0]
    assert t == printed["steps"] == 25  # the 2 m head-on swap does not finish in 25 steps
    assert theta[..., :2].min() >= ZETA_LO and theta[..., :2].max() <= ZETA_HI
    assert theta[..., 2:].min() >= ETA_LO and theta[..., 2:].max() <= ETA_HI
    np.testing.assert_array_equal(theta[:10], np.broadcast_to(theta[0], (10, *theta.shape[1:])))
    np.testing.assert_array_equal(theta[10:20], np.broadcast_to(theta[10], (10,
                                                                            *theta.shape[1:])))
    assert np.all(theta[10] != theta[0]) and np.all(theta[20] != theta[10])
    # The draws of the documented policy key of seed 3.
    policy = policies.RandomCBF(rollout.random_policy_keys([3])[0])
    state = env.EnvState(positions=jnp.zeros((2, 2)), velocities=jnp.zeros((2, 2)),
                         goals=jnp.zeros((2, 2)), starts=jnp.zeros((2, 2)),
                         obstacles=jnp.zeros((1, 2)), reached=jnp.zeros(2, bool),
                         t=jnp.int32(0), done=jnp.array(False))
    np.testing.assert_allclose(theta[0], policy(None, state), rtol=1e-7)
    assert metrics.metrics_from_record(rec)["steps_to_goal"] == 25


@pytest.mark.parametrize("argv, flag", [
    (["--policy", "random", "--zeta", "1"], "--zeta"),
    (["--policy", "random", "--eta-o", "1.5"], "--eta-o"),
    (["--policy", "fixed", "--eta", "1"], "--zeta"),
    (["--zeta", "1"], "--eta"),
])
def test_cli_policy_flags_refused(tmp_path, tiny_file, argv, flag, capsys):
    out = tmp_path / "r.npz"
    code = rollout_cli.main(["--scenario-file", str(tiny_file), "--max-steps", "2", "--out",
                         str(out), *argv])
    captured = capsys.readouterr()
    assert code == 2
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and flag in lines[0], lines
    assert captured.out == "" and not out.exists()
