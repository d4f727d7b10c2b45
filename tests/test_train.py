"""Training runs: checkpoints, resume equivalence, the train/evaluate CLIs, multi-device."""

from __future__ import annotations

import csv
import dataclasses
import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import jax
import numpy as np
import pytest
from conftest import make_scenario

from jcbf import runs, train
from jcbf.cli import evaluate as evaluate_cli
from jcbf.cli import train as train_cli
from jcbf.config import PolicyConfig, PPOConfig, TrainConfig
from jcbf.rollout.records import load_rollout, validate_record
from jcbf.runs import checkpoint
from jcbf.scenarios import write_scenario_file

REPO = Path(__file__).resolve().parents[1]

# The same tiny problem as tests/test_ppo.py, so the compiled update is shared.
SCENARIO = make_scenario([[-0.7, 0.5], [0.7, -0.5]], [[0.7, 0.5], [-0.7, -0.5]],
                         [[0.0, 0.0]], max_steps=5, perturb=0.1)
CONFIG = dataclasses.replace(
    TrainConfig(), scenario=None, scenario_file="tiny.json", updates=4,
    checkpoint_every=2, eval_episodes=0,
    ppo=PPOConfig(num_envs=4, num_steps=8, epochs=2, minibatches=2),
    policy=PolicyConfig(hidden=16))
TIMING_COLUMNS = {"update_s", "env_steps_per_s"}


def _leaves(runner):
    return [np.asarray(x) for x in jax.tree.leaves(runner)]


def _rows(run_dir: Path):
    with (run_dir / runs.METRICS_FILE).open(newline="") as fh:
        return [{k: v for k, v in r.items() if k not in TIMING_COLUMNS}
                for r in csv.DictReader(fh)]


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory):
    run_dir = tmp_path_factory.mktemp("straight")
    runs.write_run_files(run_dir, CONFIG, SCENARIO)  # as the CLI does: a whole run folder
    runner, _ = train.train(CONFIG, SCENARIO, run_dir, progress=False)
    return run_dir, runner


def test_resume_gives_the_parameters_of_an_uninterrupted_run(uninterrupted, tmp_path):
    straight_dir, straight = uninterrupted
    half = dataclasses.replace(CONFIG, updates=2)
    train.train(half, SCENARIO, tmp_path, progress=False)
    resumed, _ = train.train(CONFIG, SCENARIO, tmp_path, resume=True, progress=False)
    for a, b in zip(_leaves(straight), _leaves(resumed), strict=True):
        np.testing.assert_array_equal(a, b)
    assert _rows(tmp_path) == _rows(straight_dir)
    assert checkpoint.available_steps(checkpoint.manager(tmp_path, create=False)) == [2, 4]


def test_resume_drops_log_rows_written_after_the_checkpoint(uninterrupted, tmp_path):
    # A run killed after update 3 (checkpoint 2) has a log row for update 3 that the
    # resumed run writes again: it must appear once, with the resumed values.
    straight_dir, _ = uninterrupted
    train.train(dataclasses.replace(CONFIG, updates=3, checkpoint_every=2), SCENARIO,
                tmp_path, progress=False)
    mngr = checkpoint.manager(tmp_path, create=False)
    mngr.delete(3)  # as if killed before the final checkpoint
    mngr.close()
    train.train(CONFIG, SCENARIO, tmp_path, resume=True, progress=False)
    assert _rows(tmp_path) == _rows(straight_dir)


def test_checkpoint_round_trip_is_exact(uninterrupted):
    run_dir, runner = uninterrupted
    mngr = checkpoint.manager(run_dir, create=False)
    target = train.build_runner(CONFIG, ppo_env_params())
    step, restored = checkpoint.restore_latest(mngr, target)
    assert step == 4
    for a, b in zip(_leaves(runner), _leaves(restored), strict=True):
        np.testing.assert_array_equal(a, b)
    assert int(restored.update) == 4


def ppo_env_params():
    from jcbf.model import env
    return env.make_env_params(SCENARIO, CONFIG.controller)


