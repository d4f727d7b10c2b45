"""One agent's CBF parameters over an episode.

:func:`plot_agent_trace` draws the four parameters of one agent of a DESIGN-4 rollout
record, with dashed lines at given lower and upper values (the paper's Fig. 2b-c, whose
dashed lines are the parameters of Fig. 2d-e's fixed CBFs: the trace's minimum and
maximum). :func:`jcbf.plot.rollout.plot_rollout` draws every agent's traces beside the
trajectories instead.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from jcbf.config import CBF_PARAM_NAMES
from jcbf.plot.rollout import active_params, record_arrays
from jcbf.plot.style import PARAM_PAIRS, new_figure, param_label, save_png, setup_param_axes


def plot_agent_trace(record: Mapping[str, np.ndarray], agent: int,
                     out_path: str | os.PathLike, low: Sequence[float] | None = None,
                     high: Sequence[float] | None = None, title: str | None = None) -> Path:
    """One agent's (zeta_a, zeta_o) (top, log axis) and (eta_a, eta_o) (bottom) over the
    steps before it reached its goal, from a DESIGN-4 record; `low` and `high` [4], if
    given, are drawn as dashed horizontal lines in each parameter's colour."""
    record = record_arrays(record)
    n = record["cbf_params"].shape[1]
    if not 0 <= agent < n:
        raise ValueError(f"agent must be in [0, {n - 1}], got {agent}")
    trace = active_params(record)[:, agent]  # [T, 4]
    times = np.arange(trace.shape[0])
    idx = {name: k for k, name in enumerate(CBF_PARAM_NAMES)}
    extremes = [(b, w) for b, w in ((low, "min"), (high, "max")) if b is not None]

    fig = new_figure((7.0, 5.0))
    ax_zeta, ax_eta = fig.subplots(2, 1, sharex=True)
    for ax, names in zip((ax_zeta, ax_eta), PARAM_PAIRS, strict=True):
        for color, name in zip(("C0", "C1"), names, strict=True):
            k = idx[name]
            label = param_label(name)
            if extremes:
                label += " (" + ", ".join(f"{w} {float(b[k]):.3g}" for b, w in extremes) + ")"
            ax.plot(times, trace[:, k], color=color, lw=1.4, label=label)
            for bound, _ in extremes:
                ax.axhline(float(bound[k]), color=color, ls="--", lw=1.0, alpha=0.8)
        ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1))
    setup_param_axes(ax_zeta, ax_eta, trace.shape[0])
    ax_zeta.set_title(title if title is not None else f"agent {agent}: CBF parameters")
    return save_png(fig, out_path)
