"""Bar charts of evaluation metrics across methods.

:func:`plot_metric_bars` draws mean ± std bars of a few metrics for several methods (the
paper's Fig. 5b: SPL and PCTSpeed of online, best fixed and random CBFs).
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from jcbf.plot.style import new_figure, save_png

# Axis names of the metrics, by their key in a summary.
METRIC_LABELS = {"spl": "SPL", "pct_speed": "PCTSpeed", "success": "success",
                 "episode_success": "episode success"}


def plot_metric_bars(summaries: Mapping[str, Mapping[str, Mapping[str, float]]],
                     out_path: str | os.PathLike, metrics: Sequence[str] = ("spl", "pct_speed"),
                     labels: Mapping[str, str] | None = None,
                     method_labels: Mapping[str, str] | None = None,
                     title: str | None = None) -> Path:
    """Grouped bars: one group per metric, one bar per method, height the mean, error bar
    the (population) std over the seeds, the mean written above each bar.

    summaries: method -> metric -> {"mean", "std"} (e.g. :func:`jcbf.rollout.metrics.summarize` of
    each method); methods are drawn in the mapping's order. `labels` (metric -> axis name)
    extends :data:`METRIC_LABELS`. Returns the PNG's path.
    """
    methods = list(summaries)
    if not methods or not metrics:
        raise ValueError("need at least one method and one metric")
    for method in methods:
        missing = [m for m in metrics if m not in summaries[method]]
        if missing:
            raise ValueError(f"method '{method}' has no {missing}")
    labels = {**METRIC_LABELS, **(labels or {})}
    method_labels = method_labels or {}
    mean = np.array([[float(summaries[a][m]["mean"]) for m in metrics] for a in methods])
    std = np.array([[float(summaries[a][m]["std"]) for m in metrics] for a in methods])
    width = 0.8 / len(methods)
    x = np.arange(len(metrics), dtype=float)

    fig = new_figure((1.6 + 1.4 * len(metrics) * max(len(methods), 2) / 2, 4.2))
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
    return save_png(fig, out_path)


def plot_method_comparison(results: Mapping[str, Mapping[str, Mapping[str, float]]],
                           out_path: str | os.PathLike, title: str | None = None) -> Path:
    """Episode success and deep collisions per episode, side by side for every scenario:
    results: scenario -> method label -> {"episode_success", "deep_collisions"} (means
    over the test episodes). Collisions use a symmetric-log axis (0 stays 0)."""
    scenarios = list(results)
    if not scenarios:
        raise ValueError("need at least one scenario")
    methods = list(dict.fromkeys(m for s in scenarios for m in results[s]))
    width = 0.8 / len(methods)
    x = np.arange(len(scenarios), dtype=float)
    fig = new_figure((max(6.5, 2.0 + 1.5 * len(scenarios)), 5.6))
    top, bottom = fig.subplots(2, 1, sharex=True)
    for k, method in enumerate(methods):
        pos = x - 0.4 + width * (k + 0.5)
        success = [float(results[s].get(method, {}).get("episode_success", np.nan))
                   for s in scenarios]
        deep = [float(results[s].get(method, {}).get("deep_collisions", np.nan))
                for s in scenarios]
        top.bar(pos, success, width * 0.92, color=f"C{k}", label=method)
        bottom.bar(pos, deep, width * 0.92, color=f"C{k}")
        for px, v in zip(pos, success, strict=True):
            if np.isfinite(v):
                top.text(px, v + 0.02, f"{v:.2f}", ha="center", va="bottom", fontsize=6)
    top.set_ylim(0.0, 1.15)
    top.set_ylabel("episode success")
    top.legend(fontsize=7, ncol=len(methods), loc="upper center")
    bottom.set_yscale("symlog", linthresh=1.0)
    bottom.set_ylim(bottom=0.0)
    bottom.set_ylabel("collisions > 1 mm / episode")
    bottom.set_xticks(x, scenarios, fontsize=8)
    for ax in (top, bottom):
        ax.grid(axis="y", alpha=0.3)
    if title:
        top.set_title(title, fontsize=9)
    return save_png(fig, out_path)
