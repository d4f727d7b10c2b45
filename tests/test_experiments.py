"""jcbf.paper, jcbf.plot.experiments and the paper's experiment scripts
(experiments/poc.py, feasibility.py, generalization.py, summary.py) at --quick scale.

One tiny run is trained once per module (the problem and PPO/policy sizes of
tests/test_train.py, so a full test session compiles its update once) and passed to the
scripts with --run: the GNN policy runs on any number of agents and obstacles.
"""

from __future__ import annotations

import dataclasses
import importlib.util
import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from conftest import make_scenario

from jcbf import paper as ex
from jcbf.cli import experiments as excli
from jcbf.common.errors import InputError
from jcbf.config import PolicyConfig, PPOConfig, TrainConfig
from jcbf.plot import plot_agent_trace, plot_metric_bars
from jcbf.rollout.records import load_rollout, validate_record

REPO = Path(__file__).resolve().parents[1]
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"

SCENARIO = make_scenario([[-0.7, 0.5], [0.7, -0.5]], [[0.7, 0.5], [-0.7, -0.5]],
                         [[0.0, 0.0]], max_steps=5, perturb=0.1)
CONFIG = dataclasses.replace(
    TrainConfig(), scenario=None, scenario_file="tiny.json", updates=2,
    checkpoint_every=2, eval_episodes=0,
    ppo=PPOConfig(num_envs=4, num_steps=8, epochs=2, minibatches=2),
    policy=PolicyConfig(hidden=16))
METHOD_KEYS = {"policy", "cbf_params", "seeds", "metrics", "per_episode"}


