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
from pathlib import Path

import numpy as np
import pytest
from conftest import make_scenario

from jcbf import paper as ex
from jcbf.baselines import orca
from jcbf.cli import experiments as excli
from jcbf.common.errors import InputError
from jcbf.config import PolicyConfig, PPOConfig, TrainConfig
from jcbf.plot import plot_agent_trace, plot_metric_bars
from jcbf.rollout.causes import CAUSES
from jcbf.rollout.records import load_rollout, validate_record
from jcbf.scenarios import get_scenario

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
    with pytest.raises(InputError, match=r"^run: .*ppo\.num_envs") as info:
        ex.train_or_load(other, SCENARIO, run_dir, progress=False)
    assert info.value.field == "run"  # the experiment scripts' CLI names it --run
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
    assert ex.CPU_SCALE.max_steps is None and len(ex.CPU_SCALE.train_seeds) >= 3
    scale = excli.resolve_scale(parser.parse_args(["--train-seeds", "4, 2", "--curve-every",
                                                   "5"]))
    assert scale.train_seeds == (4, 2) and scale.curve_every == 5
    for argv, flag in ((["--updates", "0"], "--updates"), (["--seeds", "-1"], "--seeds"),
                       (["--grid", "2", "0"], "--grid"), (["--max-steps", "0"], "--max-steps"),
                       (["--train-seeds", "-1"], "--train-seeds"),
                       (["--train-seeds", "0,x"], "--train-seeds"),
                       (["--train-seeds", "1,1"], "--train-seeds: seeds repeat"),
                       (["--curve-every", "0"], "--curve-every")):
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


def test_search_and_test_seed_ranges_never_overlap():
    search, test = ex.split_seeds(20)
    assert search == list(range(1000, 1020)) and test == list(range(20))
    assert not set(search) & set(test)
    with pytest.raises(InputError, match="^test_seeds 990..1009 overlap the search seeds"):
        ex.split_seeds(20, test_first=990)
    ex.check_disjoint([5, 6], [7])
    with pytest.raises(InputError, match=r"\(e\.g\. 6\)"):
        ex.check_disjoint([5, 6], [6, 7])
    # Every experiment's defaults are disjoint too, on the flags' default values.
    parser = excli.ExperimentParser()
    excli.add_scale_arguments(parser, default_out="out", grid=True)
    args = parser.parse_args([])
    search, test = excli.split_seeds(args, excli.resolve_scale(args))
    assert len(search) == len(test) == 20 and not set(search) & set(test)


def test_time_to_quality_on_a_hand_made_curve():
    curve = [{"update": 10, "env_steps": 100, "minutes": 1.0, "episode_success": 0.5,
              "deep_collisions": 0.0},
             # reaches 0.9 but collides: does not count
             {"update": 20, "env_steps": 200, "minutes": 2.0, "episode_success": 0.95,
              "deep_collisions": 0.5},
             {"update": 30, "env_steps": 300, "minutes": 3.5, "episode_success": 0.9,
              "deep_collisions": 0.05}]
    hit = ex.learned.time_to_quality(curve)
    assert hit == {"reached": True, "threshold": 0.9, "update": 30, "env_steps": 300,
                   "minutes": 3.5}
    miss = ex.learned.time_to_quality(curve[:2])
    assert miss["reached"] is False and miss["best_update"] == 20
    assert miss["best_episode_success"] == 0.95
    text = ex.format_time_to_quality([hit, miss])
    assert text == "1/2 seeds: 3.5 min (others' best 0.95)"
    assert ex.format_time_to_quality([miss]) == "0/1 seeds (best 0.95)"


def test_across_seeds_is_the_spread_of_per_seed_means():
    def fake(values):
        return ex.Evaluation(method="online", policy="online", seeds=(0, 1),
                             metrics={"spl": np.asarray(values)}, trajectories=None,
                             env_params=None)
    stats = ex.across_seeds([fake([0.2, 0.4]), fake([0.6, 0.6]), fake([1.0, 0.8])])
    # per-seed means 0.3, 0.6, 0.9: mean 0.6, sample std 0.3
    assert stats["spl"]["per_seed"] == pytest.approx([0.3, 0.6, 0.9])
    assert stats["spl"]["mean"] == pytest.approx(0.6)
    assert stats["spl"]["std"] == pytest.approx(0.3)
    assert ex.across_seeds([fake([0.2, 0.4])])["spl"]["std"] == 0.0


def test_claim_verdict():
    assert ex.claim_verdict(0.95, 0.0, 0.1) == "holds"
    assert ex.claim_verdict(0.95, 0.0, None) == "holds"  # no collision-free fixed CBF
    assert ex.claim_verdict(0.95, 0.5, 0.1) == "does not hold here"  # online collides
    assert ex.claim_verdict(0.5, 0.0, 0.1) == "partly"
    assert ex.claim_verdict(0.05, 0.0, 0.1) == "does not hold here"
    assert ex.claim_verdict(1.0, 0.0, 0.8).startswith("not tested")


def test_curve_checkpoints_keep_every_curve_point():
    config = ex.learned.curve_checkpoints(dataclasses.replace(CONFIG, updates=25), 10)
    assert (config.checkpoint_every, config.keep_checkpoints) == (10, 3)  # 10, 20, 25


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


