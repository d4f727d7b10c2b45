"""Tests of jcbf.plot and jcbf.cli.plot: figures are written, readable, and the CLI
reports bad input."""

from __future__ import annotations

import ast
import contextlib
import io
import json
import os
import subprocess
import sys
from pathlib import Path

import matplotlib.image as mpimg
import numpy as np
import pytest

import jcbf.plot
from jcbf import scenarios
from jcbf.cli.plot import main
from jcbf.plot import plot_learning_curve, plot_rollout, plot_scenario
from jcbf.plot.style import DPI
from jcbf.rollout.records import save_rollout, validate_record
from jcbf.scenarios import Scenario

REPO = Path(__file__).resolve().parents[1]


def make_record(n: int = 3, m: int = 2, t: int = 40, seed: int = 0) -> dict[str, np.ndarray]:
    """A small valid rollout: agents drive to their goals, some QPs infeasible."""
    rng = np.random.default_rng(seed)
    dt, u_max, goal_tol = 0.05, 0.5, 0.1
    starts = np.stack([np.linspace(-1.0, 1.0, n), np.full(n, 1.0)], axis=-1)
    goals = starts[::-1] * np.array([1.0, -1.0])
    positions = np.zeros((t + 1, n, 2))
    positions[0] = starts
    controls = np.zeros((t, n, 2))
    feasible = rng.random((t, n)) > 0.1
    reached = np.zeros((t + 1, n), bool)
    for k in range(t):
        u = np.clip(2.0 * (goals - positions[k]), -u_max, u_max)
        u = np.where((feasible[k] & ~reached[k])[:, None], u, 0.0)
        controls[k] = u
        positions[k + 1] = positions[k] + dt * u
        reached[k + 1] = reached[k] | (np.linalg.norm(goals - positions[k + 1], axis=-1) < goal_tol)
    phase = np.linspace(0, 3, t)[:, None]
    zeta = 10 ** np.sin(phase + np.arange(n))  # spans [0.1, 10]
    eta = 1.5 + 0.5 * np.cos(phase + np.arange(n))  # spans [1, 2]
    record = {
        "positions": positions,
        "controls": controls,
        "cbf_params": np.stack([zeta, zeta[::-1], eta, eta[::-1]], axis=-1),
        "feasible": feasible,
        "reached": reached,
        "goals": goals,
        "obstacles": rng.uniform(-0.8, 0.8, (m, 2)),
        "agent_radii": np.full(n, 0.15),
        "obstacle_radii": np.full(m, 0.3),
        "dt": np.float64(dt),
        "u_max": np.float64(u_max),
        "sigma": np.float64(2.0),
        "xi": np.float64(10.0),
        "eps": np.float64(1.0),
        "goal_tol": np.float64(goal_tol),
    }
    validate_record(record)
    return record


def assert_png(path: Path, min_px: int = 300):
    assert path.is_file() and path.stat().st_size > 0
    img = mpimg.imread(path)
    assert img.ndim == 3 and img.shape[0] >= min_px and img.shape[1] >= min_px
    assert img[..., :3].std() > 0.01  # something was drawn
    # The atomic write leaves no temporary file behind.
    assert [p.name for p in path.parent.iterdir() if p.name.startswith(".")] == []


def run_cli(*args: str, real: bool = False) -> subprocess.CompletedProcess:
    """``python -m jcbf.plot ARGS``: in this process (an escaping exception fails the
    test, as a traceback would), or with `real` in a new interpreter, whose exit status
    and stderr are the user's."""
    if not real:
        out, err = io.StringIO(), io.StringIO()
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            code = main(list(args))
        return subprocess.CompletedProcess(["jcbf.plot", *args], code, out.getvalue(),
                                           err.getvalue())
    env = {**os.environ, "JAX_PLATFORMS": "cpu"}
    return subprocess.run(
        [sys.executable, "-m", "jcbf.plot", *args],
        cwd=REPO,
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )


def assert_input_error(proc: subprocess.CompletedProcess, *fragments: str):
    assert proc.returncode == 2, proc.stderr
    assert "Traceback" not in proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    assert lines[0].startswith("error: ")
    for fragment in fragments:
        assert fragment in lines[0]


