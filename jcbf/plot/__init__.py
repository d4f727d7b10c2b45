"""Figures of rollouts and scenario layouts (PNG, matplotlib's Agg renderer).

* :func:`plot_rollout`: trajectories coloured by time (the paper's Fig. 2a) beside each
  agent's CBF-parameter traces (Fig. 2b-c), from a DESIGN-4 rollout record.
* :func:`plot_scenario`: a layout only (starts, goals, obstacles, sensing radius), for the
  README's scenario pictures.

Command line::

    python -m jcbf.plot ROLLOUT.npz --out fig.png [--title T]
    python -m jcbf.plot --scenario NAME --out fig.png
    python -m jcbf.plot --scenario-file layout.json --out fig.png

Figures are drawn on a bare :class:`matplotlib.figure.Figure` with an Agg canvas rather
than through pyplot, so importing this module changes no global backend state and nothing
ever opens a window. PNGs are written atomically (temporary file, then rename).
"""

from __future__ import annotations

import argparse
import os
from collections.abc import Mapping
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import LineCollection
from matplotlib.colors import Normalize
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Circle

from jcbf.cli.common import cli_main
from jcbf.common.errors import InputError
from jcbf.common.files import atomic_write
from jcbf.config import CBF_PARAM_NAMES, ETA_RANGE, ZETA_RANGE, ControllerConfig
from jcbf.rollout.records import load_rollout, validate_record
from jcbf.scenarios import get_scenario

TIME_CMAP = "viridis"
DPI = 120
START_COLOR = "tab:green"
GOAL_COLOR = "tab:blue"
OBSTACLE_COLOR = "0.6"
INFEASIBLE_COLOR = "red"


def _agent_colors(n: int) -> list:
    """One distinct colour per agent: tab10 while it lasts, then an evenly spaced map."""
    from matplotlib import colormaps

    if n <= 10:
        cmap = colormaps["tab10"]
        return [cmap(i) for i in range(n)]
    cmap = colormaps["turbo"]
    return [cmap(i / max(n - 1, 1)) for i in range(n)]