# End to end (~50 s cold): `make test-slow`. test_box_singularity_script stays the
# scripts' fast smoke; the library pieces are unit-tested above.
@pytest.mark.slow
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
    assert [r[0] for r in rows] == ["online CBF (mean action)", "online CBF (sampled actions)",
                                    "fixed CBF at the trace's minimum",
                                    "fixed CBF at the trace's maximum"]
    # method, spread, CBF parameters, the metrics, time to quality, failure causes.
    metrics = len(ex.FAIR_METRICS)
    assert all(len(r) == 5 + metrics for r in rows)
    assert all("±" in c for r in rows for c in r[3:3 + metrics])
    named = {c.replace("_", " ") for c in CAUSES if c != "reached"}
    for row in rows:
        assert row[-1] == "-" or all(part.rsplit(" ", 1)[0] in named
                                     for part in row[-1].split(", ")), row[-1]
    assert config["search_seeds"] == [1000, 1001]
    learned = results["online"]
    assert learned["train_seeds"] == [CONFIG.seed]
    (seed_entry,) = learned["per_seed"]
    # The curve evaluates every kept checkpoint (updates 2) on the search seeds.
    assert [p["update"] for p in seed_entry["learning_curve"]] == [2]
    assert seed_entry["test"]["mean_action"]["seeds"] == [0, 1]
    # One training seed: the across-seed mean is that seed's test mean, std 0.
    per_ep = seed_entry["test"]["mean_action"]["per_episode"]["spl"]
    assert learned["mean_action"]["spl"]["mean"] == pytest.approx(np.mean(per_ep))
    assert learned["mean_action"]["spl"]["std"] == 0.0
    _png(out / "curves.png")


def _check_fair_results(results: dict, fixed_methods: set[str]) -> None:
    """The fair experiments' results.json: both rankings searched on the search seeds,
    tested on the disjoint test seeds; the learned row per training seed."""
    assert results["search_seeds"] == [1000, 1001] and results["test_seeds"] == [0, 1]
    assert set(results["fixed"]["rankings"]) == {"best_fixed", "best_fixed_success"}
    assert results["fixed"]["search_seeds"] == [1000, 1001]
    for method in fixed_methods:
        entry = results["methods"][method]
        assert entry["seeds"] == [0, 1]
        assert entry["cbf_params"] == pytest.approx(
            results["fixed"]["rankings"][method]["cbf_params"])
    (seed_entry,) = results["online"]["per_seed"]
    assert seed_entry["test"]["mean_action"]["seeds"] == [0, 1]
    assert seed_entry["test"]["sampled"]["seeds"] == [0, 1]
    assert seed_entry["time_to_quality"]["threshold"] == ex.QUALITY


# End to end (minutes with a cold compile cache): `make test-slow`. The fast suite keeps
# test_poc_script as the scripts' smoke and unit-tests the library pieces above.
@pytest.mark.slow
def test_feasibility_script(run_dir, tmp_path):
    out = tmp_path / "feasibility"
    # One scenario keeps the test fast; `make experiments` runs them all.
    assert _script("feasibility").main(["--quick", "--run", str(run_dir), "--scenarios",
                                        "singularity", "--out", str(out)]) == 0
    config = _json(out / "config.json")
    assert config["scenarios"] == ["singularity"]
    assert config["search_seeds"] == [1000, 1001] and config["test_seeds"] == [0, 1]
    sdir = out / "singularity"
    sweep_json = _json(sdir / "search" / "sweep.json")
    assert sweep_json["grid"] == [2, 2] and len(sweep_json["results"]) == 4
    assert sweep_json["search_seeds"] == [1000, 1001] and sweep_json["test_seeds"] == [0, 1]
    assert sweep_json["max_steps"] == 20 and sweep_json["rank"] == "collision-free"
    results = _json(sdir / "results.json")
    tested = {m for m, r in results["fixed"]["rankings"].items() if r["index"] is not None}
    _check_fair_results(results, tested)
    assert sweep_json["best_by_rank"]["success"] == \
        results["fixed"]["rankings"]["best_fixed_success"]["index"]
    assert results["verdict"]
    assert _json(sdir / "online" / "eval.json")["policy"] == "online"
    for method in tested:
        _check_eval_folder(sdir / method, method, [0, 1])
    for name in ("search/heatmap", "online", "curves"):
        _png(sdir / f"{name}.png")
    rows = _table_rows((out / "summary.md").read_text())
    assert [r[0] for r in rows][:2] == ["online CBF (mean action)",
                                        "online CBF (sampled actions)"]
    # Two learned rows, the two fixed rankings' rows, and ORCA's where pyrvo is installed;
    # each: method, spread, CBF parameters, the metrics, time to quality, failure causes.
    assert len(rows) == 4 + orca.available()
    assert (rows[-1][0] == "ORCA (searched)") == orca.available()
    assert all(len(r) == 5 + len(ex.FAIR_METRICS) for r in rows)


