"""Every CLI refuses bad input the same way: one line on stderr that names the flag or
field (and the allowed range), exit status 2, no traceback, nothing written.

One table for all of them (the per-module tests check more of each message).
"""

from __future__ import annotations

import json
import runpy
import shutil
import subprocess
import sys
import warnings
from pathlib import Path

import pytest

from jcbf.cli import evaluate, plot, rollout, sweep, train
from jcbf.runs import checkpoint

REPO = Path(__file__).resolve().parents[1]
UNWRITABLE = "/proc/jcbf-cannot-write-here"


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("inputs")
    (d / "not_json.json").write_text("{ this is not json")
    (d / "no_goals.json").write_text(json.dumps({"name": "x", "starts": [[0, 0]], "obstacles": []}))
    (d / "overlap.json").write_text(json.dumps(
        {"name": "x", "starts": [[0, 0], [0.1, 0]], "goals": [[1, 0], [2, 0]], "obstacles": []}))
    (d / "on_obstacle.json").write_text(json.dumps(
        {"name": "x", "starts": [[0, 0]], "goals": [[3, 0]], "obstacles": [[0.2, 0]]}))
    (d / "bad_radius.json").write_text(json.dumps(
        {"name": "x", "starts": [[0, 0]], "goals": [[3, 0]], "obstacles": [],
         "agent_radius": -1}))
    (d / "nan_start.json").write_text(
        '{"name": "x", "starts": [[NaN, 0]], "goals": [[3, 0]], "obstacles": []}')
    (d / "empty_run").mkdir()
    return d


@pytest.fixture(scope="module")
def corrupt_run(tmp_path_factory):
    """A run folder as jcbf.train writes it (config, scenario, a checkpoint of the
    runner; conftest.write_untrained_run, no update compiled) whose every checkpoint
    file is damaged."""
    from conftest import make_scenario, write_untrained_run

    from jcbf.config import PolicyConfig

    run_dir = tmp_path_factory.mktemp("corrupt")
    scenario = make_scenario([[-1.0, 0.0], [1.0, 0.0]], [[1.0, 0.0], [-1.0, 0.0]],
                             [[0.0, 1.5]], name="tiny")
    write_untrained_run(run_dir, scenario, PolicyConfig(hidden=8), step=2, num_envs=2)
    for path in (run_dir / checkpoint.CHECKPOINT_DIR).rglob("*"):
        if path.is_file() and path.stat().st_size > 0 and "metadata" not in path.name:
            path.write_bytes(b"\0garbage")
    return run_dir


def _fixed(*extra, out="OUT/r.npz"):
    return ["--scenario", "poc", "--zeta", "1", "--eta", "1", "--out", out, *extra]


