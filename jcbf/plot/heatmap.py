"""The grid-search figure: mean episode success and mean SPL over the (zeta, eta) grid.

:func:`plot_sweep_heatmap` draws two heatmap panels side by side, zeta on a log x axis
(the grid is geometric in zeta, so the cells have equal widths), eta on a linear y axis,
the value of each cell written in it (for grids up to 12 x 12) and the best combination
outlined in red (and named in the panel titles).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
from matplotlib.patches import Rectangle
from matplotlib.ticker import FixedLocator, NullLocator

from jcbf.plot.style import (
    BEST_COLOR,
    CMAP,
    ETA_LABEL,
    GRID_ETA_LABEL,
    GRID_ZETA_LABEL,
    ZETA_LABEL,
    new_figure,
    save_png,
)

# Cells get their value written in them up to this many per axis.
MAX_ANNOTATED = 12


def _edges(centres: np.ndarray, log: bool, single_half_width: float) -> np.ndarray:
    """Cell edges [K + 1] around increasing centres [K] (midpoints, in log space if log)."""
    x = np.log(centres) if log else np.asarray(centres, float)
    if x.size == 1:
        edges = np.array([x[0] - single_half_width, x[0] + single_half_width])
    else:
        mid = (x[:-1] + x[1:]) / 2
        edges = np.concatenate([[2 * x[0] - mid[0]], mid, [2 * x[-1] - mid[-1]]])
    return np.exp(edges) if log else edges


def plot_sweep_heatmap(zetas, etas, success, spl, out_path: str | os.PathLike,
                       best: tuple[int, int] | None = None, title: str | None = None) -> Path:
    """Draw the sweep's two panels to a PNG and return its path.

    Args:
      zetas: [nz] increasing zeta values of the grid (zeta_a = zeta_o).
      etas: [ne] increasing eta values of the grid (eta_a = eta_o).
      success: [nz, ne] mean episode success of each combination (zeta-major, as
        :func:`jcbf.sweep.parameter_grid` orders them: row ``iz * ne + ie`` is cell
        ``[iz, ie]``).
      spl: [nz, ne] mean SPL of each combination.
      out_path: the .png to write (atomically; its folder is created).
      best: (iz, ie) of the cell to mark, or None.
      title: a figure title, or None.
    """
    zetas = np.asarray(zetas, float).reshape(-1)
    etas = np.asarray(etas, float).reshape(-1)
    panels = {"mean episode success": np.asarray(success, float),
              "mean SPL": np.asarray(spl, float)}
    for name, values in panels.items():
        if values.shape != (zetas.size, etas.size):
            raise ValueError(f"{name} must have shape {(zetas.size, etas.size)}, "
                             f"got {values.shape}")
    if np.any(zetas <= 0) or np.any(np.diff(zetas) <= 0) or np.any(np.diff(etas) <= 0):
        raise ValueError("zetas must be positive and increasing, etas increasing")
    x_edges = _edges(zetas, log=True, single_half_width=np.log(10.0) / 8)
    y_edges = _edges(etas, log=False, single_half_width=0.05)
    annotate = zetas.size <= MAX_ANNOTATED and etas.size <= MAX_ANNOTATED

    fig = new_figure((12.0, 4.8))
    axes = fig.subplots(1, 2)
    for ax, (name, values) in zip(axes, panels.items(), strict=True):
        mesh = ax.pcolormesh(x_edges, y_edges, values.T, cmap=CMAP, vmin=0.0, vmax=1.0,
                             shading="flat")
        fig.colorbar(mesh, ax=ax, label=name)
        ax.set_xscale("log")
        ax.set_xlim(x_edges[0], x_edges[-1])
        ax.set_ylim(y_edges[0], y_edges[-1])
        ax.xaxis.set_major_locator(FixedLocator(zetas))
        ax.xaxis.set_minor_locator(NullLocator())
        ax.set_xticklabels([f"{z:.3g}" for z in zetas], rotation=45 if zetas.size > 5 else 0)
        ax.yaxis.set_major_locator(FixedLocator(etas))
        ax.set_yticklabels([f"{e:.3g}" for e in etas])
        ax.set_xlabel(GRID_ZETA_LABEL)
        ax.set_ylabel(GRID_ETA_LABEL)
        if annotate:
            for iz, z in enumerate(zetas):
                for ie, e in enumerate(etas):
                    v = values[iz, ie]
                    text = "nan" if not np.isfinite(v) else f"{v:.2f}"
                    color = "black" if np.isfinite(v) and v > 0.6 else "white"
                    ax.text(z, e, text, ha="center", va="center", fontsize=7, color=color)
        if best is not None:
            iz, ie = best
            ax.add_patch(Rectangle((x_edges[iz], y_edges[ie]), x_edges[iz + 1] - x_edges[iz],
                                   y_edges[ie + 1] - y_edges[ie], fill=False,
                                   edgecolor=BEST_COLOR, linewidth=2.5, zorder=3))
            label = (f"{name}\nbest (red box): {ZETA_LABEL} = {zetas[iz]:.3g}, "
                     f"{ETA_LABEL} = {etas[ie]:.3g}: {values[iz, ie]:.3g}")
        else:
            label = name
        ax.set_title(label)
    if title:
        fig.suptitle(title)
    return save_png(fig, out_path)
