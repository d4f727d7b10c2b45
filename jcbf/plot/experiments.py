"""Figures of the paper's experiments that :mod:`jcbf.plot` does not draw.

* :func:`plot_metric_bars`: mean ± std bars of a few metrics for several methods (the
  paper's Fig. 5b: SPL and PCTSpeed of online, best fixed and random CBFs);
* :func:`plot_agent_trace`: one agent's four CBF parameters over an episode, with
  dashed lines at the trace's minimum and maximum (Fig. 2b-c, whose dashed lines are the
  parameters of Fig. 2d-e's fixed CBFs).

Like :mod:`jcbf.plot`, both draw on a bare Agg :class:`~matplotlib.figure.Figure` (no
pyplot, no global backend state) and write the PNG atomically.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from jcbf.common.files import atomic_write
from jcbf.config import CBF_PARAM_NAMES, ETA_RANGE, ZETA_RANGE
from jcbf.rollout.records import validate_record

DPI = 120
DEFAULT_LABELS = {"spl": "SPL", "pct_speed": "PCTSpeed", "success": "success",
                  "episode_success": "episode success"}


def _save(fig: Figure, out_path) -> Path:
    return atomic_write(out_path, lambda fh: fig.savefig(fh, format="png", dpi=DPI), "figure")


def plot_metric_bars(summaries: Mapping[str, Mapping[str, Mapping[str, float]]],
                     out_path: str | os.PathLike, metrics: Sequence[str] = ("spl", "pct_speed"),
                     labels: Mapping[str, str] | None = None,
                     method_labels: Mapping[str, str] | None = None,
                     title: str | None = None) -> Path:
    """Grouped bars: one group per metric, one bar per method, height the mean, error bar
    the (population) std over the seeds, the mean written above each bar.

    summaries: method -> metric -> {"mean", "std"} (e.g. :func:`jcbf.rollout.metrics.summarize` of
    each method); methods are drawn in the mapping's order. Returns the PNG's path.
    """
    methods = list(summaries)
    if not methods or not metrics:
        raise ValueError("need at least one method and one metric")
    for method in methods:
        missing = [m for m in metrics if m not in summaries[method]]
        if missing:
            raise ValueError(f"method '{method}' has no {missing}")
    labels = {**DEFAULT_LABELS, **(labels or {})}
    method_labels = method_labels or {}
    mean = np.array([[float(summaries[a][m]["mean"]) for m in metrics] for a in methods])
    std = np.array([[float(summaries[a][m]["std"]) for m in metrics] for a in methods])
    width = 0.8 / len(methods)
    x = np.arange(len(metrics), dtype=float)

    fig = Figure(figsize=(1.6 + 1.4 * len(metrics) * max(len(methods), 2) / 2, 4.2), dpi=DPI,
                 layout="constrained")
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    for k, method in enumerate(methods):
        pos = x - 0.4 + width * (k + 0.5)
        ax.bar(pos, mean[k], width * 0.92, yerr=std[k], capsize=4, color=f"C{k}",
               label=method_labels.get(method, method), error_kw={"elinewidth": 1.2})
        for px, m, s in zip(pos, mean[k], std[k], strict=True):
            if np.isfinite(m):
                ax.text(px, m + (s if np.isfinite(s) else 0) + 0.015, f"{m:.2f}",
                        ha="center", va="bottom", fontsize=7)
    ax.set_xticks(x, [labels.get(m, m) for m in metrics])
    top = np.nanmax(np.where(np.isfinite(mean + std), mean + std, 0.0))
    ax.set_ylim(0.0, max(1.08, top + 0.1))
    ax.set_ylabel("mean ± std over seeds")
    ax.grid(axis="y", alpha=0.3)
    fig.legend(loc="outside lower center", ncols=len(methods), fontsize=8, frameon=False)
    if title:
        ax.set_title(title)
    return _save(fig, out_path)


def plot_agent_trace(record: Mapping[str, np.ndarray], agent: int,
                     out_path: str | os.PathLike, low: Sequence[float] | None = None,
                     high: Sequence[float] | None = None, title: str | None = None) -> Path:
    """One agent's (zeta_a, zeta_o) (top, log axis) and (eta_a, eta_o) (bottom) over the
    steps before it reached its goal, from a DESIGN-4 record; `low` and `high` [4], if
    given, are drawn as dashed horizontal lines in each parameter's colour."""
    record = {k: np.asarray(v) for k, v in record.items()}
    validate_record(record)
    params = record["cbf_params"].astype(float)  # [T, N, 4]
    n = params.shape[1]
    if not 0 <= agent < n:
        raise ValueError(f"agent must be in [0, {n - 1}], got {agent}")
    active = ~record["reached"][:-1, agent]
    trace = np.where(active[:, None], params[:, agent], np.nan)  # [T, 4]
    times = np.arange(params.shape[0])
    idx = {name: k for k, name in enumerate(CBF_PARAM_NAMES)}

    fig = Figure(figsize=(7.0, 5.0), dpi=DPI, layout="constrained")
    FigureCanvasAgg(fig)
    ax_zeta, ax_eta = fig.subplots(2, 1, sharex=True)
    for ax, names in ((ax_zeta, ("zeta_a", "zeta_o")), (ax_eta, ("eta_a", "eta_o"))):
        for color, name in zip(("C0", "C1"), names, strict=True):
            symbol, sub = name.split("_")
            k = idx[name]
            label = rf"$\{symbol}_{sub}$"
            extremes = [(b, w) for b, w in ((low, "min"), (high, "max")) if b is not None]
            if extremes:
                label += " (" + ", ".join(f"{w} {float(b[k]):.3g}" for b, w in extremes) + ")"
            ax.plot(times, trace[:, k], color=color, lw=1.4, label=label)
            for bound, _ in extremes:
                ax.axhline(float(bound[k]), color=color, ls="--", lw=1.0, alpha=0.8)
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1))
    ax_zeta.set_yscale("log")
    ax_zeta.set_ylim(ZETA_RANGE[0] / 1.15, ZETA_RANGE[1] * 1.15)
    ax_zeta.set_ylabel(r"$\zeta$")
    ax_eta.set_ylim(ETA_RANGE[0] - 0.05, ETA_RANGE[1] + 0.05)
    ax_eta.set_ylabel(r"$\eta$")
    ax_eta.set_xlabel("time step")
    ax_eta.set_xlim(0, max(params.shape[0] - 1, 1))
    ax_zeta.set_title(title if title is not None else f"agent {agent}: CBF parameters")
    return _save(fig, out_path)