# End to end (minutes with a cold compile cache): `make test-slow`. The fast suite keeps
# test_poc_script as the scripts' smoke and unit-tests the library pieces above.
@pytest.mark.slow
def test_generalization_script(run_dir, tmp_path):
    out = tmp_path / "generalization"
    assert _script("generalization").main(["--quick", "--run", str(run_dir),
                                           "--out", str(out)]) == 0
    config = _json(out / "config.json")
    assert config["search_seeds"] == [1000, 1001] and config["test_seeds"] == [0, 1]
    results = _json(out / "results.json")
    tested = {m for m, r in results["fixed"]["rankings"].items() if r["index"] is not None}
    _check_fair_results(results, tested)
    assert set(results["methods"]) == tested | {"random"} | ({"orca"} if orca.available()
                                                            else set())
    search = _json(out / "search" / "sweep.json")
    assert search["seeds"] == [1000, 1001] and search["test_seeds"] == [0, 1]
    assert _json(out / "random" / "eval.json")["policy"] == "random"
    for method in ("online", "random", *tested):
        _check_eval_folder(out / method, method, [0, 1])
    for name in ("bars", "online", "curves", "search/heatmap"):
        _png(out / f"{name}.png")
    # The episode spread of the online CBF pools its test episodes.
    per_ep = results["online"]["per_seed"][0]["test"]["mean_action"]["per_episode"]["spl"]
    assert results["episode_spread"]["online"]["spl"]["std"] == pytest.approx(np.std(per_ep))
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
    ("generalization", ["--search-first-seed", "1"], "overlap the search seeds"),
    ("feasibility", ["--test-first-seed", "999"], "overlap the search seeds"),
    ("poc", ["--train-seeds", "0,0"], "--train-seeds: seeds repeat"),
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
    """What `make experiments` does, at --quick scale: every script whose summary the
    overall summary gathers (ex.EXPERIMENTS) runs, the training ones training their own
    runs, and none is left out of it."""
    flags = {"poc": ["--quick", "--no-progress"], "feasibility": ["--quick", "--no-progress"],
             "generalization": ["--quick", "--no-progress"],
             "box_singularity": ["--angles", "0,22.5", "--grid", "2", "2"],
             # The runs the two scripts above trained, as make experiments' defaults do.
             "robustness": ["--quick", "--online", "narrow_passage="
                            f"{tmp_path / 'feasibility' / 'narrow_passage' / 'run'}",
                            "--online", f"generalization={tmp_path / 'generalization' / 'run'}"]}
    assert set(flags) == set(ex.EXPERIMENTS)
    for name in ex.EXPERIMENTS:
        assert _script(name).main([*flags[name], "--out", str(tmp_path / name)]) == 0
    assert _script("summary").main(["--results", str(tmp_path)]) == 0
    text = (tmp_path / "summary.md").read_text()
    assert "Not run" not in text
    config = _json(tmp_path / "feasibility" / "cross" / "run" / "seed0" / "config.json")
    assert config["scenario"] == "cross"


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


def test_box_singularity_script(tmp_path, capsys):
    """Exactly on an axis the lone agent's QP is mirror-symmetric, so it stalls for every
    fixed CBF; off the axes the symmetry is broken and it gets round (with or without
    the box bound)."""
    out = tmp_path / "box"
    assert _script("box_singularity").main(["--angles", "0,22.5", "--grid", "2", "2",
                                            "--out", str(out)]) == 0
    rows = {r["angle_deg"]: r for r in _json(out / "results.json")["rows"]}
    assert rows[0.0]["success_share"] == 0.0 and rows[0.0]["no_box_success_share"] == 0.0
    assert rows[0.0]["middle_max_line_distance_m"] < 1e-6
    assert rows[22.5]["success_share"] > 0.0 and rows[22.5]["middle_success"]
    assert rows[22.5]["middle_max_line_distance_m"] > 0.3  # it went round the 0.5 m disk
    assert "| 22.5 |" in (out / "table.md").read_text()
    assert _script("box_singularity").main(["--angles", "x", "--out", str(out)]) == 2
    assert "--angles" in capsys.readouterr().err


# End to end (minutes with a cold compile cache): `make test-slow`. The fast suite keeps
# test_poc_script as the scripts' smoke and unit-tests the library pieces above.
@pytest.mark.slow
def test_robustness_script(run_dir, tmp_path):
    out = tmp_path / "robustness"
    robustness = _script("robustness")
    assert robustness.main(["--quick", "--scenarios", "poc", "--online", f"poc={run_dir}",
                            "--out", str(out)]) == 0
    results = _json(out / "results.json")
    assert results["test_seeds"] == [0, 1] and results["search_seeds"] == [1000, 1001]
    methods = results["scenarios"]["poc"]
    assert set(methods) == {"online", "best_fixed", "reciprocal"}
    levels = methods["online"]["levels"]
    assert len(levels) == len(robustness.LEVELS) == len(results["levels"])
    # Perfect sensing through the perception path is the plain evaluation of the policy
    # (jcbf.paper.evaluate_online: no perception at all), episode by episode.
    policy = ex.load_run(run_dir)
    plain = ex.evaluate_online(policy, get_scenario("poc"), [0, 1], max_steps=20)
    for metric in ("episode_success", "deep_collisions", "min_clearance"):
        np.testing.assert_allclose(levels[0][metric]["per_episode"],
                                   plain.metrics[metric], rtol=1e-6, atol=1e-6)
    _png(out / "poc.png")
    assert "| perfect |" in (out / "table.md").read_text()