def test_corrupt_latest_checkpoint_falls_back_to_the_previous_one(uninterrupted, tmp_path):
    import shutil

    run_dir = tmp_path / "copy"
    shutil.copytree(uninterrupted[0], run_dir)
    latest = run_dir / checkpoint.CHECKPOINT_DIR / "4"
    damaged = 0
    for path in latest.rglob("*"):
        if path.is_file() and path.stat().st_size > 0 and "metadata" not in path.name:
            path.write_bytes(b"\0garbage")
            damaged += 1
    assert damaged
    target = train.build_runner(CONFIG, ppo_env_params())
    with pytest.warns(UserWarning, match="checkpoint 4 .* unreadable"):
        step, _ = checkpoint.restore_latest(checkpoint.manager(run_dir, create=False), target)
    assert step == 2


def test_training_refuses_a_folder_with_checkpoints_unless_resuming(uninterrupted):
    from jcbf.common.errors import InputError

    with pytest.raises(InputError, match="already holds checkpoints.*resume=True"):
        train.train(CONFIG, SCENARIO, uninterrupted[0], progress=False)


def test_fine_tuning_starts_from_the_named_checkpoint_and_nothing_else(uninterrupted):
    run_dir, _ = uninterrupted
    params = ppo_env_params()
    tuned = train.build_runner(dataclasses.replace(
        CONFIG, init_from=str(run_dir), init_step=2, seed=7), params)
    fresh = train.build_runner(dataclasses.replace(CONFIG, seed=7), params)
    # The network is checkpoint 2 as the evaluation loader reads it ...
    source, _, step = runs.load_policy(run_dir, 2)
    assert step == 2
    for a, b in zip(_leaves(tuned.net_params), _leaves(source), strict=True):
        np.testing.assert_array_equal(a, b)
    assert any(not np.array_equal(a, b) for a, b in
               zip(_leaves(source), _leaves(fresh.net_params), strict=True))
    # ... and everything else (optimiser, environments, key, counter) a fresh run's.
    rest = tuned.replace(net_params=fresh.net_params)
    for a, b in zip(_leaves(rest), _leaves(fresh), strict=True):
        np.testing.assert_array_equal(a, b)


def test_fine_tuning_resolves_and_checks_its_source(uninterrupted, tmp_path):
    from jcbf.common.errors import InputError
    from jcbf.train.runner import resolve_init_step

    run_dir, _ = uninterrupted
    named = lambda step: dataclasses.replace(CONFIG, init_from=str(run_dir), init_step=step)
    assert resolve_init_step(named("last")).init_step == 4
    assert resolve_init_step(CONFIG) is CONFIG
    with pytest.raises(InputError, match="^init_step 3: no such checkpoint"):
        resolve_init_step(named(3))
    with pytest.raises(InputError, match="^init_step best: .* has no selection.json"):
        resolve_init_step(named("best"))
    other = dataclasses.replace(named(4), policy=PolicyConfig(hidden=32))
    with pytest.raises(InputError, match="^init_from .*differs in hidden"):
        train.build_runner(other, ppo_env_params())
    with pytest.raises(InputError, match="^init_from .* is not a run folder"):
        resolve_init_step(dataclasses.replace(named(4), init_from=str(tmp_path)))
    for bad in (0, "newest", True):
        with pytest.raises(InputError, match="^init_step"):
            dataclasses.replace(CONFIG, init_step=bad)


# ---------------------------------------------------------------------------------------
# Command line


@pytest.fixture(scope="module")
def scenario_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("scen") / "tiny.json"
    write_scenario_file(SCENARIO, path)
    return path


TINY_FLAGS = ["--num-envs", "4", "--num-steps", "8", "--no-progress"]