def test_plot_rollout_writes_png(tmp_path):
    out = plot_rollout(make_record(), tmp_path / "fig.png", title="three agents")
    assert out == tmp_path / "fig.png"
    assert_png(out)


def test_plot_rollout_size_and_dpi(tmp_path):
    # 13 x 7 inches at the shared DPI, not cropped (no bbox_inches="tight").
    img = mpimg.imread(plot_rollout(make_record(), tmp_path / "fig.png"))
    assert img.shape[:2] == (7 * DPI, 13 * DPI)


@pytest.mark.parametrize(("n", "m", "t"), [(1, 0, 5), (12, 1, 3), (2, 0, 0)])
def test_plot_rollout_edge_sizes(tmp_path, n, m, t):
    # One agent and no obstacles, more agents than the qualitative palette, zero steps.
    out = plot_rollout(make_record(n=n, m=m, t=t), tmp_path / "fig.png")
    assert_png(out)


def test_plot_rollout_rejects_invalid_record(tmp_path):
    record = make_record()
    record["feasible"] = record["feasible"][:-1]
    with pytest.raises(ValueError, match="feasible"):
        plot_rollout(record, tmp_path / "fig.png")
    assert not (tmp_path / "fig.png").exists()


def test_plot_scenario_hand_made(tmp_path):
    scenario = Scenario(
        name="swap2",
        starts=np.array([[-1.0, 0.0], [1.0, 0.0]]),
        goals=np.array([[1.0, 0.0], [-1.0, 0.0]]),
        obstacles=np.array([[0.0, 1.0]]),
        agent_radii=np.full(2, 0.15),
        obstacle_radii=np.full(1, 0.5),
    )
    assert_png(plot_scenario(scenario, tmp_path / "sub" / "layout.png"))


def test_plot_scenario_without_obstacles(tmp_path):
    scenario = Scenario(
        name="empty",
        starts=np.array([[0.0, 0.0]]),
        goals=np.array([[3.0, 3.0]]),
        obstacles=np.zeros((0, 2)),
        agent_radii=np.full(1, 0.15),
        obstacle_radii=np.zeros(0),
    )
    assert_png(plot_scenario(scenario, tmp_path / "layout.png"))


def test_plot_learning_curve_with_gaps(tmp_path):
    # Rows as metrics.csv gives them (strings), an update without episodes as blanks.
    rows = [{"env_steps": str(100 * i), "episode_length": str(50 + i),
             "episode_return": str(0.5 * i), "episode_success": str(i / 10), "spl": "0.3",
             "infeasible_rate": "0.1", "collision_rate": "0"} for i in range(10)]
    rows[4] = {"env_steps": "400"}
    out = plot_learning_curve(rows, tmp_path / "curve.png", title="run")
    assert_png(out)
    assert mpimg.imread(out).shape[:2] == (7 * DPI, 7 * DPI)


def test_package_namespace():
    names = {"plot_rollout", "plot_scenario", "plot_learning_curve", "plot_quality_curves",
             "plot_sweep_heatmap",
             "plot_metric_bars", "plot_method_comparison", "plot_agent_trace",
             "animate_rollout", "RolloutAnimation", "viewer_html", "write_viewer"}
    assert set(jcbf.plot.__all__) == names
    assert all(callable(getattr(jcbf.plot, name)) for name in names)
    assert not hasattr(jcbf.plot, "main")  # the CLI is jcbf.cli.plot


def test_library_modules_do_not_import_the_cli():
    # Only jcbf.cli knows flags and exit codes; the package shim __main__ may call it.
    for path in sorted(Path(jcbf.plot.__file__).parent.glob("*.py")):
        if path.name == "__main__.py":
            continue
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom):  # `from jcbf import cli` included
                modules = [node.module or ""] + [f"{node.module}.{a.name}" for a in node.names]
            elif isinstance(node, ast.Import):
                modules = [alias.name for alias in node.names]
            else:
                continue
            assert not any(m == "jcbf.cli" or m.startswith("jcbf.cli.") for m in modules), path


