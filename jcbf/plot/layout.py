"""Scenario layouts: the picture of a scenario, and the layout drawing that the rollout
figure shares with it.

* :func:`plot_scenario`: starts, goals, obstacles, start -> goal arrows and the sensing
  radius, for the README's scenario pictures;
* :func:`draw_layout`, :func:`fit_limits`, :func:`layout_handles`: obstacles, starts and
  goals on equal metre axes, limits that keep every disc and label in the frame, and the
  matching legend entries (used by :func:`jcbf.plot.rollout.plot_rollout` too).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
from matplotlib.lines import Line2D
from matplotlib.patches import Circle

from jcbf.config import ControllerConfig
from jcbf.plot.style import (
    GOAL_COLOR,
    OBSTACLE_COLOR,
    START_COLOR,
    agent_colors,
    new_figure,
    save_png,
)


def draw_layout(ax, starts, goals, obstacles, agent_radii, obstacle_radii, colors=None,
                labels: bool = True):
    """Obstacles (grey disks), starts (green circles of the agent radius), goals (blue
    squares) and agent index labels at the starts (unless `labels` is False), all in
    metres, on equal axes."""
    for centre, radius in zip(obstacles, obstacle_radii, strict=True):
        ax.add_patch(Circle(centre, radius, facecolor=OBSTACLE_COLOR, edgecolor="0.35", zorder=1))
    for i, (start, radius) in enumerate(zip(starts, agent_radii, strict=True)):
        ax.add_patch(
            Circle(start, radius, facecolor="none", edgecolor=START_COLOR, linewidth=1.5, zorder=3)
        )
        if not labels:
            continue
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


def fit_limits(ax, points: np.ndarray, discs: list[tuple[np.ndarray, float]], pad: float):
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


def layout_handles() -> list[Line2D]:
    """Legend entries for what :func:`draw_layout` draws: start, goal, obstacle."""
    return [
        Line2D([], [], marker="o", markerfacecolor="none", color=START_COLOR, ls="", label="start"),
        Line2D([], [], marker="s", color=GOAL_COLOR, ls="", label="goal"),
        Line2D([], [], marker="o", color=OBSTACLE_COLOR, ms=10, ls="", label="obstacle"),
    ]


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
    colors = agent_colors(starts.shape[0])

    fig = new_figure((7.0, 7.0))
    ax = fig.add_subplot()
    draw_layout(ax, starts, goals, obstacles, agent_radii, obstacle_radii, colors)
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
    fit_limits(ax, np.concatenate([starts, goals]), discs, pad=0.3)
    handles = layout_handles() + [
        Line2D([], [], color="0.3", ls=":", label=rf"sensing radius $\sigma$ = {sigma:g} m"),
    ]
    ax.legend(handles=handles, loc="best", fontsize=8, framealpha=0.8)
    ax.set_title(str(scenario.name))
    return save_png(fig, out_path)