def _new_figure(figsize: tuple[float, float]) -> Figure:
    fig = Figure(figsize=figsize, dpi=DPI, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def _save_png(fig: Figure, out_path: str | os.PathLike) -> Path:
    """Write `fig` as PNG to `out_path` atomically; unwritable places raise InputError."""
    return atomic_write(out_path, lambda fh: fig.savefig(fh, format="png", dpi=DPI), "figure")


def _draw_layout(ax, starts, goals, obstacles, agent_radii, obstacle_radii, colors=None):
    """Obstacles (grey disks), starts (green circles of the agent radius), goals (blue
    squares) and agent index labels, all in metres, on equal axes."""
    for centre, radius in zip(obstacles, obstacle_radii, strict=True):
        ax.add_patch(Circle(centre, radius, facecolor=OBSTACLE_COLOR, edgecolor="0.35", zorder=1))
    for i, (start, radius) in enumerate(zip(starts, agent_radii, strict=True)):
        ax.add_patch(
            Circle(start, radius, facecolor="none", edgecolor=START_COLOR, linewidth=1.5, zorder=3)
        )
        label_color = "black" if colors is None else colors[i]
        # Up and right of the disk, so the label never sits on the path's first segment.
        ax.text(
            start[0] + radius * 0.9,
            start[1] + radius * 0.9,
            str(i),
            fontsize=9,
            fontweight="bold",
            color=label_color,
            zorder=5,
        )
    if len(goals):
        ax.scatter(goals[:, 0], goals[:, 1], marker="s", s=40, color=GOAL_COLOR, zorder=4)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")


def _fit_limits(ax, points: np.ndarray, discs: list[tuple[np.ndarray, float]], pad: float):
    """Axis limits that contain every point and disc, with `pad` metres of margin.

    Text labels and arrows do not enter matplotlib's autoscaling; explicit limits keep
    them, and the whole of every disc, inside the frame.
    """
    xs, ys = [points[:, 0]], [points[:, 1]]
    for centre, radius in discs:
        xs.append(np.array([centre[0] - radius, centre[0] + radius]))
        ys.append(np.array([centre[1] - radius, centre[1] + radius]))
    x = np.concatenate(xs)
    y = np.concatenate(ys)
    x, y = x[np.isfinite(x)], y[np.isfinite(y)]
    if x.size == 0:
        x = y = np.zeros(1)
    ax.set_xlim(x.min() - pad, x.max() + pad)
    ax.set_ylim(y.min() - pad, y.max() + pad)


def plot_rollout(
    record: Mapping[str, np.ndarray], out_path: str | os.PathLike, title: str | None = None
) -> Path:
    """Draw a rollout record (DESIGN 4) to one PNG and return its path.

    Left: trajectories coloured by time step, starts, goals, obstacles, and red crosses at
    the positions where an agent's QP was infeasible. Right, top: zeta_a (solid) and zeta_o
    (dashed) per agent on a log axis over [0.1, 10]; bottom: eta_a and eta_o over [1, 2].
    Parameter traces stop once the agent has reached its goal (it no longer uses them).
    """
    record = {k: np.asarray(v) for k, v in record.items()}
    validate_record(record)
    positions = record["positions"].astype(float)  # [T+1, N, 2]
    params = record["cbf_params"].astype(float)  # [T, N, 4]
    feasible = record["feasible"]  # [T, N]
    reached = record["reached"]  # [T+1, N]
    goals = record["goals"].astype(float)
    obstacles = record["obstacles"].astype(float)
    agent_radii = record["agent_radii"].astype(float)
    obstacle_radii = record["obstacle_radii"].astype(float)
    t_plus_1, n, _ = positions.shape
    t_max = t_plus_1 - 1
    colors = _agent_colors(n)

    fig = _new_figure((13.0, 7.0))
    grid = fig.add_gridspec(2, 2, width_ratios=(1.5, 1.0))
    ax_traj = fig.add_subplot(grid[:, 0])
    ax_zeta = fig.add_subplot(grid[0, 1])
    ax_eta = fig.add_subplot(grid[1, 1], sharex=ax_zeta)

    # Trajectories.
    _draw_layout(ax_traj, positions[0], goals, obstacles, agent_radii, obstacle_radii, colors)
    norm = Normalize(vmin=0, vmax=max(t_max, 1))
    segments = np.stack([positions[:-1], positions[1:]], axis=2)  # [T, N, 2, 2]
    times = np.arange(t_max, dtype=float)
    for i in range(n):
        lines = LineCollection(segments[:, i], cmap=TIME_CMAP, norm=norm, linewidths=2, zorder=2)
        lines.set_array(times)
        ax_traj.add_collection(lines)
    mappable = LineCollection([], cmap=TIME_CMAP, norm=norm)
    fig.colorbar(mappable, ax=ax_traj, label="time step", shrink=0.8)
    bad_t, bad_i = np.nonzero(~feasible & ~reached[:-1])
    if bad_t.size:
        bad = positions[bad_t, bad_i]
        ax_traj.scatter(
            bad[:, 0], bad[:, 1], marker="x", s=18, linewidths=1, color=INFEASIBLE_COLOR, zorder=6
        )
    discs = [(c, r) for c, r in zip(obstacles, obstacle_radii, strict=True)]
    discs += [(c, r) for c, r in zip(positions[0], agent_radii, strict=True)]
    _fit_limits(ax_traj, np.concatenate([positions.reshape(-1, 2), goals]), discs, pad=0.3)
    handles = [
        Line2D([], [], marker="o", markerfacecolor="none", color=START_COLOR, ls="", label="start"),
        Line2D([], [], marker="s", color=GOAL_COLOR, ls="", label="goal"),
        Line2D([], [], marker="o", color=OBSTACLE_COLOR, ms=10, ls="", label="obstacle"),
    ]
    if bad_t.size:
        handles.append(
            Line2D([], [], marker="x", color=INFEASIBLE_COLOR, ls="", label="infeasible QP")
        )
    ax_traj.legend(handles=handles, loc="best", fontsize=8, framealpha=0.8)
    ax_traj.set_title(title if title is not None else f"rollout: {n} agents, {t_max} steps")

    # CBF parameter traces; NaN where reached breaks the line there.
    active = ~reached[:-1]  # [T, N]
    traced = np.where(active[..., None], params, np.nan)
    idx = {name: k for k, name in enumerate(CBF_PARAM_NAMES)}
    for ax, (agent_key, obstacle_key) in (
        (ax_zeta, ("zeta_a", "zeta_o")),
        (ax_eta, ("eta_a", "eta_o")),
    ):
        for i in range(n):
            ax.plot(times, traced[:, i, idx[agent_key]], color=colors[i], ls="-", lw=1.4)
            ax.plot(times, traced[:, i, idx[obstacle_key]], color=colors[i], ls="--", lw=1.4)
        ax.grid(True, which="both", alpha=0.3)
        style = [
            Line2D([], [], color="0.2", ls="-", label=_tex(agent_key)),
            Line2D([], [], color="0.2", ls="--", label=_tex(obstacle_key)),
        ]
        agents = [Line2D([], [], color=colors[i], label=f"agent {i}") for i in range(min(n, 10))]
        if n > 10:  # a longer legend would outgrow the panel
            agents.append(Line2D([], [], ls="", label=f"(+{n - 10} more)"))
        # Outside the axes: inside, it would hide the traces near the upper bound.
        ax.legend(handles=style + agents, fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1))
    # A little margin beyond the parameter ranges, so traces pinned at a bound stay visible.
    ax_zeta.set_yscale("log")
    ax_zeta.set_ylim(ZETA_RANGE[0] / 1.15, ZETA_RANGE[1] * 1.15)
    ax_zeta.set_ylabel(r"$\zeta$")
    ax_zeta.set_title("CBF parameters")
    ax_eta.set_ylim(ETA_RANGE[0] - 0.05, ETA_RANGE[1] + 0.05)
    ax_eta.set_ylabel(r"$\eta$")
    ax_eta.set_xlabel("time step")
    ax_eta.set_xlim(0, max(t_max - 1, 1))
    ax_zeta.tick_params(labelbottom=False)
    return _save_png(fig, out_path)