CASES = [
    # (id, cli, argv, text the message must contain)
    ("rollout-unknown-scenario", rollout.main,
     ["--scenario", "nope", "--zeta", "1", "--eta", "1", "--out", "OUT/r.npz"],
     "unknown scenario"),
    ("rollout-missing-file", rollout.main,
     ["--scenario-file", "FILES/missing.json", "--zeta", "1", "--eta", "1",
      "--out", "OUT/r.npz"], "missing.json"),
    ("rollout-not-json", rollout.main,
     ["--scenario-file", "FILES/not_json.json", "--zeta", "1", "--eta", "1",
      "--out", "OUT/r.npz"], "JSON"),
    ("rollout-no-goals", rollout.main,
     ["--scenario-file", "FILES/no_goals.json", "--zeta", "1", "--eta", "1",
      "--out", "OUT/r.npz"], "goals"),
    ("rollout-overlapping-starts", rollout.main,
     ["--scenario-file", "FILES/overlap.json", "--zeta", "1", "--eta", "1",
      "--out", "OUT/r.npz"], "overlap"),
    ("rollout-start-on-obstacle", rollout.main,
     ["--scenario-file", "FILES/on_obstacle.json", "--zeta", "1", "--eta", "1",
      "--out", "OUT/r.npz"], "obstacle"),
    ("rollout-negative-radius", rollout.main,
     ["--scenario-file", "FILES/bad_radius.json", "--zeta", "1", "--eta", "1",
      "--out", "OUT/r.npz"], "radi"),
    ("rollout-nan-start", rollout.main,
     ["--scenario-file", "FILES/nan_start.json", "--zeta", "1", "--eta", "1",
      "--out", "OUT/r.npz"], "starts"),
    ("rollout-zeta-zero", rollout.main, _fixed("--zeta", "0"), "--zeta"),
    ("rollout-zeta-negative", rollout.main, _fixed("--zeta-a", "-1"), "--zeta-a"),
    ("rollout-zeta-nan", rollout.main, _fixed("--zeta", "nan"), "--zeta"),
    ("rollout-eta-below-one", rollout.main, _fixed("--eta", "0.5"), "--eta"),
    ("rollout-eta-nan", rollout.main, _fixed("--eta-o", "nan"), "--eta-o"),
    ("rollout-seed-negative", rollout.main, _fixed("--seed", "-1"), "--seed"),
    ("rollout-seed-too-large", rollout.main, _fixed("--seed", str(2**32)), "--seed"),
    ("rollout-max-steps-zero", rollout.main, _fixed("--max-steps", "0"), "--max-steps"),
    ("rollout-out-not-npz", rollout.main, _fixed(out="OUT/r.txt"), "--out"),
    ("rollout-random-without-agents", rollout.main,
     ["--scenario", "random", "--obstacles", "1", "--zeta", "1", "--eta", "1",
      "--out", "OUT/r.npz"], "--agents"),
    ("rollout-random-name-bad-key", rollout.main,
     ["--scenario", "random(agents=8,obstacles=1,seed=0,speed=1)", "--zeta", "1",
      "--eta", "1", "--out", "OUT/r.npz"], "unknown key 'speed'"),
    ("rollout-out-unwritable", rollout.main, _fixed(out=f"{UNWRITABLE}/r.npz"),
     "cannot write"),
    ("rollout-qp-rows-zero", rollout.main, _fixed("--qp-rows", "0,1"), "--qp-rows"),
    ("rollout-qp-rows-one-number", rollout.main, _fixed("--qp-rows", "3"), "--qp-rows"),
    ("rollout-qp-rows-not-integers", rollout.main, _fixed("--qp-rows", "a,b"), "--qp-rows"),
    ("rollout-backend-without-qp-rows", rollout.main, _fixed("--neighbour-backend", "cells"),
     "--neighbour-backend"),
    ("rollout-cell-capacity-zero", rollout.main,
     _fixed("--qp-rows", "3,1", "--cell-capacity", "0"), "--cell-capacity"),
    ("sweep-zeta-range-zero", sweep.main,
     ["--scenario", "poc", "--zeta-range", "0", "10", "--out", "OUT/s"], "--zeta-range"),
    ("sweep-zeta-range-reversed", sweep.main,
     ["--scenario", "poc", "--zeta-range", "5", "1", "--out", "OUT/s"], "--zeta-range"),
    ("sweep-eta-range-below-one", sweep.main,
     ["--scenario", "poc", "--eta-range", "0.5", "2", "--out", "OUT/s"], "--eta-range"),
    ("sweep-eta-range-nan", sweep.main,
     ["--scenario", "poc", "--eta-range", "nan", "2", "--out", "OUT/s"], "--eta-range"),
    ("sweep-grid-zero", sweep.main,
     ["--scenario", "poc", "--grid", "0", "10", "--out", "OUT/s"], "--grid"),
    ("sweep-grid-negative", sweep.main,
     ["--scenario", "poc", "--grid", "10", "-2", "--out", "OUT/s"], "--grid"),
    ("sweep-seeds-zero", sweep.main,
     ["--scenario", "poc", "--seeds", "0", "--out", "OUT/s"], "--seeds"),
    ("sweep-first-seed-negative", sweep.main,
     ["--scenario", "poc", "--first-seed", "-1", "--out", "OUT/s"], "--first-seed"),
    ("sweep-rank-unknown", sweep.main,
     ["--scenario", "poc", "--rank", "fastest", "--out", "OUT/s"], "--rank"),
    ("sweep-collision-tolerance-negative", sweep.main,
     ["--scenario", "poc", "--collision-tolerance", "-0.001", "--out", "OUT/s"],
     "--collision-tolerance"),
    ("sweep-out-unwritable", sweep.main,
     ["--scenario", "poc", "--out", f"{UNWRITABLE}/s"], "cannot write"),
    ("sweep-qp-rows-zero", sweep.main,
     ["--scenario", "poc", "--qp-rows", "3,0", "--out", "OUT/s"], "--qp-rows"),
    ("sweep-cell-capacity-without-qp-rows", sweep.main,
     ["--scenario", "poc", "--cell-capacity", "8", "--out", "OUT/s"], "--cell-capacity"),
    ("train-unknown-scenario", train.main, ["--scenario", "nope", "--out", "OUT/t"],
     "unknown scenario"),
    ("train-overlapping-file", train.main,
     ["--scenario-file", "FILES/overlap.json", "--out", "OUT/t"], "overlap"),
    ("train-agents-without-random", train.main,
     ["--scenario", "poc", "--agents", "8", "--out", "OUT/t"], "--agents"),
    ("evaluate-layout-seed-negative", evaluate.main,
     ["--policy", "random", "--scenario", "random", "--agents", "8", "--obstacles", "1",
      "--layout-seed", "-1", "--out", "OUT/e"], "--layout-seed"),
    ("train-num-envs-zero", train.main,
     ["--scenario", "poc", "--num-envs", "0", "--out", "OUT/t"], "--num-envs"),
    ("train-updates-zero", train.main,
     ["--scenario", "poc", "--updates", "0", "--out", "OUT/t"], "--updates"),
    ("train-seed-negative", train.main,
     ["--scenario", "poc", "--seed", "-5", "--out", "OUT/t"], "--seed"),
    ("train-learning-rate-nan", train.main,
     ["--scenario", "poc", "--learning-rate", "nan", "--out", "OUT/t"], "--learning-rate"),
    ("train-resume-nothing", train.main, ["--resume", "--out", "FILES/empty_run"],
     "nothing to resume"),
    ("train-out-unwritable", train.main, ["--scenario", "poc", "--out", UNWRITABLE],
     "cannot write"),
    ("train-qp-rows-not-integers", train.main,
     ["--scenario", "poc", "--qp-rows", "8,x", "--out", "OUT/t"], "--qp-rows"),
    ("train-unknown-policy-output", train.main,
     ["--scenario", "poc", "--policy-outputs", "gains,steer", "--out", "OUT/t"],
     "--policy-outputs"),
    ("train-margin-max-without-margin", train.main,
     ["--scenario", "poc", "--margin-max", "0.1", "--out", "OUT/t"], "--margin-max"),
    ("train-margin-max-zero", train.main,
     ["--scenario", "poc", "--policy-outputs", "gains,margin", "--margin-max", "0",
      "--out", "OUT/t"], "--margin-max"),
    ("train-backend-without-qp-rows", train.main,
     ["--scenario", "poc", "--neighbour-backend", "cells", "--out", "OUT/t"],
     "--neighbour-backend"),
    ("evaluate-qp-rows-one-number", evaluate.main,
     ["--policy", "random", "--scenario", "poc", "--qp-rows", "3", "--out", "OUT/e"],
     "--qp-rows"),
    ("evaluate-backend-without-qp-rows", evaluate.main,
     ["--policy", "random", "--scenario", "poc", "--neighbour-backend", "cells",
      "--out", "OUT/e"], "--neighbour-backend"),
    ("evaluate-missing-checkpoint", evaluate.main,
     ["--checkpoint", "FILES/no_such_run", "--scenario", "poc", "--out", "OUT/e"],
     "no_such_run"),
    ("evaluate-not-a-run", evaluate.main,
     ["--checkpoint", "FILES/empty_run", "--scenario", "poc", "--out", "OUT/e"],
     "not a run folder"),
    ("evaluate-corrupt-checkpoints", evaluate.main,
     ["--checkpoint", "CORRUPT", "--scenario", "poc", "--out", "OUT/e"],
     "no readable checkpoint"),
    ("evaluate-no-such-step", evaluate.main,
     ["--checkpoint", "CORRUPT", "--step", "99", "--scenario", "poc", "--out", "OUT/e"],
     "--step"),
    ("evaluate-episodes-zero", evaluate.main,
     ["--checkpoint", "CORRUPT", "--episodes", "0", "--scenario", "poc", "--out", "OUT/e"],
     "--episodes"),
    ("evaluate-unknown-scenario", evaluate.main,
     ["--checkpoint", "CORRUPT", "--scenario", "nope", "--out", "OUT/e"],
     "unknown scenario"),
    ("plot-out-not-png", plot.main, ["--scenario", "poc", "--out", "OUT/fig.jpg"], ".png"),
    ("plot-missing-rollout", plot.main, ["FILES/missing.npz", "--out", "OUT/fig.png"],
     "missing.npz"),
]


