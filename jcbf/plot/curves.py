"""Training curves.

:func:`plot_learning_curve` draws episode length, team return and the success, SPL,
infeasibility and collision rates against environment steps, from the rows of a training
run's metrics.csv.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from jcbf.plot.style import new_figure, save_png

# The bottom panel's rates: (metrics.csv column, legend label, colour).
RATES = (
    ("episode_success", "episode success", "C2"),
    ("spl", "SPL", "C1"),
    ("infeasible_rate", "infeasible rate", "C3"),
    ("collision_rate", "collision rate", "C7"),
)


def plot_learning_curve(rows: list[Mapping[str, float]], out_path: str | os.PathLike,
                        title: str | None = None) -> Path:
    """Training curves from metrics.csv rows (dicts with env_steps and metric columns).

    Top: the mean length (steps) of the episodes that ended in each update; middle: their
    team return (shaping included); bottom: episode success, SPL, and the infeasible and
    collision rates of the agent-steps. Updates in which no episode ended are gaps.
    """
    column = lambda key: np.array([float(r.get(key, "nan")) for r in rows], dtype=float)
    steps = column("env_steps")
    fig = new_figure((7.0, 7.0))
    length_ax, return_ax, rates_ax = fig.subplots(3, 1, sharex=True)
    length_ax.plot(steps, column("episode_length"), color="C4")
    length_ax.set_ylabel("episode length (steps)")
    return_ax.plot(steps, column("episode_return"), color="C0")
    return_ax.set_ylabel("episode team return")
    for key, label, color in RATES:
        rates_ax.plot(steps, column(key), label=label, color=color)
    rates_ax.set_ylim(-0.02, 1.02)
    rates_ax.set_xlabel("environment steps")
    rates_ax.legend(loc="center right", fontsize=8)
    for ax in (length_ax, return_ax, rates_ax):
        ax.grid(alpha=0.3)
    if title:
        fig.suptitle(title)
    return save_png(fig, out_path)


def plot_quality_curves(curves: Mapping[str, list[Mapping[str, float]]],
                        out_path: str | os.PathLike, threshold: float | None = None,
                        title: str | None = None) -> Path:
    """Held-out episode success against training minutes, one line per training seed.

    curves: label -> points with "minutes" and "episode_success" (the learning curves of
    :func:`jcbf.paper.learned.learning_curve`); threshold: a dashed goal line.
    """
    fig = new_figure((6.0, 3.6))
    ax = fig.subplots()
    for k, (label, points) in enumerate(curves.items()):
        minutes = [float(p["minutes"]) for p in points]
        success = [float(p["episode_success"]) for p in points]
        ax.plot(minutes, success, marker="o", ms=3, color=f"C{k}", label=label)
    if threshold is not None:
        ax.axhline(threshold, color="k", ls="--", lw=0.8, label=f"goal {threshold:g}")
    ax.set_xlabel("training minutes (updates only)")
    ax.set_ylabel("episode success, search seeds")
    ax.set_ylim(-0.02, 1.02)
    ax.legend(fontsize=8, loc="best")
    if title:
        ax.set_title(title, fontsize=10)
    return save_png(fig, out_path)