def _tex(name: str) -> str:
    symbol, sub = name.split("_")
    return rf"$\{symbol}_{sub}$"


def plot_scenario(scenario, out_path: str | os.PathLike, sigma: float | None = None) -> Path:
    """Draw a scenario's layout to one PNG and return its path.

    Starts (green circles of the agent radius), goals (blue squares), obstacles (grey
    disks), an arrow from each start to its goal, and the sensing radius `sigma` (metres,
    default the model's 2 m) as a dotted circle around agent 0.
    """
    sigma = ControllerConfig().sigma if sigma is None else float(sigma)
    starts = np.asarray(scenario.starts, dtype=float).reshape(-1, 2)
    goals = np.asarray(scenario.goals, dtype=float).reshape(-1, 2)
    obstacles = np.asarray(scenario.obstacles, dtype=float).reshape(-1, 2)
    agent_radii = np.asarray(scenario.agent_radii, dtype=float).reshape(-1)
    obstacle_radii = np.asarray(scenario.obstacle_radii, dtype=float).reshape(-1)
    colors = _agent_colors(starts.shape[0])

    fig = _new_figure((7.0, 7.0))
    ax = fig.add_subplot()
    _draw_layout(ax, starts, goals, obstacles, agent_radii, obstacle_radii, colors)
    for i, (start, goal) in enumerate(zip(starts, goals, strict=True)):
        ax.annotate(
            "",
            xy=goal,
            xytext=start,
            arrowprops={"arrowstyle": "->", "color": colors[i], "lw": 1.2, "alpha": 0.8},
            zorder=2,
        )
    discs = [(c, r) for c, r in zip(obstacles, obstacle_radii, strict=True)]
    if starts.shape[0]:
        ax.add_patch(
            Circle(starts[0], sigma, fill=False, ls=":", lw=1.2, edgecolor="0.3", zorder=1)
        )
        discs.append((starts[0], sigma))
    _fit_limits(ax, np.concatenate([starts, goals]), discs, pad=0.3)
    handles = [
        Line2D([], [], marker="o", markerfacecolor="none", color=START_COLOR, ls="", label="start"),
        Line2D([], [], marker="s", color=GOAL_COLOR, ls="", label="goal"),
        Line2D([], [], marker="o", color=OBSTACLE_COLOR, ms=10, ls="", label="obstacle"),
        Line2D([], [], color="0.3", ls=":", label=rf"sensing radius $\sigma$ = {sigma:g} m"),
    ]
    ax.legend(handles=handles, loc="best", fontsize=8, framealpha=0.8)
    ax.set_title(str(scenario.name))
    return _save_png(fig, out_path)


