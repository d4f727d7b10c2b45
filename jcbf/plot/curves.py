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
