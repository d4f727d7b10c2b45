"""Tests of jcbf.sweep (grid-search fixed-CBF baseline) and jcbf.plot.sweep."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import make_scenario

from jcbf import policies, rollout, sweep
from jcbf.cli import sweep as sweep_cli
from jcbf.common.errors import InputError
from jcbf.common.validate import seed_range
from jcbf.config import ControllerConfig
from jcbf.plot import plot_sweep_heatmap
from jcbf.rollout import records
from jcbf.scenarios import write_scenario_file

REPO = Path(__file__).resolve().parents[1]
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"

# DESIGN 2, written out: the metrics every sweep entry reports (plus the rollout extras).
DESIGN_METRICS = {
    "success", "episode_success", "spl", "pct_speed", "collisions", "min_clearance",
    "infeasible_rate", "steps_to_goal",
}

NUM_STEPS = 30
# The canonical test shape (3 agents, 2 obstacles), goals 0.45-0.5 m away with a 0.3 m
# tolerance, so that some episodes end within NUM_STEPS; starts and goals jitter.
TINY = make_scenario(
    starts=[[-0.3, 0.0], [0.3, 0.0], [0.0, 0.9]],
    goals=[[-0.3, 0.45], [0.3, -0.45], [0.0, 1.4]],
    obstacles=[[1.2, 0.2], [-1.3, -0.6]],
    perturb=0.05, max_steps=NUM_STEPS, name="tiny3",
)
CONFIG = ControllerConfig(goal_tol=0.3)
GRID = sweep.parameter_grid((0.1, 10.0), (1.0, 2.0), 2, 2)
SEEDS = (3, 4)

_metrics_jit = jax.jit(rollout.trajectory_metrics)


@pytest.fixture(scope="module")
def result():
    return sweep.run_sweep(TINY, GRID, SEEDS, CONFIG)


# ---------------------------------------------------------------------------------------
# The grid
# ---------------------------------------------------------------------------------------


def test_default_grid_is_the_papers_100_combinations():
    grid = sweep.parameter_grid()
    assert grid.shape == (100, 4)
    zetas, etas = np.unique(grid[:, 0]), np.unique(grid[:, 2])
    assert zetas.size == 10 and etas.size == 10
    # Geometric zeta with endpoints 0.1 and 10, linear eta with endpoints 1 and 2.
    assert zetas[0] == pytest.approx(0.1, rel=1e-12) and zetas[-1] == pytest.approx(10.0)
    np.testing.assert_allclose(zetas[1:] / zetas[:-1], 100 ** (1 / 9), rtol=1e-9)
    assert etas[0] == 1.0 and etas[-1] == 2.0
    np.testing.assert_allclose(np.diff(etas), 1 / 9, rtol=1e-9)
    # zeta_a == zeta_o, eta_a == eta_o.
    np.testing.assert_array_equal(grid[:, 0], grid[:, 1])
    np.testing.assert_array_equal(grid[:, 2], grid[:, 3])
    # Zeta-major order: row iz * 10 + ie is (zetas[iz], etas[ie]).
    for k in (0, 1, 9, 10, 57, 99):
        assert grid[k, 0] == zetas[k // 10] and grid[k, 2] == etas[k % 10], k
    # Every combination once.
    assert len({(z, e) for z, _, e, _ in grid}) == 100


def test_grid_axes_match_grid():
    zetas, etas = sweep.grid_axes((0.5, 8.0), (1.0, 1.5), 3, 2)
    np.testing.assert_allclose(zetas, [0.5, 2.0, 8.0])
    np.testing.assert_allclose(etas, [1.0, 1.5])
    grid = sweep.parameter_grid((0.5, 8.0), (1.0, 1.5), 3, 2)
    np.testing.assert_allclose(grid[:, 0].reshape(3, 2), np.repeat(zetas[:, None], 2, 1))
    np.testing.assert_allclose(grid[:, 2].reshape(3, 2), np.repeat(etas[None], 3, 0))


def test_size_one_axis_needs_lo_equal_hi():
    grid = sweep.parameter_grid((2.0, 2.0), (1.0, 2.0), 1, 3)
    np.testing.assert_allclose(grid, [[2, 2, 1, 1], [2, 2, 1.5, 1.5], [2, 2, 2, 2]])
    with pytest.raises(InputError, match="^zeta_range "):
        sweep.parameter_grid((0.1, 10.0), (1.0, 2.0), 1, 3)
    with pytest.raises(InputError, match="^eta_range "):
        sweep.parameter_grid((0.1, 10.0), (1.5, 1.5), 2, 2)


# The library names the field at fault; the CLI renames it to the flag (tests below).
@pytest.mark.parametrize("kwargs, field", [
    (dict(zeta_range=(0.0, 1.0)), "zeta_range"),
    (dict(zeta_range=(-1.0, 1.0)), "zeta_range"),
    (dict(zeta_range=(2.0, 1.0)), "zeta_range"),
    (dict(zeta_range=(float("nan"), 1.0)), "zeta_range"),
    (dict(zeta_range=(0.1, float("inf"))), "zeta_range"),
    (dict(eta_range=(0.9, 2.0)), "eta_range"),
    (dict(eta_range=(1.0, float("nan"))), "eta_range"),
    (dict(num_zeta=0), "num_zeta"),
    (dict(num_eta=-2), "num_eta"),
    (dict(num_eta=2.5), "num_eta"),
])
def test_bad_grid_refused(kwargs, field):
    with pytest.raises(InputError, match=f"^{field} ") as info:
        sweep.parameter_grid(**kwargs)
    assert info.value.field == field


def test_check_seeds():
    assert seed_range(5, 3) == [5, 6, 7]
    assert seed_range(2**32 - 1, 1) == [2**32 - 1]
    for first, n, field in ((0, 0, "num_seeds"), (-1, 2, "first_seed"),
                            (2**32, 1, "first_seed"), (2**32 - 1, 2, "first_seed")):
        with pytest.raises(InputError, match=f"^{field} ") as info:
            seed_range(first, n)
        assert info.value.field == field


# ---------------------------------------------------------------------------------------
# Running and choosing
# ---------------------------------------------------------------------------------------


def test_sweep_shapes_and_parameters(result):
    p, s = GRID.shape[0], len(SEEDS)
    assert result.seeds == SEEDS
    assert result.num_steps == NUM_STEPS
    assert DESIGN_METRICS <= set(result.metrics)
    for key, value in result.metrics.items():
        assert value.shape == (p, s), key
        assert np.all(np.isfinite(value)), key
    assert result.trajectories.positions.shape[:3] == (p, s, NUM_STEPS + 1)
    # Each combination played its own constant parameters.
    np.testing.assert_allclose(
        np.asarray(result.trajectories.cbf_params),
        np.broadcast_to(GRID[:, None, None, None, :].astype(np.float32),
                        result.trajectories.cbf_params.shape))
    assert result.compile_s > 0 and result.run_s > 0
    # The grid is not degenerate here: the combinations behave differently.
    assert np.ptp(result.metrics["path_length"].mean(axis=1)) > 1e-3


def test_sweep_equals_single_rollouts(result):
    # Acceptance: every metric of every (combination, seed) of the one compiled sweep call
    # equals that of a single rollout with FixedCBF and the seed's key.
    checked = 0
    for p, theta in enumerate(GRID):
        for s, seed in enumerate(SEEDS):
            single = rollout.compiled_rollout(jax.random.PRNGKey(seed), result.params,
                                              policies.FixedCBF(jnp.asarray(theta, jnp.float32)),
                                              NUM_STEPS)
            single_metrics = _metrics_jit(single, result.params)
            assert set(single_metrics) == set(result.metrics)
            assert int(result.trajectories.length[p, s]) == int(single.length)
            np.testing.assert_allclose(result.trajectories.positions[p, s], single.positions,
                                       atol=1e-6)
            for key, value in single_metrics.items():
                np.testing.assert_allclose(result.metrics[key][p, s], value, atol=1e-6,
                                           rtol=1e-6, err_msg=f"{key} p={p} seed={seed}")
            checked += 1
    assert checked == GRID.shape[0] * len(SEEDS)


def test_sweep_summary_and_entries(result):
    summary = result.summary
    for key, value in result.metrics.items():
        np.testing.assert_allclose(summary[key]["mean"], value.astype(np.float64).mean(1))
        np.testing.assert_allclose(summary[key]["std"], value.astype(np.float64).std(1))
    entries = sweep.sweep_entries(result.grid, summary)
    assert [e["index"] for e in entries] == list(range(GRID.shape[0]))
    for entry, theta in zip(entries, GRID, strict=True):
        assert entry["cbf_params"] == pytest.approx(list(theta))
        assert entry["zeta"] == theta[0] and entry["eta"] == theta[2]
        assert set(entry["mean"]) == set(result.metrics) == set(entry["std"])


def summary_of(success, spl):
    return {"episode_success": {"mean": np.asarray(success, float)},
            "spl": {"mean": np.asarray(spl, float)}}


@pytest.mark.parametrize("success, spl, expected", [
    ([0.5, 0.9, 0.2], [0.99, 0.1, 1.0], 1),  # success first, whatever the SPL
    ([0.5, 0.9, 0.9, 0.2], [0.99, 0.5, 0.7, 1.0], 2),  # tie on success: higher SPL
    ([0.9, 0.9, 0.9], [0.3, 0.7, 0.7], 1),  # tie on both: lower index
    ([0.0, 0.0], [0.0, 0.0], 0),
    ([float("nan"), 0.1], [1.0, 0.0], 1),  # NaN ranks below every number
    ([0.4, 0.4], [float("nan"), 0.0], 1),
])
def test_best_index(success, spl, expected):
    assert sweep.best_index(summary_of(success, spl)) == expected


def _entry(index, success, spl, worst_clearance):
    """A sweep.json entry as written by write_sweep (only the fields ranking reads)."""
    return {"index": index,
            "mean": {"episode_success": success, "spl": spl, "min_clearance": 0.01},
            "std": {"episode_success": 0.0, "spl": 0.0, "min_clearance": 0.0},
            "min": {"episode_success": 0.0, "spl": 0.0, "min_clearance": worst_clearance}}


def test_collision_free_ranking_of_a_hand_made_sweep_json(tmp_path):
    # 0: the most successful, but one episode overlaps 14 mm deep; 1: 0.5 mm deep (within
    # the 1 mm tolerance); 2: clear, as successful as 1 but a lower SPL; 3: clear, failing;
    # 4: its worst clearance unknown (null), never collision-free.
    entries = [_entry(0, 0.9, 0.8, -0.014), _entry(1, 0.4, 0.7, -0.0005),
               _entry(2, 0.4, 0.6, 0.02), _entry(3, 0.0, 0.0, 0.05),
               _entry(4, 1.0, 1.0, None)]
    path = tmp_path / "sweep.json"
    path.write_text(json.dumps({"results": entries}))
    summary = sweep.summary_from_entries(json.loads(path.read_text())["results"])
    assert sweep.collision_free(summary).tolist() == [False, True, True, True, False]
    assert sweep.best_index(summary, "success") == 4
    assert sweep.best_index(summary, "collision-free") == 1
    # A tighter tolerance leaves 1 out, a looser one lets 0 in.
    assert sweep.best_index(summary, "collision-free", tolerance=1e-4) == 2
    assert sweep.best_index(summary, "collision-free", tolerance=0.02) == 0
    # Nothing qualifies: None, not a colliding winner.
    dirty = sweep.summary_from_entries(entries[:1])
    assert sweep.best_index(dirty, "collision-free") is None
    with pytest.raises(ValueError, match="rank"):
        sweep.best_index(summary, "fastest")
    with pytest.raises(ValueError, match="collision_tolerance"):
        sweep.best_index(summary, "collision-free", tolerance=-1.0)


# End to end on the CLI: `make test-slow`. test_cli_writes_every_output stays the
# sweep CLI's fast smoke; the collision-free ranking is unit-tested above.
@pytest.mark.slow
def test_collision_free_sweep_on_the_cli(tmp_path, scenario_file):
    """The default rank: sweep.json's best_by_rank agrees with re-ranking its own entries,
    best.json names the rank, and every collision-free index really has no deep overlap."""
    out = tmp_path / "cf"
    res = cli("--scenario-file", scenario_file, "--grid", 2, 2, "--seeds", 2,
              "--max-steps", 20, "--out", out)
    assert res.returncode == 0, res.stderr[-3000:]
    data = json.loads((out / "sweep.json").read_text())
    assert data["rank"] == "collision-free" and data["collision_tolerance"] == 1e-3
    summary = sweep.summary_from_entries(data["results"])
    for rank in sweep.RANKS:
        assert data["best_by_rank"][rank] == sweep.best_index(summary, rank)
    assert data["collision_free"] == [e["index"] for e in data["results"]
                                      if e["min"]["min_clearance"] >= -1e-3]
    best = json.loads((out / "best.json").read_text())
    assert best["rank"] == "collision-free" and best["index"] == data["best_index"]
    assert (out / "best_rollout.npz").exists() == (best["index"] is not None)


def test_best_index_of_the_sweep(result):
    summary = result.summary
    best = sweep.best_index(summary)
    success, spl = summary["episode_success"]["mean"], summary["spl"]["mean"]
    assert success[best] == success.max()
    assert spl[best] == spl[success == success.max()].max()


def test_write_sweep_records_test_seeds_and_refuses_overlap(result, tmp_path):
    zetas, etas = sweep.grid_axes((0.1, 10.0), (1.0, 2.0), 2, 2)
    with pytest.raises(InputError, match=r"^test_seeds overlap the search seeds 3..4"):
        sweep.write_sweep(result, tmp_path / "bad", scenario_name="tiny3", zetas=zetas,
                          etas=etas, test_seeds=[0, 4])
    assert not (tmp_path / "bad" / "sweep.json").exists()
    sweep.write_sweep(result, tmp_path, scenario_name="tiny3", zetas=zetas, etas=etas,
                      test_seeds=[0, 1])
    data = json.loads((tmp_path / "sweep.json").read_text())
    assert data["search_seeds"] == [3, 4] and data["test_seeds"] == [0, 1]


# ---------------------------------------------------------------------------------------
# Figure
# ---------------------------------------------------------------------------------------


def test_heatmap_png(tmp_path):
    zetas, etas = sweep.grid_axes((0.1, 10.0), (1.0, 2.0), 3, 2)
    success = np.array([[0.0, 0.5], [1.0, 0.25], [np.nan, 0.0]])
    out = plot_sweep_heatmap(zetas, etas, success, success / 2, tmp_path / "h" / "m.png",
                             best=(1, 0), title="t")
    assert out.read_bytes()[:8] == PNG_MAGIC
    # One zeta value, one eta value.
    one = plot_sweep_heatmap([1.0], [1.5], [[0.5]], [[0.2]], tmp_path / "one.png", best=(0, 0))
    assert one.read_bytes()[:8] == PNG_MAGIC
    with pytest.raises(ValueError):
        plot_sweep_heatmap(zetas, etas, success.T, success, tmp_path / "bad.png")


# ---------------------------------------------------------------------------------------
# CLI
# ---------------------------------------------------------------------------------------


def cli(*args, timeout=300):
    return subprocess.run([sys.executable, "-m", "jcbf.sweep", *map(str, args)],
                          capture_output=True, text=True, cwd=REPO, timeout=timeout)


@pytest.fixture(scope="module")
def scenario_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("scenario") / "tiny3.json"
    write_scenario_file(TINY, path)
    return path


@pytest.fixture(scope="module")
def cli_run(tmp_path_factory, scenario_file):
    """One CLI sweep: 2 x 2 grid, 2 seeds, 20 steps, with the random baseline."""
    out = tmp_path_factory.mktemp("sweep") / "out"
    res = cli("--scenario-file", scenario_file, "--grid", 2, 2, "--seeds", 2,
              "--first-seed", 3, "--max-steps", 20, "--random-baseline", "--rank", "success",
              "--out", out)
    return res, out


def test_cli_writes_every_output(cli_run):
    res, out = cli_run
    assert res.returncode == 0, res.stderr[-3000:]
    names = {"sweep.json", "best.json", "best_rollout.npz", "heatmap.png", "config.json",
             "random.json"}
    assert {p.name for p in out.iterdir()} == names  # and no temporary files left
    printed = json.loads(res.stdout.strip().splitlines()[-1])
    assert {Path(p).name for p in printed["outputs"].values()} == names
    assert "compiling" in res.stderr and "running" in res.stderr

    data = json.loads((out / "sweep.json").read_text())
    assert data["grid"] == [2, 2] and data["episodes"] == 8 and data["seeds"] == [3, 4]
    assert data["scenario"] == "tiny3" and data["solver"] == "exact"
    assert data["zeta_range"] == [0.1, 10.0] and data["eta_range"] == [1.0, 2.0]
    assert data["compile_s"] > 0 and data["run_s"] > 0
    assert len(data["results"]) == 4
    metric_names = set(data["results"][0]["mean"])
    assert DESIGN_METRICS | {"unconverged_rate", "return"} <= metric_names
    for k, entry in enumerate(data["results"]):
        assert entry["cbf_params"] == pytest.approx(list(GRID[k]))
        assert set(entry["mean"]) == set(entry["std"]) == metric_names
        assert all(isinstance(v, float) for v in entry["mean"].values())
        assert all(v >= 0 for v in entry["std"].values())

    # best.json: the entry that best_index picks from sweep.json's means.
    best = json.loads((out / "best.json").read_text())
    summary = {k: {"mean": [e["mean"][k] for e in data["results"]]}
               for k in ("episode_success", "spl")}
    assert best["index"] == sweep.best_index(summary) == data["best_index"]
    assert best["cbf_params"] == data["results"][best["index"]]["cbf_params"]
    assert best["mean"] == data["results"][best["index"]]["mean"]
    assert printed["best"]["index"] == best["index"]

    # The best combination's first-seed rollout, a valid DESIGN-4 record.
    rec = records.load_rollout(out / "best_rollout.npz")
    t = rec["controls"].shape[0]
    assert 1 <= t <= 20 and rec["positions"].shape[1:] == (3, 2)
    np.testing.assert_allclose(rec["cbf_params"],
                               np.broadcast_to(best["cbf_params"], (t, 3, 4)), rtol=1e-6)
    np.testing.assert_allclose(rec["positions"][0], TINY.starts, atol=TINY.perturb + 1e-6)

    assert (out / "heatmap.png").read_bytes()[:8] == PNG_MAGIC
    config = json.loads((out / "config.json").read_text())
    assert config["args"]["grid"] == [2, 2] and config["seeds"] == [3, 4]
    assert config["controller"]["solver"]["name"] == "exact"
    assert config["scenario"]["name"] == "tiny3"

    random = json.loads((out / "random.json").read_text())
    assert random["period"] == 10 and random["seeds"] == [3, 4] and random["episodes"] == 2
    assert set(random["mean"]) == set(random["std"]) == metric_names


def _file_not_dir(tmp):
    blocker = tmp / "a_file"
    blocker.write_text("x")
    return blocker


# flag -> argv override; every case must exit 2 with one line naming the flag.
BAD = {
    "zeta lo zero": ("--zeta-range", ["--zeta-range", "0", "10"]),
    "zeta lo negative": ("--zeta-range", ["--zeta-range", "-1", "10"]),
    "zeta lo > hi": ("--zeta-range", ["--zeta-range", "5", "1"]),
    "zeta nan": ("--zeta-range", ["--zeta-range", "nan", "10"]),
    "eta lo below one": ("--eta-range", ["--eta-range", "0.5", "2"]),
    "eta lo > hi": ("--eta-range", ["--eta-range", "2", "1.5"]),
    "eta hi nan": ("--eta-range", ["--eta-range", "1", "nan"]),
    "grid zero": ("--grid", ["--grid", "0", "2"]),
    "grid negative": ("--grid", ["--grid", "2", "-1"]),
    "grid not int": ("--grid", ["--grid", "2", "x"]),
    "grid one value needs lo == hi": ("--zeta-range", ["--grid", "1", "2"]),
    "seeds zero": ("--seeds", ["--seeds", "0"]),
    "first seed negative": ("--first-seed", ["--first-seed", "-1"]),
    "first seed too large": ("--first-seed", ["--first-seed", str(2**32)]),
    "max steps zero": ("--max-steps", ["--max-steps", "0"]),
    "unknown solver": ("--solver", ["--solver", "nope"]),
    "out is a file": ("--out", ["--out", "{blocker}"]),
    "out unwritable": ("--out", ["--out", "{blocker}/sub"]),
    "unknown scenario": ("scenario", ["--scenario", "no_such_scenario"]),
}


@pytest.mark.parametrize("case", list(BAD))
def test_cli_bad_input_exits_2_with_one_line(tmp_path, scenario_file, capsys, case):
    flag, override = BAD[case]
    blocker = _file_not_dir(tmp_path)
    override = [a.format(blocker=blocker) for a in override]
    args = {"--scenario-file": [str(scenario_file)], "--grid": ["2", "2"], "--seeds": ["1"],
            "--max-steps": ["2"], "--out": [str(tmp_path / "out")]}
    if "--scenario" in override:
        del args["--scenario-file"]
    flags = [i for i, a in enumerate(override) if a.startswith("--")] + [len(override)]
    for i, j in zip(flags[:-1], flags[1:], strict=True):
        args[override[i]] = override[i + 1:j]
    argv = [x for k, v in args.items() for x in (k, *v)]
    assert sweep_cli.main(argv) == 2
    captured = capsys.readouterr()
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1, captured.err
    assert lines[0].startswith("error: ") and flag in lines[0], lines[0]
    assert captured.out == ""
    assert not (tmp_path / "out" / "sweep.json").exists()


def test_cli_bad_input_process_exit_code(tmp_path, scenario_file):
    res = cli("--scenario-file", scenario_file, "--eta-range", "0", "2", "--out", tmp_path)
    assert res.returncode == 2
    assert len(res.stderr.strip().splitlines()) == 1 and "--eta-range" in res.stderr
    assert "Traceback" not in res.stderr and res.stdout == ""
