"""A training process killed with SIGKILL (here: in the middle of a checkpoint write)
loses nothing: --resume ends with the parameters and log of an uninterrupted run. And the
same seed gives bit-identical results in separate processes."""

from __future__ import annotations

import csv
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import jax
import numpy as np
import pytest
from conftest import make_scenario

from jcbf import runs
from jcbf.rollout.records import load_rollout
from jcbf.runs import checkpoint
from jcbf.scenarios import write_scenario_file

REPO = Path(__file__).resolve().parents[1]
SCENARIO = make_scenario([[-0.7, 0.5], [0.7, -0.5]], [[0.7, 0.5], [-0.7, -0.5]],
                         [[0.0, 0.0]], max_steps=5, perturb=0.1)
UPDATES = 8
TIMING_COLUMNS = {"update_s", "env_steps_per_s"}


def _train_cmd(scenario_file, run_dir, *extra):
    return [sys.executable, "-m", "jcbf.train", "--scenario-file", str(scenario_file),
            "--out", str(run_dir), "--num-envs", "4", "--num-steps", "8",
            "--updates", str(UPDATES), "--checkpoint-every", "1", "--eval-episodes", "0",
            "--no-progress", *extra]


def _env():
    return dict(os.environ, JAX_PLATFORMS="cpu", PYTHONPATH=str(REPO))


def _rows(run_dir):
    with (run_dir / "metrics.csv").open(newline="") as fh:
        return [{k: v for k, v in r.items() if k not in TIMING_COLUMNS}
                for r in csv.DictReader(fh)]


def _kill_during_checkpoint_write(proc, ckpt_dir: Path, after_steps: int, timeout=300):
    """SIGKILL `proc` as soon as a checkpoint write is in flight (orbax's temporary
    folder exists) once `after_steps` checkpoints are complete. Returns the names in the
    checkpoint folder at the moment of the kill."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and proc.poll() is None:
        try:
            names = os.listdir(ckpt_dir)
        except FileNotFoundError:
            names = []
        done = [n for n in names if n.isdigit()]
        if len(done) >= after_steps and any("tmp" in n for n in names):
            os.kill(proc.pid, signal.SIGKILL)
            proc.wait()
            return names
        time.sleep(0.0005)
    raise AssertionError("the training process ended before a checkpoint write was caught")


@pytest.fixture(scope="module")
def scenario_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("scen") / "tiny.json"
    write_scenario_file(SCENARIO, path)
    return path


# End to end in three subprocesses (about a minute here): `make test-slow`. The fast suite
# keeps the in-process resume test of tests/test_train.py.
@pytest.mark.slow
def test_sigkill_during_a_checkpoint_write_then_resume_matches_uninterrupted(
        scenario_file, tmp_path):
    straight, broken = tmp_path / "straight", tmp_path / "broken"
    subprocess.run(_train_cmd(scenario_file, straight), env=_env(), check=True,
                   capture_output=True, timeout=600)

    proc = subprocess.Popen(_train_cmd(scenario_file, broken), env=_env(),
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    names = _kill_during_checkpoint_write(proc, broken / checkpoint.CHECKPOINT_DIR, 2)
    assert proc.returncode == -signal.SIGKILL
    in_flight = [n for n in names if "tmp" in n]
    complete = sorted(int(n) for n in names if n.isdigit())
    assert in_flight and complete and max(complete) < UPDATES
    # The interrupted write never shows as a checkpoint; the run resumes from the last
    # complete one and finishes.
    mngr = checkpoint.manager(broken, create=False)
    assert max(checkpoint.available_steps(mngr)) == max(complete)
    mngr.close()
    resumed = subprocess.run(_train_cmd(scenario_file, broken, "--resume"), env=_env(),
                             capture_output=True, text=True, timeout=600)
    assert resumed.returncode == 0, resumed.stderr[-2000:]

    a, _, step_a = runs.load_policy(straight)
    b, _, step_b = runs.load_policy(broken)
    assert step_a == step_b == UPDATES
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    assert _rows(broken) == _rows(straight)  # bit-identical training metrics


def test_same_seed_gives_bit_identical_rollouts_in_separate_processes(tmp_path):
    outs = []
    for k in range(2):
        out = tmp_path / f"r{k}.npz"
        subprocess.run([sys.executable, "-m", "jcbf.rollout", "--scenario", "cross",
                        "--zeta", "1", "--eta", "1", "--seed", "7", "--max-steps", "120",
                        "--out", str(out)], env=_env(), check=True, capture_output=True,
                       timeout=600)
        outs.append(load_rollout(out))
    assert outs[0].keys() == outs[1].keys()
    for key in outs[0]:
        np.testing.assert_array_equal(outs[0][key], outs[1][key], err_msg=key)
