"""Figures (PNG, matplotlib's Agg renderer), one module per kind of figure.

* :mod:`~jcbf.plot.style`: DPI, colours, the figure factory, the atomic PNG writer and the
  CBF-parameter axes that every figure shares;
* :mod:`~jcbf.plot.rollout`: :func:`plot_rollout`, trajectories beside every agent's
  CBF-parameter traces (the paper's Fig. 2a-c);
* :mod:`~jcbf.plot.layout`: :func:`plot_scenario`, a scenario's layout, and the layout
  drawing the rollout figure shares;
* :mod:`~jcbf.plot.traces`: :func:`plot_agent_trace`, one agent's parameters with dashed
  bounds (Fig. 2b-c);
* :mod:`~jcbf.plot.curves`: :func:`plot_learning_curve`, training curves;
  :func:`plot_quality_curves`, held-out success against training minutes;
* :mod:`~jcbf.plot.heatmap`: :func:`plot_sweep_heatmap`, success and SPL over the grid
  search's (zeta, eta) grid;
* :mod:`~jcbf.plot.bars`: :func:`plot_method_comparison`, episode success and deep
  collisions of several methods per scenario; :func:`plot_metric_bars`, mean ± std
  metrics of several methods (Fig. 5b);
* :mod:`~jcbf.plot.animate`: :func:`animate_rollout`, a rollout as a GIF or MP4
  (:class:`RolloutAnimation` draws its frames);
* :mod:`~jcbf.plot.html`: :func:`write_viewer`, a rollout (or two side by side) as one
  self-contained HTML page with a canvas player (template ``viewer.html``);
* :mod:`~jcbf.plot.playback`: what those two share (the steps shown, infeasible and
  overlapping agents per step).

Figures are drawn on a bare :class:`matplotlib.figure.Figure` with an Agg canvas rather
than through pyplot, so importing this package changes no global backend state and
nothing ever opens a window. The command line, ``python -m jcbf.plot``, is
:mod:`jcbf.cli.plot`.
"""

from jcbf.plot.animate import RolloutAnimation, animate_rollout
from jcbf.plot.bars import plot_method_comparison, plot_metric_bars
from jcbf.plot.curves import plot_learning_curve, plot_quality_curves
from jcbf.plot.heatmap import plot_sweep_heatmap
from jcbf.plot.html import viewer_html, write_viewer
from jcbf.plot.layout import plot_scenario
from jcbf.plot.rollout import plot_rollout
from jcbf.plot.traces import plot_agent_trace

__all__ = [
    "RolloutAnimation",
    "animate_rollout",
    "plot_agent_trace",
    "plot_learning_curve",
    "plot_quality_curves",
    "plot_method_comparison",
    "plot_metric_bars",
    "plot_rollout",
    "plot_scenario",
    "plot_sweep_heatmap",
    "viewer_html",
    "write_viewer",
]