def test_transfer_summary_and_goal_by_hand():
    """experiments/transfer.py's table: learned rows across training seeds (of per-seed
    means), fixed rows across layouts, and the goal read at the largest N."""
    transfer = _script("transfer")
    metrics = transfer.METRICS
    one = lambda reach, safe: {k: [0.0, 0.0] for k in metrics} | {
        "reach_rate": reach, "safety_rate": safe}
    results = {"sizes": [8, 64], "methods": {
        "fixed": {"episodes": {8: one([1.0, 0.8], [1.0, 1.0]), 64: one([0.9, 0.7], [1.0, 0.96])}},
        "online": {"per_seed": [{8: one([1.0, 1.0], [1.0, 1.0]), 64: one([1.0, 1.0], [1.0, 1.0])},
                                {8: one([0.5, 0.5], [1.0, 1.0]), 64: one([0.8, 1.0], [1.0, 1.0])}]},
    }}
    s = transfer.summary(results)
    assert s["fixed"][64]["reach_rate"]["mean"] == pytest.approx(0.8)
    assert s["fixed"][64]["reach_rate"]["std"] == pytest.approx(np.std([0.9, 0.7], ddof=1))
    assert s["online"][8]["reach_rate"]["mean"] == pytest.approx(0.75)  # (1.0 + 0.5) / 2
    assert s["online"][64]["reach_rate"]["std"] == pytest.approx(np.std([1.0, 0.9], ddof=1))
    g = transfer.goal(results, 64)
    # fixed is not safe enough (0.98 < 0.99), online is safe with reach 0.95 >= 0.9.
    assert g["best"] == "online" and g["met"]
    assert "| online | 64 |" in transfer.table(results | {"goal": g})
    # A row kept from a file written before a metric existed (--keep-rows on
    # docs/transfer/results.json) is summarised on what it holds, not refused.
    older = {k: v for k, v in one([1.0, 1.0], [1.0, 1.0]).items() if k != "unchecked_rate"}
    results["methods"]["older"] = {"episodes": {8: older, 64: older}}
    s = transfer.summary(results)
    assert "unchecked_rate" not in s["older"][64] and "unchecked_rate" in s["fixed"][64]
    assert s["older"][64]["safety_rate"]["mean"] == 1.0
    assert "| older | 64 |" in transfer.table(results | {"goal": transfer.goal(results, 64)})


@pytest.mark.slow
def test_transfer_script_quick(tmp_path):
    out = tmp_path / "transfer"
    script = _script("transfer")
    assert script.main(["--quick", "--out", str(out), "--neighbour-models",
                        "velocity,reciprocal"]) == 0
    data = json.loads((out / "results.json").read_text())
    assert set(data["methods"]) == {
        "best fixed (velocity)", "best fixed (reciprocal)", "online (sum)", "online (mean)",
        "online (sum, reciprocal)", "online (mean, reciprocal)"}
    assert (out / "transfer.png").stat().st_size > 0
    # The reciprocal rows are pairwise safe whatever the weights (docs/safety.md): a
    # policy of two updates keeps every agent clear at every size.
    for name in ("online (sum, reciprocal)", "online (mean, reciprocal)"):
        for per in data["methods"][name]["per_seed"]:
            assert all(min(m["safety_rate"]) == 1.0 for m in per.values()), name
    # --keep-rows keeps the file's rows, searches nothing and reuses the runs.
    assert script.main(["--quick", "--out", str(out), "--keep-rows", "--aggregations",
                        "mean", "--neighbour-models", "reciprocal"]) == 0
    again = json.loads((out / "results.json").read_text())
    assert set(again["methods"]) == set(data["methods"])
    for name in ("best fixed (reciprocal)", "online (sum)"):
        assert again["methods"][name] == data["methods"][name], name
    # the same episodes from the loaded run (its description says loaded, not trained)
    assert (again["methods"]["online (mean, reciprocal)"]["per_seed"]
            == data["methods"]["online (mean, reciprocal)"]["per_seed"])
    # --runs: a run folder given as it is plays the episodes its own row played (the
    # controller, reciprocal rows included, comes from the run's config).
    run = str(out / "runs" / "mean_reciprocal" / "seed0")
    assert script.main(["--quick", "--out", str(out), "--keep-rows", "--neighbour-models",
                        "", "--runs", f"given={run}", "--runs", f"given={run}"]) == 0
    given = json.loads((out / "results.json").read_text())["methods"]
    assert given["given"]["per_seed"] == 2 * data["methods"]["online (mean, reciprocal)"][
        "per_seed"]
    assert given["given"]["runs"][0]["train_config"]["controller"]["neighbour_model"] == (
        "reciprocal")


def test_apg_vs_ppo_reaching_by_hand():
    script = _script("apg_vs_ppo")
    point = lambda u, minutes, success, speed: {
        "update": u, "env_steps": 8192 * u, "minutes": minutes, "success": success,
        "pct_speed": speed, "episode_success": success, "spl": 0.0, "deep_collisions": 0.0}
    a = [point(5, 1.0, 0.5, 0.6), point(10, 2.0, 0.9, 0.7)]
    b = [point(5, 1.2, 0.7, 0.8), point(10, 2.2, 0.9, 0.9)]
    mean = script.mean_curve([a, b])
    assert mean[0]["minutes"] == pytest.approx(1.1) and mean[1]["success"] == pytest.approx(0.9)
    # both thresholds must be met at once: update 5 has the speed but not the success
    assert script.first_reaching(mean, 0.8, 0.7)["update"] == 10
    assert script.first_reaching(mean, 0.95, 0.0) is None