def _script(name: str):
    spec = importlib.util.spec_from_file_location(f"experiments_{name}",
                                                  REPO / "experiments" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    path = tmp_path_factory.mktemp("run")
    policy = ex.train_or_load(CONFIG, SCENARIO, path, progress=False)
    assert policy.source == "trained" and policy.step == 2
    return path


def _json(path: Path) -> dict:
    return json.loads(path.read_text(encoding="utf-8"))


def _png(path: Path) -> None:
    assert path.read_bytes()[:8] == PNG_MAGIC, path


def _table_rows(text: str) -> list[list[str]]:
    """Body rows of the Markdown tables in `text` (header and separator dropped)."""
    rows, lines = [], text.splitlines() + [""]
    for line, after in zip(lines, lines[1:], strict=False):
        if line.startswith("|") and not line.startswith("|---") and \
                not after.startswith("|---"):
            rows.append([c.strip() for c in line.strip().strip("|").split(" | ")])
    return rows


def _check_methods(results: dict, methods: set[str], seeds: list[int]) -> None:
    assert set(results["methods"]) == methods
    for name, entry in results["methods"].items():
        assert set(entry) == METHOD_KEYS, name
        assert entry["seeds"] == seeds
        for metric in ("episode_success", "spl", "pct_speed", "collisions", "min_clearance"):
            assert set(entry["metrics"][metric]) == {"mean", "std"}
            assert len(entry["per_episode"][metric]) == len(seeds)


def _check_eval_folder(folder: Path, method: str, seeds: list[int]) -> None:
    result = _json(folder / "eval.json")
    assert result["method"] == method and result["seeds"] == seeds
    for seed in seeds:
        validate_record(load_rollout(folder / f"episode_{seed:03d}.npz"))


# ---------------------------------------------------------------------------------------
# Library pieces
# ---------------------------------------------------------------------------------------


def test_train_or_load_reuses_a_complete_run(run_dir):
    policy = ex.train_or_load(CONFIG, SCENARIO, run_dir, progress=False)
    assert policy.source == "loaded" and policy.step == 2
    assert policy.config == CONFIG and policy.controller == CONFIG.controller
    assert (run_dir / "scenario.json").exists()


def test_train_or_load_refuses_another_config(run_dir):
    other = dataclasses.replace(CONFIG, ppo=dataclasses.replace(CONFIG.ppo, num_envs=8))
    with pytest.raises(InputError, match=r"ppo\.num_envs.*--run"):
        ex.train_or_load(other, SCENARIO, run_dir, progress=False)
    assert ex.config_differences(CONFIG, other) == ["ppo.num_envs"]
    fewer = dataclasses.replace(CONFIG, updates=1)
    with pytest.raises(InputError, match="updates"):
        ex.train_or_load(fewer, SCENARIO, run_dir, progress=False)


def test_load_run_errors(run_dir, tmp_path):
    with pytest.raises(InputError, match="^run: .* is not a folder"):
        ex.load_run(tmp_path / "missing")
    with pytest.raises(InputError, match="^runs_dir: .*not a run folder"):
        ex.load_run(tmp_path, field="runs_dir")
    (tmp_path / "config.json").write_text((run_dir / "config.json").read_text())
    with pytest.raises(InputError, match="no checkpoints/ folder"):
        ex.load_run(tmp_path)


def test_resolve_scale():
    parser = excli.ExperimentParser()
    excli.add_scale_arguments(parser, default_out="out", grid=True)
    assert excli.resolve_scale(parser.parse_args([])) == ex.CPU_SCALE
    assert excli.resolve_scale(parser.parse_args(["--quick"])) == ex.QUICK_SCALE
    scale = excli.resolve_scale(parser.parse_args(["--quick", "--seeds", "5", "--grid", "3",
                                                "4", "--max-steps", "7"]))
    assert scale == dataclasses.replace(ex.QUICK_SCALE, seeds=5, grid=(3, 4), max_steps=7)
    assert ex.CPU_SCALE.seeds == 20 and ex.CPU_SCALE.grid == (10, 10)
    assert ex.CPU_SCALE.max_steps is None
    for argv, flag in ((["--updates", "0"], "--updates"), (["--seeds", "-1"], "--seeds"),
                       (["--grid", "2", "0"], "--grid"), (["--max-steps", "0"], "--max-steps"),
                       (["--seed", "-1"], "--seed")):
        with pytest.raises(InputError, match=flag):
            excli.resolve_scale(parser.parse_args(argv))
    with pytest.raises(InputError, match="invalid int"):
        parser.parse_args(["--seeds", "x"])
    config = ex.train_config("poc", ex.QUICK_SCALE, seed=3)
    assert (config.scenario, config.seed, config.updates) == ("poc", 3, 2)
    assert (config.ppo.num_envs, config.ppo.num_steps, config.eval_episodes) == (4, 8, 0)
    with pytest.raises(InputError, match=r"^minibatches .* must divide num_envs \* num_steps"):
        ex.train_config("poc", dataclasses.replace(ex.QUICK_SCALE, num_envs=1, num_steps=3))


def test_seed_range():
    assert excli.seed_range(1000, 3) == [1000, 1001, 1002]
    with pytest.raises(InputError, match="--test-seeds"):
        excli.seed_range(0, 0, "--test-first-seed", "--test-seeds")
    with pytest.raises(InputError, match="--test-first-seed"):
        excli.seed_range(-1, 2, "--test-first-seed", "--test-seeds")
    with pytest.raises(InputError, match="2\\*\\*32"):
        excli.seed_range(2**32 - 1, 2)


def _record(t=6, n=3):
    rng = np.random.default_rng(0)
    theta = np.concatenate([rng.uniform(0.1, 10, (t, n, 2)), rng.uniform(1, 2, (t, n, 2))],
                           axis=-1)
    reached = np.zeros((t + 1, n), bool)
    reached[4:, 1] = True  # agent 1 reaches at step 4: steps 4, 5 are not its trace
    reached[:, 2] = True  # agent 2 is there from the start: its whole episode counts
    positions = np.cumsum(rng.normal(0, 0.01, (t + 1, n, 2)), axis=0)
    return {"positions": positions, "controls": np.zeros((t, n, 2)), "cbf_params": theta,
            "feasible": np.ones((t, n), bool), "reached": reached,
            "goals": positions[-1], "obstacles": np.array([[5.0, 5.0]]),
            "agent_radii": np.full(n, 0.15), "obstacle_radii": np.array([0.5]),
            **{k: np.float64(v) for k, v in (("dt", 0.05), ("u_max", 0.5), ("sigma", 2.0),
                                             ("xi", 10.0), ("eps", 1.0),
                                             ("goal_tol", 0.1))}}


def test_trace_extremes():
    record = _record()
    theta = record["cbf_params"]
    low, high = ex.trace_extremes(record, 0)
    np.testing.assert_array_equal(low, theta[:, 0].min(axis=0))
    np.testing.assert_array_equal(high, theta[:, 0].max(axis=0))
    low, high = ex.trace_extremes(record, 1)
    np.testing.assert_array_equal(low, theta[:4, 1].min(axis=0))
    np.testing.assert_array_equal(high, theta[:4, 1].max(axis=0))
    low, _ = ex.trace_extremes(record, 2)
    np.testing.assert_array_equal(low, theta[:, 2].min(axis=0))
    for agent in (-1, 3):
        with pytest.raises(InputError, match=r"^agent must be an agent index in \[0, 2\]"):
            ex.trace_extremes(record, agent)


def test_markdown_and_formatting():
    text = ex.markdown_table(["a", "b"], [["1", "x|y"], ["2", "3"]])
    assert text.splitlines() == ["| a | b |", "|---|---|", "| 1 | x\\|y |", "| 2 | 3 |"]
    with pytest.raises(ValueError):
        ex.markdown_table(["a"], [["1", "2"]])
    assert ex.format_mean_std({"mean": 0.12345, "std": 0.0567}) == "0.123 ± 0.057"
    assert ex.format_mean_std({"mean": None, "std": None}) == "n/a"
    assert ex.format_mean_std({}) == "n/a"
    assert ex.format_cbf_params([0.1, 10, 1, 1.5]) == "(0.1, 10, 1, 1.5)"
    assert ex.format_cbf_params(None) == "-"
    summary = {"spl": {"mean": 0.5, "std": 0.1}}
    assert ex.metric_table_rows(summary, ("spl", "pct_speed")) == ["0.5 ± 0.1", "n/a"]
    assert ex.jsonable({"a": np.float32(np.nan), "b": np.arange(2), "c": (np.bool_(True),)}) \
        == {"a": None, "b": [0, 1], "c": [True]}


def test_write_overall_summary(tmp_path):
    (tmp_path / "poc").mkdir()
    (tmp_path / "poc" / "summary.md").write_text("## poc\n\n| a |\n|---|\n| 1 |\n")
    path = ex.write_overall_summary(tmp_path)
    text = path.read_text()
    assert path == tmp_path / "summary.md" and text.startswith("# Experiments")
    assert text.index("## poc") < text.index("## feasibility") < text.index("## generalization")
    assert "Not run" in text and "| 1 |" in text


def test_plots(tmp_path):
    summaries = {m: {"spl": {"mean": v, "std": 0.1}, "pct_speed": {"mean": v / 2, "std": 0.0}}
                 for m, v in (("online", 0.9), ("best_fixed", 0.5), ("random", 0.7))}
    _png(plot_metric_bars(summaries, tmp_path / "bars.png", title="t"))
    with pytest.raises(ValueError, match="has no"):
        plot_metric_bars(summaries, tmp_path / "x.png", ("spl", "success"))
    record = _record()
    low, high = ex.trace_extremes(record, 1)
    _png(plot_agent_trace(record, 1, tmp_path / "trace.png", low, high))


# ---------------------------------------------------------------------------------------
# The scripts (--quick, with the shared tiny run)
# ---------------------------------------------------------------------------------------


def test_poc_script(run_dir, tmp_path, capsys):
    out = tmp_path / "poc"
    assert _script("poc").main(["--quick", "--run", str(run_dir), "--out", str(out)]) == 0
    printed = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert {"online", "fixed_min", "fixed_max", "trace_min", "trace_max"} <= set(printed)
    config = _json(out / "config.json")
    assert config["seeds"] == [0, 1] and config["agent"] == 2
    assert config["scale"]["max_steps"] == 20 and config["run"] == str(run_dir)
    results = _json(out / "results.json")
    _check_methods(results, {"online", "fixed_min", "fixed_max"}, [0, 1])
    low, high = np.array(results["trace_min"]), np.array(results["trace_max"])
    assert np.all(low <= high) and np.all(low >= 0.1 - 1e-6) and np.all(high <= 10 + 1e-5)
    assert results["methods"]["fixed_min"]["cbf_params"] == pytest.approx(low)
    assert results["methods"]["fixed_max"]["cbf_params"] == pytest.approx(high)
    assert results["methods"]["online"]["cbf_params"] is None
    # The fixed-at-min episodes really use the trace's minimum, on the same layouts.
    online = load_rollout(out / "online" / "episode_000.npz")
    fixed = load_rollout(out / "fixed_min" / "episode_000.npz")
    np.testing.assert_allclose(fixed["cbf_params"][0, 0], low, rtol=1e-6)
    np.testing.assert_allclose(fixed["positions"][0], online["positions"][0])
    assert ex.trace_extremes(online, 2)[0] == pytest.approx(low, rel=1e-6)
    for name in ("online", "trace", "fixed_min", "fixed_max"):
        _png(out / f"{name}.png")
    for method in ("online", "fixed_min", "fixed_max"):
        _check_eval_folder(out / method, method, [0, 1])
    rows = _table_rows((out / "summary.md").read_text())
    assert [r[0] for r in rows] == ["online CBF", "fixed CBF at the trace's minimum",
                                    "fixed CBF at the trace's maximum"]
    assert all(len(r) == 2 + len(ex.TABLE_METRICS) for r in rows)
    assert all("±" in c for r in rows for c in r[2:])


# Each script compiles its own grid search and evaluations (about half a minute here), so
# the fast suite runs poc's as the scripts' smoke test; `make test-slow` runs these two.
@pytest.mark.slow
def test_feasibility_script(run_dir, tmp_path):
    out = tmp_path / "feasibility"
    runs = tmp_path / "runs"
    shutil.copytree(run_dir, runs / "narrow_passage")
    # One scenario keeps the test fast; the slow test runs all three.
    assert _script("feasibility").main(["--quick", "--runs-dir", str(runs), "--scenarios",
                                        "narrow_passage", "--out", str(out)]) == 0
    config = _json(out / "config.json")
    assert config["scenarios"] == ["narrow_passage"] and config["seeds"] == [0, 1]
    assert config["runs"] == {"narrow_passage": str(runs / "narrow_passage")}
    sdir = out / "narrow_passage"
    sweep_json = _json(sdir / "sweep.json")
    assert sweep_json["grid"] == [2, 2] and len(sweep_json["results"]) == 4
    assert sweep_json["seeds"] == [0, 1] and sweep_json["max_steps"] == 20
    best = _json(sdir / "best.json")
    results = _json(sdir / "results.json")
    _check_methods(results, {"online", "best_fixed"}, [0, 1])
    assert results["methods"]["best_fixed"]["cbf_params"] == pytest.approx(best["cbf_params"])
    assert results["methods"]["best_fixed"]["metrics"]["spl"]["mean"] == \
        pytest.approx(best["mean"]["spl"])
    assert _json(sdir / "online" / "eval.json")["policy"] == "online"
    _check_eval_folder(sdir / "best_fixed", "best_fixed", [0, 1])
    for name in ("heatmap", "online", "best_fixed"):
        _png(sdir / f"{name}.png")
    validate_record(load_rollout(sdir / "best_rollout.npz"))
    assert set(_json(out / "results.json")["scenarios"]) == {"narrow_passage"}
    rows = _table_rows((out / "summary.md").read_text())
    assert [(r[0], r[1]) for r in rows] == [("narrow_passage", "online CBF"),
                                            ("narrow_passage", "best fixed CBF")]
    assert all(len(r) == 3 + len(ex.TABLE_METRICS) for r in rows)


@pytest.mark.slow
def test_generalization_script(run_dir, tmp_path):
    out = tmp_path / "generalization"
    assert _script("generalization").main(["--quick", "--run", str(run_dir),
                                           "--out", str(out)]) == 0
    config = _json(out / "config.json")
    assert config["search_seeds"] == [1000, 1001] and config["test_seeds"] == [0, 1]
    results = _json(out / "results.json")
    _check_methods(results, {"online", "best_fixed", "random"}, [0, 1])
    search = _json(out / "search" / "sweep.json")
    assert search["seeds"] == [1000, 1001]
    best = _json(out / "search" / "best.json")
    assert results["methods"]["best_fixed"]["cbf_params"] == pytest.approx(best["cbf_params"])
    assert _json(out / "random" / "eval.json")["policy"] == "random"
    for method in ("online", "best_fixed", "random"):
        _check_eval_folder(out / method, method, [0, 1])
    for name in ("bars", "online", "search/heatmap"):
        _png(out / f"{name}.png")
    rows = _table_rows((out / "summary.md").read_text())
    assert [r[0] for r in rows] == ["online CBF", "best fixed CBF", "random CBF"]
    # The summaries of the three experiments concatenate into one file.
    assert _script("summary").main(["--results", str(tmp_path)]) == 0
    text = (tmp_path / "summary.md").read_text()
    assert "## Generalisation" in text and "## poc" in text  # poc not run here


@pytest.mark.parametrize("script, argv, message", [
    ("poc", ["--agent", "4"], "--agent"),
    ("poc", ["--seeds", "0"], "--seeds"),
    ("poc", ["--run", "/nonexistent/run"], "--run: '/nonexistent/run' is not a folder"),
    ("poc", ["--bogus"], "unrecognized arguments"),
    ("feasibility", ["--scenarios", "nope"], "unknown scenario"),
    ("feasibility", ["--grid", "0", "2"], "--grid"),
    ("feasibility", ["--runs-dir", "/nonexistent"], "--runs-dir"),
    ("feasibility", ["--run", "a", "--runs-dir", "b"], "not allowed with"),
    ("generalization", ["--search-first-seed", "1"], "overlap the test seeds"),
    ("generalization", ["--test-seeds", "0"], "--test-seeds"),
    ("generalization", ["--num-envs", "0"], "--num-envs"),
])
def test_scripts_refuse_bad_input(script, argv, message, tmp_path, capsys):
    out = tmp_path / "out"
    assert _script(script).main(["--quick", "--out", str(out), *argv]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: ") and message in err and len(err.splitlines()) == 1
    assert not (out / "results.json").exists()


@pytest.mark.slow
def test_every_script_trains_at_quick_scale(tmp_path):
    """What `make experiments` does, at --quick scale: every script trains its own runs."""
    for name in ("poc", "feasibility", "generalization"):
        assert _script(name).main(["--quick", "--no-progress",
                                   "--out", str(tmp_path / name)]) == 0
    assert _script("summary").main(["--results", str(tmp_path)]) == 0
    text = (tmp_path / "summary.md").read_text()
    rows = _table_rows(text)
    assert len(rows) == 3 + 2 * 3 + 3 and "Not run" not in text
    assert _json(tmp_path / "feasibility" / "cross" / "run" / "config.json")["scenario"] == \
        "cross"


def test_ablation_rows_change_one_field_each():
    """Every ablation row differs from the base config in exactly the field it names."""
    ablation = _script("ablation")
    base = ablation.row_config("poc", "base", 0, 10)
    assert (base.ppo.objective, base.ppo.bootstrap_truncation) == ("team", True)
    assert base.ppo.num_envs * base.ppo.num_steps == 8192
    assert base.controller.collision_penalty == 5.0
    expected = {"individual": ["ppo.objective"], "cut": ["ppo.bootstrap_truncation"],
                "e64": ["ppo.num_envs", "ppo.num_steps"],
                "penalty0": ["controller.collision_penalty"],
                "reciprocal": ["controller.neighbour_model"]}
    for row, fields in expected.items():
        config = ablation.row_config("poc", row, 0, 10)
        changed = [f"{part}.{f.name}" for part in ("ppo", "controller")
                   for f in dataclasses.fields(getattr(base, part))
                   if getattr(getattr(base, part), f.name)
                   != getattr(getattr(config, part), f.name)]
        assert changed == fields, row
        # equal env-steps per update in every row
        assert config.ppo.num_envs * config.ppo.num_steps == 8192


@pytest.mark.parametrize("argv, message", [
    (["--rows", "base,nope"], "unknown row 'nope'"),
    (["--scenarios", "nope"], "unknown scenario"),
    (["--train-seeds", "x"], "--train-seeds"),
    (["--updates", "0"], "--updates"),
])
def test_ablation_refuses_bad_input(argv, message, tmp_path, capsys):
    out = tmp_path / "out"
    assert _script("ablation").main(["--out", str(out), *argv]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: ") and message in err and len(err.splitlines()) == 1
    assert not (out / "results.json").exists()