def test_main_in_process_input_errors(tmp_path, capsys):
    assert main(["--out", str(tmp_path / "f.png")]) == 2
    assert "ROLLOUT" in capsys.readouterr().err
    rollout = save_rollout(tmp_path / "r.npz", make_record(t=3))
    assert main([str(rollout), "--out", str(tmp_path / "f.jpg")]) == 2
    assert "--out" in capsys.readouterr().err
    assert main([str(rollout), "--scenario", "poc", "--out", str(tmp_path / "f.png")]) == 2
    assert "not both" in capsys.readouterr().err
    assert main([str(rollout)]) == 2  # argparse's own error, as one line
    assert "--out" in capsys.readouterr().err
    assert main([str(rollout), "--out", str(tmp_path / "f.png")]) == 0
    assert_png(tmp_path / "f.png")


def test_cli_rollout_ok(tmp_path):
    rollout = save_rollout(tmp_path / "r.npz", make_record())
    out = tmp_path / "figs" / "r.png"
    proc = run_cli(str(rollout), "--out", str(out), "--title", "cli", real=True)
    assert proc.returncode == 0, proc.stderr
    assert_png(out)


def test_cli_bad_inputs_exit_2_with_one_line(tmp_path):
    out = str(tmp_path / "fig.png")
    assert_input_error(run_cli(str(tmp_path / "missing.npz"), "--out", out, real=True),
                       "missing.npz")

    corrupt = tmp_path / "corrupt.npz"
    corrupt.write_bytes(b"not a zip file")
    assert_input_error(run_cli(str(corrupt), "--out", out), "corrupt.npz")

    # An output "directory" that is a regular file cannot be created or written into.
    rollout = save_rollout(tmp_path / "r.npz", make_record(t=3))
    blocker = tmp_path / "blocker"
    blocker.write_text("")
    assert_input_error(run_cli(str(rollout), "--out", str(blocker / "fig.png")), "blocker")
    assert not Path(out).exists()


@pytest.mark.skipif(
    not hasattr(scenarios, "NAMED_SCENARIOS"), reason="no named scenarios in this build"
)
def test_plot_every_named_scenario(tmp_path):
    names = list(getattr(scenarios, "NAMED_SCENARIOS", {}))
    assert names
    for name in names:
        assert main(["--scenario", name, "--out", str(tmp_path / f"{name}.png")]) == 0
        assert_png(tmp_path / f"{name}.png")


def test_cli_unknown_scenario_name(tmp_path):
    assert_input_error(run_cli("--scenario", "no-such-layout", "--out", str(tmp_path / "x.png")))


def test_cli_scenario_file(tmp_path):
    layout = {
        "name": "swap2",
        "agent_radius": 0.15,
        "obstacle_radius": 0.5,
        "starts": [[-1.5, 0.0], [1.5, 0.0]],
        "goals": [[1.5, 0.0], [-1.5, 0.0]],
        "obstacles": [[0.0, 1.5]],
        "max_steps": 500,
        "perturb": 0.0,
    }
    path = tmp_path / "swap2.json"
    path.write_text(json.dumps(layout))
    out = tmp_path / "swap2.png"
    proc = run_cli("--scenario-file", str(path), "--out", str(out))
    assert proc.returncode == 0, proc.stderr
    assert_png(out)
    assert_input_error(
        run_cli("--scenario-file", str(tmp_path / "nope.json"), "--out", str(out)), "nope.json"
    )


def test_method_comparison_figure(tmp_path):
    from jcbf.plot import plot_method_comparison

    results = {"narrow_passage": {"online": {"episode_success": 0.1, "deep_collisions": 0.0},
                                  "ORCA": {"episode_success": 0.25, "deep_collisions": 0.3}},
               "cross": {"online": {"episode_success": 0.85, "deep_collisions": 20.8}}}
    assert_png(plot_method_comparison(results, tmp_path / "m.png", title="t"))
    with pytest.raises(ValueError, match="scenario"):
        plot_method_comparison({}, tmp_path / "x.png")
