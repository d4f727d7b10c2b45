"""The rollout figure: trajectories beside every agent's CBF-parameter traces.

* :func:`plot_rollout`: trajectories coloured by time (the paper's Fig. 2a) beside each
  agent's CBF-parameter traces (Fig. 2b-c), from a DESIGN-4 rollout record;
* :func:`record_arrays` and :func:`active_params`: a checked record as NumPy arrays, and
  its parameters with the steps after an agent reached its goal blanked out (also used by
  :func:`jcbf.plot.traces.plot_agent_trace`);
* :func:`draw_param_traces`: every agent's parameter traces on two axes (also used by
  the animation, :mod:`jcbf.plot.animate`).
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path

import numpy as np
from matplotlib.collections import LineCollection
from matplotlib.colors import Normalize
from matplotlib.lines import Line2D

from jcbf.config import CBF_PARAM_NAMES
from jcbf.model.cbf_params import RECORD_OUTPUTS
from jcbf.plot.layout import draw_layout, fit_limits, layout_handles
from jcbf.plot.style import (
    CMAP,
    INFEASIBLE_COLOR,
    PARAM_PAIRS,
    agent_colors,
    new_figure,
    param_label,
    save_png,
    setup_param_axes,
)
from jcbf.rollout.records import validate_record

# Agents named one by one in a parameter panel's legend; a longer one outgrows the panel.
MAX_LEGEND_AGENTS = 10


def record_arrays(record: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
    """`record` (DESIGN 4) as a dict of NumPy arrays, validated (ValueError if not valid)."""
    record = {k: np.asarray(v) for k, v in record.items()}
    validate_record(record)
    return record


def active_params(record: Mapping[str, np.ndarray]) -> np.ndarray:
    """The record's CBF parameters [T, N, 4] as floats, NaN from the step at which each
    agent has reached its goal (it no longer uses them; NaN breaks a plotted line)."""
    active = ~record["reached"][:-1]  # [T, N]
    return np.where(active[..., None], record["cbf_params"].astype(float), np.nan)


def plot_rollout(
    record: Mapping[str, np.ndarray], out_path: str | os.PathLike, title: str | None = None
) -> Path:
    """Draw a rollout record (DESIGN 4) to one PNG and return its path.

    Left: trajectories coloured by time step, starts, goals, obstacles, and red crosses at
    the positions where an agent's QP was infeasible. Right, top: zeta_a (solid) and zeta_o
    (dashed) per agent on a log axis over [0.1, 10]; bottom: eta_a and eta_o over [1, 2].
    Parameter traces stop once the agent has reached its goal (it no longer uses them).
    Below them, one panel per output beyond the gains that the record holds (DESIGN 4's
    optional keys, :data:`jcbf.model.cbf_params.RECORD_OUTPUTS`), by
    :func:`draw_output_trace`.
    """
    record = record_arrays(record)
    positions = record["positions"].astype(float)  # [T+1, N, 2]
    feasible = record["feasible"]  # [T, N]
    reached = record["reached"]  # [T+1, N]
    goals = record["goals"].astype(float)
    obstacles = record["obstacles"].astype(float)
    agent_radii = record["agent_radii"].astype(float)
    obstacle_radii = record["obstacle_radii"].astype(float)
    t_plus_1, n, _ = positions.shape
    t_max = t_plus_1 - 1
    colors = agent_colors(n)

    outputs = [key for key in RECORD_OUTPUTS if key in record]  # declared by the policy
    fig = new_figure((13.0, 7.0 + 2.5 * len(outputs)))
    grid = fig.add_gridspec(2 + len(outputs), 2, width_ratios=(1.5, 1.0))
    ax_traj = fig.add_subplot(grid[:, 0])
    ax_zeta = fig.add_subplot(grid[0, 1])
    ax_eta = fig.add_subplot(grid[1, 1], sharex=ax_zeta)
    for row, key in enumerate(outputs):
        draw_output_trace(fig.add_subplot(grid[2 + row, 1], sharex=ax_zeta), record, key,
                          colors)

    # Trajectories.
    draw_layout(ax_traj, positions[0], goals, obstacles, agent_radii, obstacle_radii, colors)
    norm = Normalize(vmin=0, vmax=max(t_max, 1))
    segments = np.stack([positions[:-1], positions[1:]], axis=2)  # [T, N, 2, 2]
    times = np.arange(t_max, dtype=float)
    for i in range(n):
        lines = LineCollection(segments[:, i], cmap=CMAP, norm=norm, linewidths=2, zorder=2)
        lines.set_array(times)
        ax_traj.add_collection(lines)
    mappable = LineCollection([], cmap=CMAP, norm=norm)
    fig.colorbar(mappable, ax=ax_traj, label="time step", shrink=0.8)
    bad_t, bad_i = np.nonzero(~feasible & ~reached[:-1])
    if bad_t.size:
        bad = positions[bad_t, bad_i]
        ax_traj.scatter(
            bad[:, 0], bad[:, 1], marker="x", s=18, linewidths=1, color=INFEASIBLE_COLOR, zorder=6
        )
    discs = [(c, r) for c, r in zip(obstacles, obstacle_radii, strict=True)]
    discs += [(c, r) for c, r in zip(positions[0], agent_radii, strict=True)]
    fit_limits(ax_traj, np.concatenate([positions.reshape(-1, 2), goals]), discs, pad=0.3)
    handles = layout_handles()
    if bad_t.size:
        handles.append(
            Line2D([], [], marker="x", color=INFEASIBLE_COLOR, ls="", label="infeasible QP")
        )
    ax_traj.legend(handles=handles, loc="best", fontsize=8, framealpha=0.8)
    ax_traj.set_title(title if title is not None else f"rollout: {n} agents, {t_max} steps")

    draw_param_traces(ax_zeta, ax_eta, record, colors)
    return save_png(fig, out_path)


def output_trace(record: Mapping[str, np.ndarray], key: str) -> tuple[np.ndarray, str]:
    """([T, N] per-agent values, label) of an output beyond the gains, NaN once the agent
    reached its goal: a scalar as it is; ``clf_targets`` as the offset's length from the
    goal (m); a per-edge output as the agent's mean over its non-zero entries."""
    values = np.asarray(record[key], float)
    per, _ = RECORD_OUTPUTS[key]
    if key == "clf_targets":
        values = np.linalg.norm(values - np.asarray(record["goals"], float)[None], axis=-1)
        label = "CLF target offset (m)"
    elif per == "edge":
        real = values != 0.0
        values = np.where(real.any(axis=-1), np.sum(values, axis=-1)
                          / np.maximum(real.sum(axis=-1), 1), np.nan)
        label = f"{key} (mean over edges)"
    else:
        label = key.replace("_", " ")
    return np.where(~record["reached"][:-1], values, np.nan), label