def test_train_then_evaluate_cli(scenario_file, tmp_path, capsys):
    run_dir = tmp_path / "run"
    code = train_cli.main(["--scenario-file", str(scenario_file), "--out", str(run_dir),
                       "--updates", "2", "--eval-episodes", "2", "--select-episodes", "2",
                       *TINY_FLAGS])
    assert code == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert summary["updates"] == 2 and "eval" in summary
    saved = json.loads((run_dir / "config.json").read_text())
    assert saved["ppo"]["num_envs"] == 4 and saved["ppo"]["gamma"] == 0.99
    assert saved["controller"]["collision_penalty"] == 5.0
    for name in ("scenario.json", "metrics.csv", "learning_curve.png", "eval/eval.json",
                 "eval/episode_000.npz", "eval/episode_001.png"):
        assert (run_dir / name).exists(), name
    assert list((run_dir / "tb").glob("events.out.tfevents.*"))
    assert len(_rows(run_dir)) == 2

    # Resume to extend the run; a changed setting is refused.
    assert train_cli.main(["--out", str(run_dir), "--resume", "--updates", "3",
                       "--no-progress"]) == 0
    assert len(_rows(run_dir)) == 3
    capsys.readouterr()
    assert train_cli.main(["--out", str(run_dir), "--resume", "--updates", "4",
                       "--num-envs", "8", "--no-progress"]) == 2
    assert "num_envs" in capsys.readouterr().err

    out_dir = tmp_path / "eval"
    code = evaluate_cli.main(["--checkpoint", str(run_dir), "--scenario-file", str(scenario_file),
                          "--episodes", "2", "--first-seed", "5", "--out", str(out_dir)])
    assert code == 0
    result = json.loads((out_dir / "eval.json").read_text())
    # Two episodes, as the run's own evaluation played: the same compiled rollouts.
    assert result["seeds"] == [5, 6] and result["step"] == 3
    for metric in ("episode_success", "spl", "pct_speed", "collisions", "infeasible_rate"):
        assert set(result["metrics"][metric]) == {"mean", "std"}
    assert len(result["per_episode"]) == 2
    for seed in (5, 6):
        record = load_rollout(out_dir / f"episode_{seed:03d}.npz")
        validate_record(record)
        assert np.all(record["cbf_params"][..., :2] >= 0.1 - 1e-6)
        assert np.all(record["cbf_params"][..., 2:] <= 2.0 + 1e-6)

    # Selection: both checkpoints (2, and 3 after the resume) played seeds 1000, 1001;
    # evaluate --step best plays the recorded best, and its scores on those seeds are the
    # recorded ones (the evaluation CLI's own code path).
    selected = runs.read_selection(run_dir)
    assert [e["step"] for e in selected["checkpoints"]] == [2, 3]
    assert selected["seeds"] == [1000, 1001] and selected["last"] == 3
    best = next(e for e in selected["checkpoints"] if e["step"] == selected["best"])
    code = evaluate_cli.main(["--checkpoint", str(run_dir), "--scenario-file", str(scenario_file),
                              "--episodes", "2", "--first-seed", "1000", "--step", "best",
                              "--figures", "0", "--out", str(tmp_path / "best")])
    assert code == 0
    result = json.loads((tmp_path / "best" / "eval.json").read_text())
    assert result["step"] == selected["best"]
    np.testing.assert_allclose(result["metrics"]["episode_success"]["mean"],
                               best["episode_success"], atol=1e-6)


@pytest.mark.parametrize("argv, message", [
    (["--scenario", "nope"], "unknown scenario"),
    (["--num-envs", "0"], "--num-envs"),
    (["--num-steps", "-1"], "--num-steps"),
    (["--updates", "0"], "--updates"),
    (["--seed", "-1"], "--seed"),
    (["--seed", str(2**32)], "--seed"),
    (["--checkpoint-every", "0"], "--checkpoint-every"),
    (["--eval-episodes", "-1"], "--eval-episodes"),
    (["--select-episodes", "-1"], "--select-episodes"),
    (["--noise-hold", "0"], "--noise-hold"),
    (["--target-kl", "0"], "--target-kl"),
    (["--value-norm", "maybe"], "--value-norm"),
    (["--learning-rate", "nan"], "--learning-rate"),
    (["--collision-penalty", "-1"], "--collision-penalty"),
    (["--resume"], "nothing to resume"),
    (["--init-step", "best"], "--init-step names --init-from's checkpoint"),
    (["--init-from", "/nonexistent/run"], "--init-from '/nonexistent/run' is not a run"),
    (["--init-from", "/nonexistent/run", "--init-step", "newest"], "--init-step"),
])
def test_train_cli_rejects_bad_input(argv, message, tmp_path, capsys):
    base = ["--out", str(tmp_path / "run"), "--no-progress"]
    if "--scenario" not in argv and "--resume" not in argv:
        base += ["--scenario", "poc"]
    assert train_cli.main(base + argv) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: ") and message in err and "Traceback" not in err
    assert len(err.splitlines()) == 1


@pytest.mark.parametrize("argv, message", [
    (["--checkpoint", "/nonexistent/run"], "not a run folder"),
    (["--episodes", "0"], "--episodes"),
    (["--first-seed", "-3"], "--first-seed"),
    (["--step", "newest"], "--step"),
])
def test_evaluate_cli_rejects_bad_input(argv, message, tmp_path, capsys):
    base = {"--checkpoint": str(tmp_path), "--out": str(tmp_path / "eval")}
    for flag, value in zip(argv[::2], argv[1::2], strict=True):
        base[flag] = value
    args = [x for kv in base.items() for x in kv] + ["--scenario", "poc"]
    assert evaluate_cli.main(args) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: ") and message in err