@pytest.mark.slow
def test_apg_vs_ppo_script_quick(tmp_path):
    out = tmp_path / "apg"
    assert _script("apg_vs_ppo").main(["--quick", "--scenarios", "poc", "--out",
                                       str(out)]) == 0
    data = json.loads((out / "results.json").read_text())
    assert set(data["scenarios"]["poc"]["algos"]) == {"ppo", "apg"}
    assert [g["horizon"] for g in data["gradient_norms"]] == [2, 4]


def test_stability_variants_change_only_their_levers():
    """Each ppo_stability variant changes jcbf.train's defaults in its own fields only, and
    a + combination applies all of its parts."""
    stability = _script("ppo_stability")
    base = stability.base_config("narrow_passage", 0, 40, 5)

    def changed(config):
        return sorted(f"{part}.{f.name}" for part in ("ppo", "controller", "policy")
                      for f in dataclasses.fields(getattr(base, part))
                      if getattr(getattr(base, part), f.name)
                      != getattr(getattr(config, part), f.name))

    expected = {"base": [], "gamma999": ["ppo.gamma"], "bonus": ["controller.completion_bonus"],
                "unfinished": ["controller.unfinished_cost"],
                "critic": ["ppo.clip_value", "ppo.critic_max_grad_norm", "ppo.value_norm"],
                "hold10": ["ppo.noise_hold"], "std_low": ["policy.init_log_std"],
                "prio": ["controller.draw_priorities", "policy.priority_input"],
                "guard": ["ppo.lr_decay_updates", "ppo.target_kl"],
                "target": ["policy.outputs"], "apg": [],
                "target2": ["policy.outputs", "policy.target_max"],
                "target4": ["policy.outputs", "policy.target_max"],
                "fade1": ["controller.target_fade"], "fade05": ["controller.target_fade"],
                "reciprocal": ["controller.neighbour_model"], "gamma995": ["ppo.gamma"],
                "hold50": ["ppo.noise_hold"], "hold500": ["ppo.noise_hold"],
                "anneal": ["ppo.std_decay_updates"], "warmup": ["ppo.warmup"],
                "horizon120": [], "sync120": ["ppo.sync_clocks"],
                "penalty50": ["controller.collision_penalty"], "apg_lr1e4": [], "apg_gamma999": [],
                "anchor": ["ppo.anchor_coef"], "anchor10": ["ppo.anchor_coef"],
                "rollback": ["ppo.rollback_margin"], "es": [], "es_sigma02": [],
                "es_geodesic": [], "es_lr3e3": [], "es_grid64": []}
    assert set(expected) | {"share", "prio_share50"} == set(stability.VARIANTS)
    for name, fields in expected.items():
        assert changed(stability.variant(name)[1](base)) == fields, name
    assert stability.variant("apg")[1](base).algo == "apg"
    assert stability.variant("target4+fade05")[1](base).controller.target_fade == 0.5
    slow = stability.variant("apg_lr1e4")[1](base)
    assert (slow.algo, slow.apg.learning_rate) == ("apg", 1e-4)
    assert dataclasses.replace(slow.apg, learning_rate=base.apg.learning_rate) == base.apg
    long = stability.variant("apg_lr1e4+apg_gamma999")[1](base)
    assert (long.algo, long.apg.learning_rate, long.apg.gamma) == ("apg", 1e-4, 0.999)
    # The shares need APG and reciprocal rows: alone on PPO they are refused, joined
    # after them they add their output.
    with pytest.raises(InputError, match="apg"):
        stability.variant("share")[1](stability.variant("reciprocal")[1](base))
    heads = stability.variant("apg+reciprocal+share+target")[1](base)
    assert heads.algo == "apg" and heads.policy.outputs == ("gains", "share", "target")
    assert changed(heads) == ["controller.neighbour_model", "policy.outputs"]
    # The priority order of the shares needs the shares and the priorities before it.
    with pytest.raises(InputError, match="share_priority_gain"):
        stability.variant("prio_share50")[1](base)
    ordered = stability.variant("es+reciprocal+prio+share+prio_share50")[1](base)
    assert changed(ordered) == ["controller.draw_priorities", "controller.neighbour_model",
                                "policy.outputs", "policy.priority_input",
                                "policy.share_priority_gain"]
    assert ordered.policy.share_priority_gain == 50.0
    from_file = stability.base_config("layouts/x.json", 0, 40, 5)
    assert (from_file.scenario, from_file.scenario_file) == (None, "layouts/x.json")
    combined = stability.variant("unfinished+hold10")[1](base)
    assert changed(combined) == ["controller.unfinished_cost", "ppo.noise_hold"]
    assert stability.variant("guard")[1](base).ppo.lr_decay_updates == base.updates
    assert stability.variant("horizon120")[1](base).train_max_steps == 120
    es = stability.variant("es")[1](base)
    assert (es.algo, es.es.learning_rate) == ("es", 3e-4)
    wide = stability.variant("es+es_sigma02")[1](base)
    assert (wide.algo, wide.es.sigma, wide.es.learning_rate) == ("es", 0.02, 3e-4)
    around = stability.variant("es+es_geodesic")[1](base).es
    assert (around.distance, around.sigma) == ("geodesic", base.es.sigma)
    fast = stability.variant("es+es_lr3e3")[1](base).es
    assert (fast.learning_rate, fast.sigma) == (3e-3, base.es.sigma)
    # The anchor options need the loop's selection on the 20 search seeds.
    kept = stability.variant("anchor+rollback")[1](base)
    assert (kept.select_episodes, kept.ppo.anchor_coef, kept.ppo.rollback_margin) == (
        20, 1.0, 0.1)
    annealed = stability.variant("anneal")[1](base).ppo
    assert (annealed.std_decay_updates, annealed.final_log_std) == (base.updates, -2.5)


