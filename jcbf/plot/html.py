"""A rollout as one self-contained HTML page: the record's arrays embedded as JSON, drawn
on a ``<canvas>`` by vanilla JavaScript (no server, no network, no library).

The page (template: the package data file ``jcbf/plot/viewer.html``) has play/pause, a
time slider (an ``<input type=range>``), a speed selector, and, on a click on an agent,
its CBF-parameter traces on a second canvas and its status at the current step (QP
solved or infeasible, goal reached, overlapping). Agents are disks of their true radius,
filled red (with a white cross) on infeasible steps and outlined dark on overlapping
ones (:mod:`jcbf.plot.playback`, the same as the animation), with a fading trail.

A second rollout of the same layout (same number of agents) can be shown beside the
first, with one clock: a rollout shorter than the other holds its last state.

For tests, the page exposes ``window.jcbfViewer``: ``setStep(k)``, ``getStep()``,
``numSteps()``, ``numPanels()``, ``play()``, ``pause()``, ``select(panel, agent)``,
``status(panel, agent, step)``, ``drawnPositions(panel)`` (world and canvas-pixel
positions at which the agents were last drawn), ``transform()`` and ``worldToPixel(x,
y)`` (the world -> canvas-pixel map, ``px = pad + (x - xmin) * scale``, ``py = pad +
(ymax - y) * scale``, shared by the panels) and ``drawCount()``.
"""

from __future__ import annotations

import html
import json
import os
from collections.abc import Mapping, Sequence
from importlib import resources
from pathlib import Path

import numpy as np
from matplotlib.colors import to_hex

from jcbf.common.errors import InputError
from jcbf.common.files import write_text
from jcbf.config import CBF_PARAM_NAMES, ETA_RANGE, ZETA_RANGE
from jcbf.plot.playback import TRAIL_STEPS, overlapping
from jcbf.plot.rollout import record_arrays
from jcbf.plot.style import (
    GOAL_COLOR,
    INFEASIBLE_COLOR,
    OBSTACLE_COLOR,
    START_COLOR,
    agent_colors,
)
from jcbf.rollout.records import controller_of

TEMPLATE = "viewer.html"
DATA_MARK = "__JCBF_DATA__"
TITLE_MARK = "__JCBF_TITLE__"
# Decimals kept in the page: 0.1 mm for positions, 1e-4 for the parameters.
DECIMALS = 4
MAX_PANELS = 2


def _flags(arr: np.ndarray) -> list[str]:
    """[T, N] bool -> one string of '0'/'1' per agent (compact in JSON)."""
    return ["".join("1" if v else "0" for v in col) for col in np.asarray(arr, bool).T]


def _rounded(arr: np.ndarray) -> list:
    arr = np.round(np.asarray(arr, np.float64), DECIMALS)
    arr[arr == 0] = 0.0  # no "-0.0" in the page
    return arr.tolist()


def panel_data(record: Mapping[str, np.ndarray], label: str) -> dict:
    """One rollout record (checked) as the viewer's JSON-ready panel."""
    rec = record_arrays(record)
    positions = rec["positions"]
    controller = controller_of(record)
    # Another method's rollout (e.g. ORCA) has no CBF parameters (NaN, DESIGN 4).
    has_params = controller == "clf_cbf_qp"
    if not (np.all(np.isfinite(positions))
            and (not has_params or np.all(np.isfinite(rec["cbf_params"])))):
        raise InputError(f"rollout '{label}' has non-finite positions or parameters")
    t_plus_1, n, _ = positions.shape
    return {
        "label": str(label),
        "num_steps": int(t_plus_1 - 1),
        "num_agents": int(n),
        "dt": float(rec["dt"]),
        "positions": _rounded(positions),  # [T+1][N][2]
        "controller": controller,
        # [T][N][4], CBF_PARAM_NAMES order; None for another method
        "params": _rounded(rec["cbf_params"]) if has_params else None,
        "feasible": _flags(rec["feasible"]),  # N strings of T
        "reached": _flags(rec["reached"]),  # N strings of T+1
        "overlap": _flags(overlapping(rec)),  # N strings of T+1
        "goals": _rounded(rec["goals"]),
        "obstacles": _rounded(rec["obstacles"]),
        "agent_radii": _rounded(rec["agent_radii"]),
        "obstacle_radii": _rounded(rec["obstacle_radii"]),
    }


