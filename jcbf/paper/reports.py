"""What an experiment reports: results.json's methods, Markdown tables, Fig. 2's
trace extremes, results/summary.md."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from jcbf.common.errors import InputError
from jcbf.common.files import write_text
from jcbf.config import CBF_PARAM_NAMES
from jcbf.paper.learned import QUALITY, LearnedRow, format_time_to_quality
from jcbf.paper.methods import Evaluation
from jcbf.paper.runs import TrainedPolicy
from jcbf.rollout.causes import CAUSES

# The experiments of `make experiments`, in the order of results/summary.md.
EXPERIMENTS = ("poc", "feasibility", "generalization", "box_singularity", "robustness")
SUMMARY_FILE = "summary.md"
RESULTS_FILE = "results.json"
CONFIG_FILE = "config.json"

# Metrics of the Markdown tables, in order (DESIGN 2); labels as the paper names them.
TABLE_METRICS = ("episode_success", "success", "spl", "pct_speed", "collisions",
                 "min_clearance", "infeasible_rate", "steps_to_goal")
METRIC_LABELS = {"spl": "SPL", "pct_speed": "PCTSpeed", "min_clearance": "min_clearance (m)"}


def trace_extremes(record: Mapping[str, np.ndarray], agent: int
                   ) -> tuple[np.ndarray, np.ndarray]:
    """Per-parameter minimum and maximum [4] of one agent's CBF-parameter trace.

    Over the steps before the agent reached its goal (the trace that
    :func:`jcbf.plot.plot_rollout` draws: afterwards the parameters are not used), or over
    the whole episode if it never moved. Raises InputError (naming --agent) for an agent
    that is not in the record (field ``agent``).
    """
    params = np.asarray(record["cbf_params"], np.float64)  # [T, N, 4]
    n = params.shape[1]
    if isinstance(agent, bool) or not isinstance(agent, int | np.integer) or \
            not 0 <= agent < n:
        raise InputError.for_field("agent",
                                   f"must be an agent index in [0, {n - 1}], got {agent!r}")
    if params.shape[0] == 0:
        raise ValueError("the episode has no steps")
    active = ~np.asarray(record["reached"], bool)[:-1, agent]
    trace = params[active, agent] if active.any() else params[:, agent]
    return trace.min(axis=0), trace.max(axis=0)


def method_results(evaluations: Sequence[Evaluation]) -> dict[str, dict[str, Any]]:
    """results.json's "methods": per method its policy, cbf_params, seeds, mean/std of
    every metric and the per-episode values (metric -> [S])."""
    out = {}
    for ev in evaluations:
        out[ev.method] = {
            "policy": ev.policy,
            "cbf_params": None if ev.cbf_params is None else list(ev.cbf_params),
            "seeds": list(ev.seeds),
            "metrics": ev.summary,
            "per_episode": {k: np.asarray(v, np.float64).tolist()
                            for k, v in ev.metrics.items()},
        }
    return out


def format_mean_std(stat: Mapping[str, float | None]) -> str:
    """'mean ± std' with 3 and 2 significant digits ('n/a' for a missing value)."""
    mean, std = stat.get("mean"), stat.get("std")
    if mean is None or not math.isfinite(mean):
        return "n/a"
    if std is None or not math.isfinite(std):
        return f"{mean:.3g}"
    return f"{mean:.3g} ± {std:.2g}"


def format_cbf_params(theta: Sequence[float] | None) -> str:
    """'(zeta_a, zeta_o, eta_a, eta_o)' to 3 digits, or '-' when None (online, random)."""
    if theta is None:
        return "-"
    return "(" + ", ".join(f"{float(v):.3g}" for v in theta) + ")"


def metric_label(name: str) -> str:
    return METRIC_LABELS.get(name, name)


def markdown_table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    """A GitHub Markdown table; '|' inside cells is escaped."""
    if any(len(r) != len(header) for r in rows):
        raise ValueError("every row must have one cell per header column")
    esc = lambda c: str(c).replace("|", "\\|")
    lines = ["| " + " | ".join(esc(h) for h in header) + " |",
             "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(esc(c) for c in row) + " |" for row in rows]
    return "\n".join(lines) + "\n"


def metric_table_rows(summary: Mapping[str, Mapping[str, float | None]],
                      columns: Sequence[str] = TABLE_METRICS) -> list[str]:
    """The 'mean ± std' cells of one summary for the given metric columns."""
    return [format_mean_std(summary.get(c, {})) for c in columns]


def methods_table(evaluations: Sequence[Evaluation], columns: Sequence[str] = TABLE_METRICS,
                  labels: Mapping[str, str] | None = None) -> str:
    """One row per method: method, CBF parameters (fixed ones), mean ± std of `columns`."""
    labels = labels or {}
    header = ["method", "CBF parameters (" + ", ".join(CBF_PARAM_NAMES) + ")"]
    header += [metric_label(c) for c in columns]
    rows = [[labels.get(ev.method, ev.method), format_cbf_params(ev.cbf_params)]
            + metric_table_rows(ev.summary, columns) for ev in evaluations]
    return markdown_table(header, rows)


def describe_policy(policy: TrainedPolicy) -> str:
    """One sentence on where the online policy came from (for summary.md)."""
    c = policy.config
    how = {"trained": "trained here", "resumed": "trained here (resumed)",
           "loaded": f"loaded from `{policy.run_dir}`"}[policy.source]
    return (f"Online policy: {how}, {c.updates} PPO updates of {c.ppo.num_envs} x "
            f"{c.ppo.num_steps} steps on `{c.scenario or c.scenario_file}` (training seed "
            f"{c.seed}), checkpoint {policy.step}.")


def write_overall_summary(results_dir: str | Path,
                          experiments: Sequence[str] = EXPERIMENTS) -> Path:
    """results/summary.md: the summary.md of every experiment, in order, under one title
    (an experiment that has none is listed as not run)."""
    results_dir = Path(results_dir)
    parts = ["# Experiments\n",
             "Written by `make experiments` (`experiments/summary.py`); every table is mean ± "
             "std over the seeds named in its section. Each section is "
             "`results/<experiment>/summary.md`.\n"]
    for name in experiments:
        path = results_dir / name / SUMMARY_FILE
        if path.is_file():
            parts.append(path.read_text(encoding="utf-8").strip() + "\n")
        else:
            parts.append(f"## {name}\n\nNot run: no `{path}`.\n")
    return write_text(results_dir / SUMMARY_FILE, "\n".join(parts), "summary")


# The comparison tables of the fair experiments (issue 13), in order.
FAIR_METRICS = ("episode_success", "success", "spl", "pct_speed", "deep_collisions",
                "min_clearance")
FAIR_LABELS = {"episode_success": "episode success", "success": "agents reaching",
               "spl": "SPL", "pct_speed": "PCTSpeed",
               "deep_collisions": "collisions > 1 mm / episode",
               "min_clearance": "min clearance (m)"}


def causes_cell(summary: Mapping[str, Mapping[str, float]]) -> str:
    """The mean agents per episode of every failure cause but ``reached`` that occurred,
    e.g. 'deadlocked 2.4, trapped 0.5' (jcbf.rollout.causes); '-' when none did."""
    parts = [f"{c.replace('_', ' ')} {summary[f'cause_{c}']['mean']:.2g}" for c in CAUSES
             if c != "reached" and f"cause_{c}" in summary
             and summary[f"cause_{c}"]["mean"] > 0]
    return ", ".join(parts) if parts else "-"


def comparison_table(learned: LearnedRow | None, baselines: Sequence[tuple[str, Evaluation]],
                     missing: Sequence[str] = ()) -> str:
    """The table of one scenario: the learned row (mean action, then sampled; mean ± std
    across training seeds of the per-seed test means; time to quality) and the baselines
    (label, Evaluation; mean ± std over the test episodes); `missing`: baseline labels
    with nothing to play (e.g. no collision-free combination)."""
    header = ["method", "spread over", "CBF parameters (" + ", ".join(CBF_PARAM_NAMES) + ")"]
    header += [FAIR_LABELS[m] for m in FAIR_METRICS] + [f"time to {QUALITY:g} (search seeds)",
                                                        "failures (agents per episode)"]
    rows = []
    if learned is not None:
        seeds = f"{len(learned.train_seeds)} training seeds"
        ttq = format_time_to_quality(learned.quality)
        for which, label in (("mean", "online CBF (mean action)"),
                             ("sampled", "online CBF (sampled actions)")):
            rows.append([label, seeds, "learned"]
                        + metric_table_rows(learned.summary(which), FAIR_METRICS)
                        + [ttq if which == "mean" else "-",
                           causes_cell(learned.summary(which))])
    for label, ev in baselines:
        params = (format_cbf_params(ev.cbf_params) if ev.orca is None else
                  f"ORCA: horizon {ev.orca['time_horizon']:g} s, noise {ev.orca['noise']:g}")
        rows.append([label, f"{len(ev.seeds)} test episodes", params]
                    + metric_table_rows(ev.summary, FAIR_METRICS)
                    + ["-", causes_cell(ev.summary)])
    for label in missing:
        rows.append([label, "-", "none qualifies"] + ["-"] * (len(FAIR_METRICS) + 2))
    return markdown_table(header, rows)


def claim_verdict(online_success: float, online_deep: float, fixed_success: float | None,
                  fail_below: float = 0.3, quality: float = QUALITY,
                  max_deep: float = 0.1) -> str:
    """The feasibility claim on one scenario, from test means: 'holds' (the best
    collision-free fixed CBF fails, <= fail_below or none, and the online CBF reaches
    `quality` with < max_deep deep collisions per episode), 'partly' (it fails and the
    online CBF beats it, without reaching the goal), 'does not hold here', or 'not
    tested' (the fixed CBF does not fail: the scenario cannot show the claim)."""
    fixed = 0.0 if fixed_success is None else fixed_success
    if fixed > fail_below:
        return "not tested (the best collision-free fixed CBF does not fail here)"
    if online_success >= quality and online_deep < max_deep:
        return "holds"
    if online_success > fixed and online_deep < max_deep:
        return "partly"
    return "does not hold here"