@pytest.mark.parametrize("cli, argv, needle", [c[1:] for c in CASES],
                         ids=[c[0] for c in CASES])
def test_bad_input_is_one_line_exit_2(cli, argv, needle, files, tmp_path, capsys, request):
    needs_run = any("CORRUPT" in a for a in argv)
    run_dir = request.getfixturevalue("corrupt_run") if needs_run else None
    out = tmp_path / "out"
    argv = [a.replace("FILES", str(files)).replace("OUT", str(out))
            .replace("CORRUPT", str(run_dir)) for a in argv]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the damaged checkpoints warn before the error
        code = cli(argv)
    err = capsys.readouterr().err.strip()
    assert code == 2, err
    assert err.startswith("error: "), err
    assert len(err.splitlines()) == 1, err
    assert "Traceback" not in err
    assert needle in err, err
    assert not out.exists() or not any(out.rglob("*.npz")), "nothing is written on bad input"


def test_the_table_is_large_enough():
    assert len(CASES) >= 30
    assert {c[1] for c in CASES} >= {rollout.main, sweep.main, train.main, evaluate.main}


# Usage errors (argparse's: an unknown flag, a typed flag's bad value, a missing flag) of
# every `python -m jcbf.X` and of an experiment script, through the real __main__ shim
# (run in-process: each is parsed before any work, and a fresh interpreter costs seconds).
# Each first argv is just --bogus (whatever argparse says first, in one line); the others
# give the required flags, so that the message names the bad flag.
USAGE_CASES = [
    # (program: a jcbf package or experiments/<name>.py, argv, text the message contains)
    ("train", ["--bogus"], "required: --out"),
    ("train", ["--out", "OUT", "--bogus"], "unrecognized arguments: --bogus"),
    ("train", ["--out", "OUT", "--updates", "abc"],
     "argument --updates: invalid int value: 'abc'"),
    ("evaluate", ["--bogus"], "required: --out"),
    ("evaluate", ["--scenario", "poc", "--out", "OUT", "--bogus"],
     "unrecognized arguments: --bogus"),
    ("evaluate", ["--scenario", "poc", "--out", "OUT", "--episodes", "1.5"],
     "argument --episodes: invalid int value: '1.5'"),
    ("rollout", ["--bogus"], "required: --out"),
    ("rollout", ["--scenario", "poc", "--out", "OUT", "--bogus"],
     "unrecognized arguments: --bogus"),
    ("rollout", ["--scenario", "poc", "--out", "OUT", "--zeta", "abc"],
     "argument --zeta: invalid float value: 'abc'"),
    ("sweep", ["--bogus"], "required: --out"),
    ("sweep", ["--scenario", "poc", "--out", "OUT", "--bogus"],
     "unrecognized arguments: --bogus"),
    ("sweep", ["--scenario", "poc", "--out", "OUT", "--seeds", "x"],
     "argument --seeds: invalid int value: 'x'"),
    ("bench", ["--bogus"], "COMMAND"),
    ("bench", ["qp", "--bogus"], "unrecognized arguments: --bogus"),
    ("bench", ["qp", "--repeats", "x"], "argument --repeats: invalid int value: 'x'"),
    ("plot", ["--bogus"], "unrecognized arguments: --bogus"),
    ("plot", ["--stride", "x"], "argument --stride: invalid int value: 'x'"),
    ("export", ["--bogus"], "required: --out"),
    ("export", ["--fixed", "1", "1", "1", "1", "--out", "OUT", "--bogus"],
     "unrecognized arguments: --bogus"),
    ("export", ["--fixed", "1", "1", "1", "x", "--out", "OUT"],
     "argument --fixed: invalid float value: 'x'"),
    ("robot", ["--bogus"], "COMMAND"),
    ("robot", ["serve", "--controller", "OUT", "--bogus"], "unrecognized arguments: --bogus"),
    ("robot", ["serve", "--checkpoint", "OUT", "--step", "x"],
     "--step must be best, last or a checkpoint step, got 'x'"),
    ("baselines.orca", ["--scenario", "poc", "--out", "OUT", "--bogus"],
     "unrecognized arguments: --bogus"),
    ("baselines.orca", ["--scenario", "poc", "--out", "OUT", "--episodes", "x"],
     "argument --episodes: invalid int value: 'x'"),
    ("experiments/poc.py", ["--bogus"], "unrecognized arguments: --bogus"),
    ("experiments/poc.py", ["--seeds", "x"], "argument --seeds: invalid int value: 'x'"),
]