@pytest.mark.parametrize("script, argv, message", [
    ("ppo_stability", ["ablation", "--variants", "base+nope"], "--variants unknown variant"),
    ("ppo_stability", ["check", "--curve-every", "0"], "--curve-every"),
    ("ppo_stability", ["ablation", "--init-from-variant", "nope"], "--init-from-variant"),
    ("ppo_stability", ["ablation", "--init-updates", "0"], "--init-updates"),
    ("ppo_stability", ["ablation", "--init-updates", "40,x"], "--init-updates"),
    ("ppo_stability", ["ablation", "--init-checkpoint", "first"], "--init-checkpoint"),
    ("ppo_stability", ["ablation", "--init-from-variant", "es@nope"], "--init-from-variant"),
    ("ppo_stability", ["fragility", "--step", "15"], "fragility needs --run"),
    ("transfer", ["--runs", "no-folder"], "--runs"),
    ("transfer", ["--runs", "name="], "--runs"),
    ("transfer", ["--runs", "x=/no/such/run"], "--runs"),
    ("basins", ["--points", "1"], "--points"),
    ("basins", ["--scenarios", "nope"], "unknown scenario"),
    ("orca_baseline", ["--sizes", "8,16", "--scale-seeds", "1"], "--scale-seeds"),
    ("share_safety", ["--nets", "0"], "--nets"),
    ("share_safety", ["--scenarios", "poc,circle(agents=8,seed=0)"], "missing key 'radius'"),
    ("priority_shares", ["--zetas", "0,1"], "--zetas"),
    ("priority_shares", ["--sharpness", "-1"], "--sharpness"),
    ("priority_shares", ["--zetas", "1,x"], "--zetas"),
    ("priority_shares", ["--scenarios", "nope"], "unknown scenario"),
])
def test_failure_and_stability_scripts_refuse_bad_input(script, argv, message, tmp_path,
                                                         capsys):
    out = tmp_path / "out"
    assert _script(script).main([*argv, "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: ") and message in err and len(err.splitlines()) == 1
    assert not out.exists()


@pytest.mark.slow
def test_failure_and_stability_scripts_run_at_quick_scale(tmp_path):
    """The issue 24 and 25 scripts end to end at --quick scale."""
    stability = _script("ppo_stability")
    assert stability.main(["check", "--quick", "--out", str(tmp_path / "s")]) == 0
    assert stability.main(["ablation", "--quick", "--variants", "base,prio",
                           "--out", str(tmp_path / "s")]) == 0
    assert (tmp_path / "s" / "ablation.md").exists() and (tmp_path / "s" / "check.png").exists()
    # Every agent of every test episode ends with exactly one cause (4 agents).
    saved = _json(tmp_path / "s" / "ablation.json")
    for row in saved["scenarios"]["narrow_passage"].values():
        for which in ("best", "last"):
            causes = row["seeds"][0]["test"][which]["causes"]
            assert sum(causes.values()) == 4 * len(saved["test_seeds"])
    assert _script("priority_shares").main(["--quick", "--scenarios", "narrow_passage",
                                            "--out", str(tmp_path / "p")]) == 0
    saved = json.loads((tmp_path / "p" / "results.json").read_text())
    assert set(saved["scenarios"]["narrow_passage"]) == {"0", "50"}
    # A fine-tuned row starts from the base run's best checkpoint on the search seeds.
    assert stability.main(["ablation", "--quick", "--variants", "guard", "--init-from-variant",
                           "base", "--out", str(tmp_path / "s")]) == 0
    row = _json(tmp_path / "s" / "ablation.json")["scenarios"]["narrow_passage"]["guard@base"]
    init = row["seeds"][0]["init"]
    assert init["run"].endswith("base/seed0") and init["update"] in (1, 2)
    tuned = _json(Path(row["seeds"][0]["run"]) / "config.json")
    assert (tuned["init_from"], tuned["init_step"]) == (init["run"], init["update"])
    # The fragility probe on that base run: unperturbed, its checkpoint scores what the
    # ablation's curve measured for it on the same search seeds.
    assert stability.main(["fragility", "--quick", "--run", init["run"], "--step", "1",
                           "--compare-step", "2", "--out", str(tmp_path / "f")]) == 0
    probe = _json(tmp_path / "f" / "fragility.json")
    base_curve = _json(tmp_path / "s" / "ablation.json")["scenarios"]["narrow_passage"][
        "guard@base"]["seeds"][0]["init"]["curve"]
    point = next(p for p in base_curve if p["update"] == 1)  # quick: every update
    assert probe["unperturbed"]["episode_success"] == point["episode_success"]
    assert len(probe["perturbed"]) == 1 and probe["moved_to"]["step"] == 2
    assert probe["moved_to"]["relative_rms_move_median"] > 0
    assert _script("basins").main(["--quick", "--scenarios", "ordering_passage",
                                   "--out", str(tmp_path / "b")]) == 0
    assert _script("ordering").main(["--quick", "--scenarios", "ordering_passage",
                                     "--out", str(tmp_path / "o")]) == 0
    pytest.importorskip("pyrvo")
    assert _script("orca_baseline").main(["--quick", "--scenarios", "cross",
                                          "--out", str(tmp_path / "r")]) == 0


def test_sensing_margin_choice_by_hand():
    """The fixed CBF's margin: no collision deeper than 1 mm on the search seeds, then
    the highest episode success, the smallest margin on ties; None if all collide."""
    choose = _script("sensing").choose_margin
    score = lambda success, deep: {"episode_success": success, "deep_collisions": deep}
    assert choose([score(0.9, 2.0), score(0.5, 0.0), score(0.7, 0.0), score(0.7, 0.0)]) == 2
    assert choose([score(0.9, 1.0), score(0.8, 0.5)]) is None
    assert choose([score(0.0, 0.0), score(0.0, 0.0)]) == 0


@pytest.mark.slow
def test_sensing_script_quick(tmp_path):
    """experiments/sensing.py --quick on a two-update run trained under noisy sensing with
    a learned margin: both rows, the margin search, one table."""
    import dataclasses as dc

    from jcbf.config import PerceptionConfig
    config = dc.replace(CONFIG, ppo=dc.replace(CONFIG.ppo, perception=(
        PerceptionConfig(position_noise=0.01, delay=2),)), policy=dc.replace(
        CONFIG.policy, outputs=("gains", "margin")))
    ex.train_or_load(config, SCENARIO, tmp_path / "runs" / "seed0", progress=False)
    assert _script("sensing").main(["--runs", str(tmp_path / "runs"), "--scenario", "poc",
                                    "--quick", "--out", str(tmp_path / "out")]) == 0
    results = _json(tmp_path / "out" / "results.json")
    assert results["online"]["policy_outputs"] == ["gains", "margin"]
    assert len(results["fixed"]["margin_search"]) == 6
    assert len(results["online_floor"]["margin_search"]) == 6
    table = (tmp_path / "out" / "table.md").read_text()
    assert "ratio deployed / perfect" in table
    if orca.available():  # ORCA's row, its agents acting on their sensed views
        assert len(results["orca"]["margin_search"]) == 6
        assert results["orca"]["orca_config"]["time_horizon"] > 0
        assert "ORCA (time horizon" in table


def test_chained_source_trains_the_deeper_run_first_and_sums_its_minutes(monkeypatch,
                                                                          tmp_path):
    """--init-from-variant X@Y: Y's run is trained first with the second count, X from Y's
    best checkpoint with the first, in X@Y's row folder; X's minutes and env-steps count
    Y's whole run too (hand values; training and evaluation replaced by stand-ins)."""
    stability = _script("ppo_stability")
    trained = []

    class Policy:
        def __init__(self, config, run_dir):
            self.config, self.run_dir = config, run_dir

    def fake_train(config, scenario, run_dir):
        trained.append((str(run_dir), config.updates, config.init_from, config.init_step))
        return Policy(config, run_dir)

    def fake_evaluate(policy, scenario, search, test, max_steps):
        # Y (20 updates): best at 10 of 2 minutes; X (40): best at 40 of 3 minutes.
        n = policy.config.updates
        curve = [{"update": u, "minutes": u / 10 if n == 20 else u * 3 / n,
                  "env_steps": 100 * u, "episode_success": 0.5} for u in (10, 20, 30, 40)
                 if u <= n]
        return curve, curve[0] if n == 20 else curve[-1], {}

    monkeypatch.setattr(stability, "train_or_load", fake_train)
    monkeypatch.setattr(stability, "_evaluate_run", fake_evaluate)
    got = stability._source_run("es@target4", "narrow_passage", None, "narrow_passage", 1,
                                [40, 20], 10, False, tmp_path, [], [], None)
    deeper = str(tmp_path / "runs" / "narrow_passage" / "target4" / "seed1")
    chained = str(tmp_path / "runs" / "narrow_passage" / "es@target4" / "seed1")
    assert trained == [(deeper, 20, None, "best"), (chained, 40, deeper, 10)]
    assert got["run"] == chained and got["update"] == 40
    assert got["init"]["run"] == deeper and got["init"]["update"] == 10
    assert got["run_minutes"] == 3.0 + 2.0 and got["run_env_steps"] == 4000 + 2000


def test_init_checkpoint_last_starts_from_the_source_last_checkpoint(monkeypatch,
                                                                          tmp_path):
    """from_last (--init-checkpoint last): the source's last checkpoint is the start, with
    its minutes and curve up to it, while a chained source's own source still gives its
    best unless written X@last:Y (hand values; training and evaluation replaced by
    stand-ins whose best is the first point)."""
    stability = _script("ppo_stability")
    trained = []

    class Policy:
        def __init__(self, config, run_dir):
            self.config = config

    def fake_train(config, scenario, run_dir):
        trained.append((config.updates, config.init_step))
        return Policy(config, run_dir)

    def fake_evaluate(policy, scenario, search, test, max_steps):
        n = policy.config.updates
        curve = [{"update": u, "minutes": u / 10, "env_steps": 100 * u,
                  "episode_success": 0.0} for u in range(10, n + 1, 10)]
        return curve, curve[0], {}

    monkeypatch.setattr(stability, "train_or_load", fake_train)
    monkeypatch.setattr(stability, "_evaluate_run", fake_evaluate)
    got = stability._source_run("es@target4", "narrow_passage", None, "narrow_passage", 0,
                                [40, 20], 10, False, tmp_path, [], [], None, from_last=True)
    assert trained == [(20, "best"), (40, 10)]  # es starts from target4's best, 10
    assert got["update"] == 40 and got["minutes"] == 4.0
    assert [p["update"] for p in got["curve"]] == [10, 20, 30, 40]
    assert got["init"]["update"] == 10
    best = stability._source_run("es@target4", "narrow_passage", None, "narrow_passage",
                                 0, [40, 20], 10, False, tmp_path, [], [], None)
    assert best["update"] == 10 and best["minutes"] == 1.0
    # Written X@last:Y, the chained source X starts from Y's last checkpoint (20), in the
    # folder of that name.
    trained.clear()
    chained = stability._source_run("es@last:target4", "narrow_passage", None,
                                    "narrow_passage", 0, [40, 20], 10, False, tmp_path, [],
                                    [], None)
    assert trained == [(20, "best"), (40, 20)] and chained["init"]["update"] == 20
    assert chained["run"] == str(tmp_path / "runs" / "narrow_passage" / "es@last:target4"
                                 / "seed0")


def test_row_folders_stay_within_a_file_name_and_apart():
    """A chained row's folder is its name up to FOLDER_BYTES bytes; past that a shortened
    name that still fits a file name (255 bytes) and differs between names that share
    their first 120 characters."""
    stability = _script("ppo_stability")
    short = "es@target4"
    assert stability.row_folder(short) == short
    long_a = "x" * 150 + "@" + "a" * 150
    long_b = "x" * 150 + "@" + "b" * 150
    folders = {stability.row_folder(long_a), stability.row_folder(long_b)}
    assert len(folders) == 2
    assert all(len(f.encode()) <= 255 and f.startswith("x" * 120) for f in folders)


def test_ablation_rows_count_the_failure_causes_of_their_test_episodes(monkeypatch,
                                                                        tmp_path):
    """The table's causes cell sums the agents of every training seed's test episodes per
    cause, largest first, without `reached` (hand values); a cache written before causes
    were counted keeps its search curve and plays only the two test evaluations again."""
    stability = _script("ppo_stability")
    names = stability.CAUSES
    zeros = {f"cause_{n}": np.zeros(2) for n in names}
    one = {**zeros, "cause_reached": np.array([4, 3]), "cause_trapped": np.array([0, 1])}
    two = {**zeros, "cause_reached": np.array([2, 2]), "cause_trapped": np.array([1, 0]),
           "cause_blocked": np.array([1, 2])}
    assert stability.episode_causes(one) == {**{n: 0 for n in names}, "reached": 7,
                                             "trapped": 1}
    seeds_out = [{"test": {"last": {"causes": stability.episode_causes(m)}}}
                 for m in (one, two)]
    assert stability.causes_cell(seeds_out) == "blocked 3, trapped 2"
    assert stability.causes_cell([
        {"test": {"last": {"causes": stability.episode_causes(
            {**zeros, "cause_reached": np.array([4, 4])})}}}]) == "none"
    assert stability.causes_cell([{"test": {"last": {}}}]) == "n/a"

    class Policy:
        run_dir, step = tmp_path, 20

    curve = [{"update": 10, "episode_success": 1.0, "deep_collisions": 0.0},
             {"update": 20, "episode_success": 0.5, "deep_collisions": 0.0}]
    key = {"search": [1000], "test": [0, 1], "max_steps": None, "step": 20}
    (tmp_path / stability.EVAL_CACHE).write_text(json.dumps(
        {"key": key, "curve": curve, "best": curve[0],
         "tested": {"best": {"update": 10}, "last": {"update": 20}}}))
    played = []

    class Evaluation:
        metrics = {**{m: np.array([1.0, 0.0]) for m in stability.TABLE_METRICS}, **one}

    def no_curve(*args):
        raise AssertionError("the cached search curve was played again")

    monkeypatch.setattr(stability.ex.learned, "learning_curve", no_curve)
    monkeypatch.setattr(stability.ex.learned, "checkpoint_policy",
                        lambda policy, step: played.append(step) or policy)
    monkeypatch.setattr(stability.ex, "evaluate_online", lambda *a: Evaluation())
    got_curve, best, tested = stability._evaluate_run(Policy(), None, [1000], [0, 1], None)
    assert played == [10, 20] and got_curve == curve and best == curve[0]
    assert tested["last"]["causes"]["trapped"] == 1 and tested["best"]["episode_success"] == 0.5
    saved = json.loads((tmp_path / stability.EVAL_CACHE).read_text())
    assert saved["tested"]["last"]["causes"]["reached"] == 7
    stability._evaluate_run(Policy(), None, [1000], [0, 1], None)
    assert played == [10, 20]  # now fully cached
