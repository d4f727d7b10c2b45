"""The look every figure of :mod:`jcbf.plot` shares, defined once.

* resolution (:data:`DPI`), colours and colormaps;
* :func:`new_figure`: a bare :class:`~matplotlib.figure.Figure` with an Agg canvas, so
  that drawing changes no global pyplot or backend state and never opens a window;
* :func:`save_png`: the one PNG writer (atomic: temporary file, then rename);
* :func:`agent_colors`: one colour per agent;
* the CBF-parameter axes: :func:`param_label` (TeX name of a parameter) and
  :func:`setup_param_axes` (zeta on a log axis, eta on a linear one, over the ranges of
  :mod:`jcbf.config`), and the TeX axis labels of the (zeta, eta) grid.
"""

from __future__ import annotations

import os
from pathlib import Path

from matplotlib import colormaps
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from jcbf.common.files import atomic_write
from jcbf.config import ETA_RANGE, ZETA_RANGE

DPI = 120

# Sequential colormap: time along a trajectory, a cell's value in the grid heatmap.
CMAP = "viridis"
START_COLOR = "tab:green"
GOAL_COLOR = "tab:blue"
OBSTACLE_COLOR = "0.6"
INFEASIBLE_COLOR = "red"
BEST_COLOR = "red"  # the best cell of the grid heatmap

# The CBF parameters drawn together on one axis: zeta (log axis), then eta (linear).
PARAM_PAIRS = (("zeta_a", "zeta_o"), ("eta_a", "eta_o"))
ZETA_LABEL = r"$\zeta$"
ETA_LABEL = r"$\eta$"
# The grid search sets zeta_a = zeta_o and eta_a = eta_o.
GRID_ZETA_LABEL = r"$\zeta = \zeta_a = \zeta_o$ (log scale)"
GRID_ETA_LABEL = r"$\eta = \eta_a = \eta_o$"


def agent_colors(n: int) -> list:
    """One distinct colour per agent: tab10 while it lasts, then an evenly spaced map."""
    if n <= 10:
        cmap = colormaps["tab10"]
        return [cmap(i) for i in range(n)]
    cmap = colormaps["turbo"]
    return [cmap(i / max(n - 1, 1)) for i in range(n)]


def new_figure(figsize: tuple[float, float]) -> Figure:
    """An empty `figsize`-inch figure at :data:`DPI`, constrained layout, Agg canvas."""
    fig = Figure(figsize=figsize, dpi=DPI, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def save_png(fig: Figure, out_path: str | os.PathLike) -> Path:
    """Write `fig` as PNG to `out_path` atomically (its folder is created) and return the
    path; unwritable places raise InputError."""
    return atomic_write(out_path, lambda fh: fig.savefig(fh, format="png", dpi=DPI), "figure")


def param_label(name: str) -> str:
    """The TeX label of a CBF parameter: ``"zeta_a"`` -> ``$\\zeta_a$``."""
    symbol, sub = name.split("_")
    return rf"$\{symbol}_{sub}$"


def setup_param_axes(ax_zeta, ax_eta, num_steps: int) -> None:
    """Axes of CBF-parameter traces over `num_steps` time steps: a grid on both, zeta on a
    log axis, eta on a linear one below it (it carries the time axis's label)."""
    for ax in (ax_zeta, ax_eta):
        ax.grid(True, which="both", alpha=0.3)
    # A little margin beyond the parameter ranges, so traces pinned at a bound stay visible.
    ax_zeta.set_yscale("log")
    ax_zeta.set_ylim(ZETA_RANGE[0] / 1.15, ZETA_RANGE[1] * 1.15)
    ax_zeta.set_ylabel(ZETA_LABEL)
    ax_eta.set_ylim(ETA_RANGE[0] - 0.05, ETA_RANGE[1] + 0.05)
    ax_eta.set_ylabel(ETA_LABEL)
    ax_eta.set_xlabel("time step")
    ax_eta.set_xlim(0, max(num_steps - 1, 1))
