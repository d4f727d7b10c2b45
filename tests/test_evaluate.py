"""jcbf.evaluate: the random-CBF policy path (--policy random) and its input checks.

The online path (--checkpoint RUN_DIR) is exercised end to end in tests/test_train.py.
"""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
from conftest import make_scenario

from jcbf import policies, runs, sweep
from jcbf.cli import evaluate
from jcbf.config import ControllerConfig, TrainConfig, dump_config
from jcbf.rollout.records import load_rollout, validate_record
from jcbf.scenarios import write_scenario_file

MAX_STEPS = 10
SCENARIO = make_scenario([[-0.7, 0.5], [0.7, -0.5]], [[0.7, 0.5], [-0.7, -0.5]],
                         [[0.0, 0.0]], max_steps=MAX_STEPS, perturb=0.1, name="tiny2")


@pytest.fixture(scope="module")
def scenario_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("scen") / "tiny.json"
    write_scenario_file(SCENARIO, path)
    return path


def _run(args, capsys):
    code = evaluate.main(args)
    captured = capsys.readouterr()
    return code, captured


def test_random_policy_writes_eval_folder(scenario_file, tmp_path, capsys):
    out = tmp_path / "eval"
    code, captured = _run(["--policy", "random", "--scenario-file", str(scenario_file),
                           "--episodes", "2", "--first-seed", "3", "--figures", "1",
                           "--out", str(out)], capsys)
    assert code == 0, captured.err
    printed = json.loads(captured.out.strip().splitlines()[-1])
    assert printed["policy"] == "random" and printed["step"] is None
    result = json.loads((out / "eval.json").read_text())
    assert result["policy"] == "random" and result["checkpoint"] is None
    assert result["seeds"] == [3, 4] and result["period"] == policies.RANDOM_CBF_PERIOD
    assert result["controller"] == json.loads(dump_config(ControllerConfig()))
    assert len(result["per_episode"]) == 2
    for metric in ("episode_success", "spl", "pct_speed", "collisions", "infeasible_rate"):
        assert set(result["metrics"][metric]) == {"mean", "std"}
    assert (out / "episode_003.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert not (out / "episode_004.png").exists()
    for seed in (3, 4):
        record = load_rollout(out / f"episode_{seed:03d}.npz")
        validate_record(record)
        theta = record["cbf_params"]  # [T, N, 4]
        assert theta.shape[0] <= MAX_STEPS
        assert np.all(theta[..., :2] >= 0.1 - 1e-6) and np.all(theta[..., :2] <= 10 + 1e-5)
        assert np.all(theta[..., 2:] >= 1 - 1e-6) and np.all(theta[..., 2:] <= 2 + 1e-6)
        # Redrawn every 10 steps: constant within the first period, different per agent.
        assert np.all(theta == theta[:1])
        assert not np.allclose(theta[0, 0], theta[0, 1])


def test_random_policy_matches_the_sweep_random_baseline(scenario_file, tmp_path, capsys):
    out = tmp_path / "eval"
    code, _ = _run(["--policy", "random", "--scenario-file", str(scenario_file),
                    "--episodes", "2", "--figures", "0", "--out", str(out)], capsys)
    assert code == 0
    per_episode = json.loads((out / "eval.json").read_text())["per_episode"]
    baseline = sweep.run_random_baseline(SCENARIO, [0, 1], ControllerConfig())
    for e in range(2):
        for metric in ("spl", "pct_speed", "success", "min_clearance"):
            assert per_episode[e][metric] == pytest.approx(float(baseline.metrics[metric][e]),
                                                           rel=1e-6, abs=1e-7)


def test_random_policy_uses_the_controller_of_a_given_run(scenario_file, tmp_path, capsys):
    # A run folder's config alone is enough: the random policy loads no checkpoint.
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    config = dataclasses.replace(TrainConfig(), scenario=None, scenario_file="x.json",
                                 controller=ControllerConfig(collision_penalty=2.5))
    (run_dir / runs.CONFIG_FILE).write_text(dump_config(config))
    out = tmp_path / "eval"
    code, captured = _run(["--policy", "random", "--checkpoint", str(run_dir),
                           "--scenario-file", str(scenario_file), "--episodes", "2",
                           "--figures", "0", "--solver", "exact", "--out", str(out)], capsys)
    assert code == 0, captured.err
    result = json.loads((out / "eval.json").read_text())
    assert result["controller"]["collision_penalty"] == 2.5
    assert result["checkpoint"] == str(run_dir)


@pytest.mark.parametrize("argv, message", [
    (["--policy", "online"], "--checkpoint RUN_DIR is required with --policy online"),
    ([], "--checkpoint RUN_DIR is required"),
    (["--policy", "random", "--step", "3"], "--step cannot be used with --policy random"),
    (["--policy", "random", "--stochastic"], "--stochastic cannot be used"),
    (["--policy", "random", "--checkpoint", "/nonexistent/run"], "not a run folder"),
    (["--policy", "random", "--episodes", "0"], "--episodes"),
])
def test_bad_input_exits_2_with_one_line(argv, message, scenario_file, tmp_path, capsys):
    args = argv + ["--scenario-file", str(scenario_file), "--out", str(tmp_path / "eval")]
    code, captured = _run(args, capsys)
    assert code == 2
    err = captured.err.strip()
    assert err.startswith("error: ") and message in err and len(err.splitlines()) == 1
    assert not (tmp_path / "eval" / "eval.json").exists()


def test_unknown_policy_is_refused(scenario_file, tmp_path, capsys):
    code = evaluate.main(["--policy", "fixed", "--scenario-file", str(scenario_file),
                          "--out", str(tmp_path)])
    assert code == 2
    err = capsys.readouterr().err.strip()
    assert "argument --policy: invalid choice: 'fixed'" in err and len(err.splitlines()) == 1