def viewer_data(records: Sequence[Mapping[str, np.ndarray]], labels: Sequence[str],
                title: str) -> dict:
    """The page's whole JSON: panels, colours (those of :mod:`jcbf.plot.style`), the
    parameter ranges and the trail length."""
    panels = [panel_data(r, lab) for r, lab in zip(records, labels, strict=True)]
    n = panels[0]["num_agents"]
    return {
        "title": str(title),
        "panels": panels,
        "param_names": list(CBF_PARAM_NAMES),
        "zeta_range": list(ZETA_RANGE),
        "eta_range": list(ETA_RANGE),
        "trail": TRAIL_STEPS,
        "colors": {
            "agents": [to_hex(c) for c in agent_colors(n)],
            "obstacle": to_hex(OBSTACLE_COLOR),
            "obstacle_edge": to_hex("0.35"),
            "start": to_hex(START_COLOR),
            "goal": to_hex(GOAL_COLOR),
            "infeasible": to_hex(INFEASIBLE_COLOR),
            "overlap": to_hex("0.1"),
        },
    }


def viewer_html(records: Sequence[Mapping[str, np.ndarray]] | Mapping[str, np.ndarray],
                labels: Sequence[str] | None = None, title: str | None = None) -> str:
    """The viewer page of one rollout record, or of two of the same layout side by side.

    `labels` name the panels (default "rollout" / "A", "B"); InputError (field
    ``compare``) if the records differ in their number of agents, (field ``labels``) if
    the labels do not match the records one to one.
    """
    if isinstance(records, Mapping):
        records = [records]
    records = list(records)
    if not 1 <= len(records) <= MAX_PANELS:
        raise ValueError(f"the viewer shows 1 or {MAX_PANELS} rollouts, got {len(records)}")
    checked = [record_arrays(r) for r in records]
    sizes = [r["positions"].shape[1] for r in checked]
    if len(set(sizes)) > 1:
        raise InputError.for_field(
            "compare", f"has {sizes[1]} agents and the rollout {sizes[0]}: the viewer "
                       "compares rollouts of one layout (the same agents)")
    if labels is None:
        labels = ["rollout"] if len(checked) == 1 else ["A", "B"]
    labels = [str(lab) for lab in labels]
    if len(labels) != len(checked):
        raise InputError.for_field(
            "labels", f"needs one name per rollout ({len(checked)}), got {len(labels)}")
    if title is None:
        t = max(r["positions"].shape[0] - 1 for r in checked)
        title = f"{' vs '.join(labels)}: {sizes[0]} agents, {t} steps"
    data = viewer_data(checked, labels, title)
    # No "</script>" (nor any "<") can end the data block early: JSON allows \u003c.
    payload = json.dumps(data, separators=(",", ":"), allow_nan=False).replace("<", "\\u003c")
    template = resources.files("jcbf.plot").joinpath(TEMPLATE).read_text(encoding="utf-8")
    head, sep, tail = template.partition(DATA_MARK)
    if not sep or head.count(TITLE_MARK) != 1:
        raise RuntimeError(f"the viewer template {TEMPLATE} has lost its placeholders")
    return head.replace(TITLE_MARK, html.escape(title)) + payload + tail


def write_viewer(record: Mapping[str, np.ndarray], out_path: str | os.PathLike,
                 compare: Mapping[str, np.ndarray] | None = None,
                 labels: Sequence[str] | None = None, title: str | None = None) -> Path:
    """Write the viewer page of `record` (and of `compare`, beside it) to `out_path`
    (.html) atomically and return the path (:func:`viewer_html`)."""
    out_path = Path(out_path)
    if out_path.suffix.lower() not in (".html", ".htm"):
        raise InputError(f"viewer '{out_path}' must end in .html")
    records = [record] if compare is None else [record, compare]
    return write_text(out_path, viewer_html(records, labels, title), "viewer")