@pytest.mark.parametrize("program, argv, needle", USAGE_CASES,
                         ids=[f"{c[0]}-{i}" for i, c in enumerate(USAGE_CASES)])
def test_usage_error_is_one_line_exit_2(program, argv, needle, tmp_path, capsys,
                                        monkeypatch):
    out = tmp_path / "out"
    monkeypatch.setattr(sys, "argv", [program, *(a.replace("OUT", str(out)) for a in argv)])
    with pytest.raises(SystemExit) as exit_:
        if program.endswith(".py"):
            runpy.run_path(str(REPO / program), run_name="__main__")
        else:
            runpy.run_module(f"jcbf.{program}", run_name="__main__")
    captured = capsys.readouterr()
    err = captured.err.strip()
    assert exit_.value.code == 2, err
    assert captured.out == ""
    assert err.startswith("error: "), err
    assert len(err.splitlines()) == 1, err  # argparse's usage block would be more lines
    assert needle in err, err
    assert not out.exists(), "nothing is written on a usage error"


def test_usage_cases_cover_every_cli():
    """Every `python -m jcbf.X` (a jcbf/X/__main__.py), and every CLI module of jcbf/cli
    (but the shared ones), is in USAGE_CASES."""
    covered = {c[0] for c in USAGE_CASES}
    shims = {".".join(p.parent.relative_to(REPO / "jcbf").parts)
             for p in (REPO / "jcbf").glob("**/__main__.py")}
    modules = {p.stem for p in (REPO / "jcbf" / "cli").glob("*.py")} - {
        "__init__", "common", "experiments"}
    assert {s.split(".")[-1] for s in shims} == modules  # jcbf.baselines.orca -> cli/orca
    assert shims <= covered


def test_usage_error_of_a_real_process():
    """The same through a fresh interpreter: exactly one line on stderr (no traceback, no
    usage block), nothing on stdout, exit status 2."""
    proc = subprocess.run(
        [sys.executable, "-m", "jcbf.rollout", "--scenario", "poc", "--out", "r.npz",
         "--bogus"], capture_output=True, text=True, cwd=REPO, timeout=120)
    assert proc.returncode == 2, proc.stderr
    assert proc.stdout == ""
    assert proc.stderr == "error: unrecognized arguments: --bogus\n"


def teardown_module(module):
    shutil.rmtree(Path("/tmp/never"), ignore_errors=True)