def draw_output_trace(ax, record: Mapping[str, np.ndarray], key: str, colors,
                      lw: float = 1.4) -> None:
    """Every agent's trace of the record's output `key` (:func:`output_trace`)."""
    values, label = output_trace(record, key)
    times = np.arange(values.shape[0], dtype=float)
    for i in range(values.shape[1]):
        ax.plot(times, values[:, i], color=colors[i], lw=lw)
    ax.set_ylabel(label)
    ax.set_xlabel("time step")


def draw_param_traces(ax_zeta, ax_eta, record: Mapping[str, np.ndarray], colors,
                      legend_size: float = 7, lw: float = 1.4) -> None:
    """Every agent's CBF parameters of a checked record on the axes of
    :func:`~jcbf.plot.style.setup_param_axes`: zeta_a and eta_a solid, zeta_o and eta_o
    dashed, in the agent's colour, stopping once the agent reached its goal; a legend
    outside each axis (font size `legend_size`)."""
    traced = active_params(record)  # [T, N, 4]
    t_max, n, _ = traced.shape
    times = np.arange(t_max, dtype=float)
    idx = {name: k for k, name in enumerate(CBF_PARAM_NAMES)}
    for ax, (agent_key, obstacle_key) in zip((ax_zeta, ax_eta), PARAM_PAIRS, strict=True):
        for i in range(n):
            ax.plot(times, traced[:, i, idx[agent_key]], color=colors[i], ls="-", lw=lw)
            ax.plot(times, traced[:, i, idx[obstacle_key]], color=colors[i], ls="--", lw=lw)
        style = [
            Line2D([], [], color="0.2", ls="-", label=param_label(agent_key)),
            Line2D([], [], color="0.2", ls="--", label=param_label(obstacle_key)),
        ]
        shown = min(n, MAX_LEGEND_AGENTS)
        agents = [Line2D([], [], color=colors[i], label=f"agent {i}") for i in range(shown)]
        if n > shown:
            agents.append(Line2D([], [], ls="", label=f"(+{n - shown} more)"))
        # Outside the axes: inside, it would hide the traces near the upper bound.
        ax.legend(handles=style + agents, fontsize=legend_size, loc="upper left",
                  bbox_to_anchor=(1.01, 1))
    setup_param_axes(ax_zeta, ax_eta, t_max)
    ax_zeta.set_title("CBF parameters")
    ax_zeta.tick_params(labelbottom=False)