def plot_learning_curve(rows: list[Mapping[str, float]], out_path: str | os.PathLike,
                        title: str | None = None) -> Path:
    """Training curves from metrics.csv rows (dicts with env_steps and metric columns).

    Top: the mean length (steps) of the episodes that ended in each update; middle: their
    team return (shaping included); bottom: episode success, SPL, and the infeasible and
    collision rates of the agent-steps. Updates in which no episode ended are gaps.
    """
    column = lambda key: np.array([float(r.get(key, "nan")) for r in rows], dtype=float)
    steps = column("env_steps")
    fig = _new_figure((7.0, 7.0))
    length_ax, return_ax, rates_ax = fig.subplots(3, 1, sharex=True)
    length_ax.plot(steps, column("episode_length"), color="C4")
    length_ax.set_ylabel("episode length (steps)")
    return_ax.plot(steps, column("episode_return"), color="C0")
    return_ax.set_ylabel("episode team return")
    for key, label, color in (("episode_success", "episode success", "C2"),
                              ("spl", "SPL", "C1"), ("infeasible_rate", "infeasible rate", "C3"),
                              ("collision_rate", "collision rate", "C7")):
        rates_ax.plot(steps, column(key), label=label, color=color)
    rates_ax.set_ylim(-0.02, 1.02)
    rates_ax.set_xlabel("environment steps")
    rates_ax.legend(loc="center right", fontsize=8)
    for ax in (length_ax, return_ax, rates_ax):
        ax.grid(alpha=0.3)
    if title:
        fig.suptitle(title)
    return _save_png(fig, out_path)


class _Parser(argparse.ArgumentParser):
    """Usage errors become InputError, hence one line on stderr and exit 2 via cli_main."""

    def error(self, message):
        raise InputError(message)


@cli_main
def main(argv: list[str] | None = None) -> int:
    parser = _Parser(
        prog="python -m jcbf.plot",
        description="Draw a rollout file (trajectories + CBF parameters) or a scenario layout.",
    )
    parser.add_argument("rollout", nargs="?", help="rollout .npz file (DESIGN 4)")
    parser.add_argument("--out", required=True, help="output .png path")
    parser.add_argument("--title", default=None, help="figure title (rollout mode)")
    parser.add_argument("--scenario", default=None, help="draw this named scenario's layout")
    parser.add_argument("--scenario-file", default=None, help="draw the layout in this JSON file")
    args = parser.parse_args(argv)

    if Path(args.out).suffix.lower() != ".png":
        raise InputError(f"--out '{args.out}' must end in .png")
    scenario_mode = args.scenario is not None or args.scenario_file is not None
    if args.rollout is not None and scenario_mode:
        raise InputError("give either ROLLOUT or --scenario/--scenario-file, not both")
    if args.scenario is not None and args.scenario_file is not None:
        raise InputError("give either --scenario or --scenario-file, not both")
    if scenario_mode:
        if args.title is not None:
            raise InputError("--title applies to rollout mode only")
        # Not scenarios.add_scenario_arguments: its group is required, and here a rollout
        # file is the other, equally valid, mode.
        out = plot_scenario(get_scenario(args.scenario, args.scenario_file), args.out)
    elif args.rollout is not None:
        out = plot_rollout(load_rollout(args.rollout), args.out, title=args.title)
    else:
        raise InputError("give a ROLLOUT file or --scenario NAME or --scenario-file FILE")
    print(out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