# ---------------------------------------------------------------------------------------
# Several devices: the environment axis sharded over 2 (forced) host devices.

TWO_DEVICES = textwrap.dedent("""
    import dataclasses, jax, numpy as np
    from conftest import make_scenario
    from jcbf import train
    from jcbf.train import ppo
    from jcbf.cli import train as train_cli
    from jcbf.model import env
    from jcbf.config import PolicyConfig, PPOConfig, TrainConfig
    assert len(jax.devices()) == 2, jax.devices()
    scen = make_scenario([[-0.7, 0.5], [0.7, -0.5]], [[0.7, 0.5], [-0.7, -0.5]],
                         [[0.0, 0.0]], max_steps=5, perturb=0.1)
    cfg = dataclasses.replace(TrainConfig(), updates=2, eval_episodes=0,
        ppo=PPOConfig(num_envs=4, num_steps=8, epochs=2, minibatches=2),
        policy=PolicyConfig(hidden=16))
    params = env.make_env_params(scen, cfg.controller)
    results = []
    for devices in (jax.devices(), jax.devices()[:1]):
        mesh = train.env_mesh(devices)
        runner = train.build_runner(cfg, params, mesh)
        if len(devices) == 2:
            shards = runner.env_state.positions.addressable_shards
            assert sorted(s.device.id for s in shards) == [0, 1]
            assert shards[0].data.shape[0] == 2
        for _ in range(cfg.updates):
            runner, metrics = ppo.compiled_update(runner, params, cfg.ppo, cfg.policy)
        results.append([np.asarray(x) for x in jax.tree.leaves(runner.net_params)])
    err = max(float(np.max(np.abs(a - b))) for a, b in zip(*results))
    print("max_param_diff", err)
    assert err < 1e-4, err
    # 3 environments cannot be split over 2 devices: a one-line input error, exit 2.
    assert train_cli.main(["--scenario", "poc", "--out", "/tmp/never", "--num-envs", "3",
                       "--num-steps", "4", "--no-progress"]) == 2
""")


# Two compiles of the update in a subprocess with 2 forced host devices (about a minute
# here): `make test-slow`. The fast suite keeps the sharded single-device update.
@pytest.mark.slow
def test_training_shards_environments_over_two_devices(tmp_path):
    script = tmp_path / "two_devices.py"
    script.write_text(TWO_DEVICES)
    environ = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=2",
                   JAX_PLATFORMS="cpu", PYTHONPATH=f"{REPO / 'tests'}:{REPO}")
    proc = subprocess.run([sys.executable, str(script)], env=environ, capture_output=True,
                          text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "max_param_diff" in proc.stdout


def test_fresh_runners_are_the_op_by_op_ones_bit_for_bit():
    """PPO's fresh runner is one program around its eagerly reset environments
    (jcbf.train.state.fresh_runner_program); the same function run op by op, as the
    code did before (library jits such as jax.random's stay compiled, as in any eager
    call), gives the same values, dtypes and weak types, on a perturbed layout and with
    the options that add state. APG's and ES's fresh runners are built the same way from
    the same network initialiser, with optimiser states that start at zero."""
    from jcbf.config import PerceptionConfig
    from jcbf.model import env
    from jcbf.train.ppo import state as ppo_state
    from jcbf.train.state import reset_environments

    params = env.training_env_params(SCENARIO, CONFIG.controller)
    options = dataclasses.replace(CONFIG.ppo, noise_hold=3, value_norm=True, anchor_coef=1.0,
                                  perception=(PerceptionConfig(delay=1),))
    key = jax.random.PRNGKey(7)
    compiled = ppo_state.init_runner(key, params, options, CONFIG.policy)
    envs = reset_environments(jax.random.split(key, 4)[1], params, options.num_envs)
    eager = ppo_state._init(key, envs, params, options, CONFIG.policy)  # not jitted
    assert jax.tree.structure(compiled) == jax.tree.structure(eager)
    for a, b in zip(jax.tree.leaves(compiled), jax.tree.leaves(eager), strict=True):
        assert a.dtype == b.dtype and a.weak_type == b.weak_type
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
