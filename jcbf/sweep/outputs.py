"""The sweep's output folder: sweep.json, best.json, best_rollout.npz, heatmap.png (and,
on request, best_rollout.html).

``sweep.json`` holds the mean and std of every metric per combination, ``best.json`` the
winner (:data:`BEST_CRITERION`), ``best_rollout.npz`` its first-seed episode (DESIGN 4)
and ``heatmap.png`` the grid of episode success and SPL; ``random.json`` is the
random-CBF baseline's summary on the same seeds; ``best_rollout.html``
(:data:`VIEWER_FILE`, written with ``html=True``) the best rollout's self-contained viewer
(:func:`jcbf.plot.write_viewer`).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from jcbf.common.errors import InputError
from jcbf.common.files import finite_or_none, write_json
from jcbf.config import ETA_RANGE, ZETA_RANGE
from jcbf.plot import plot_sweep_heatmap, write_viewer
from jcbf.rollout import records
from jcbf.rollout.scan import to_record
from jcbf.sweep.grid import GRID_ORDER
from jcbf.sweep.search import (
    COLLISION_TOLERANCE,
    RANKS,
    SweepResult,
    best_index,
    check_rank,
    collision_free,
)

OUTPUT_FILES = {
    "sweep": "sweep.json",
    "best": "best.json",
    "best_rollout": "best_rollout.npz",
    "heatmap": "heatmap.png",
    "config": "config.json",
}
RANDOM_FILE = "random.json"
VIEWER_FILE = "best_rollout.html"
BEST_CRITERION = ("highest mean episode_success, then highest mean spl, then lowest index")
RANK_CRITERIA = {
    "success": "among all combinations: " + BEST_CRITERION,
    "collision-free": ("among the combinations none of whose episodes overlaps deeper than "
                       "collision_tolerance (m): " + BEST_CRITERION),
}


def summary_from_entries(entries: Sequence[Mapping[str, Any]]
                         ) -> dict[str, dict[str, np.ndarray]]:
    """The :func:`~jcbf.sweep.search.sweep_summary` that a sweep.json's ``results``
    describe ({metric: {mean, std, min: [P]}}; null becomes NaN), so that a saved sweep
    can be ranked again (:func:`~jcbf.sweep.search.best_index`) without re-running it."""
    out: dict[str, dict[str, np.ndarray]] = {}
    for stat in ("mean", "std", "min"):
        for name in entries[0].get(stat, {}) if entries else ():
            values = [e[stat][name] for e in entries]
            out.setdefault(name, {})[stat] = np.array(
                [np.nan if v is None else v for v in values], np.float64)
    return out


def sweep_entries(grid: np.ndarray, summary: Mapping[str, Mapping[str, np.ndarray]]
                  ) -> list[dict[str, Any]]:
    """One JSON-ready entry per combination: index, zeta, eta, cbf_params [4], mean, std,
    min over seeds (metric -> float; a non-finite value becomes null)."""
    entries = []
    for p, theta in enumerate(np.asarray(grid, np.float64)):
        entries.append({
            "index": p,
            "zeta": float(theta[0]),
            "eta": float(theta[2]),
            "cbf_params": [float(v) for v in theta],
            "mean": {k: finite_or_none(v["mean"][p]) for k, v in summary.items()},
            "std": {k: finite_or_none(v["std"][p]) for k, v in summary.items()},
            "min": {k: finite_or_none(v["min"][p]) for k, v in summary.items()},
        })
    return entries


def write_sweep(result: SweepResult, out: str | Path, *, scenario_name: str, zetas, etas,
                zeta_range: Sequence[float] = ZETA_RANGE, eta_range: Sequence[float] = ETA_RANGE,
                solver: str = "exact", html: bool = False, rank: str = "success",
                tolerance: float = COLLISION_TOLERANCE,
                test_seeds: Sequence[int] | None = None
                ) -> tuple[list[dict[str, Any]], int | None]:
    """Write a grid sweep's outputs into `out`: sweep.json, best.json, best_rollout.npz (the
    best combination's first-seed episode; with `html`, its viewer best_rollout.html) and
    heatmap.png.

    `test_seeds`: the seeds on which the chosen combination will be tested, recorded in
    sweep.json beside the search seeds; they must not overlap the sweep's seeds (an
    InputError naming ``test_seeds``), so a baseline is never tuned on a test layout.

    `result` must come from :func:`run_sweep` on ``parameter_grid(zeta_range, eta_range,
    len(zetas), len(etas))`` (zetas, etas from :func:`grid_axes`). The best combination is
    :func:`best_index`'s by `rank` (RANKS; `tolerance` in m for "collision-free");
    sweep.json records the best by every rank. When no combination qualifies, best.json
    says so (index null) and there is no best rollout. Returns (the entries of
    :func:`sweep_entries`, the best index or None).
    """
    check_rank(rank, tolerance)
    out = Path(out)
    zetas, etas = np.asarray(zetas, np.float64), np.asarray(etas, np.float64)
    num_zeta, num_eta = zetas.size, etas.size
    if result.grid.shape[0] != num_zeta * num_eta:
        raise ValueError(f"the sweep has {result.grid.shape[0]} combinations, the axes "
                         f"{num_zeta} x {num_eta}")
    seeds = list(result.seeds)
    if test_seeds is not None:
        test_seeds = [int(s) for s in test_seeds]
        overlap = sorted(set(seeds) & set(test_seeds))
        if overlap:
            raise InputError.for_field(
                "test_seeds", f"overlap the search seeds {seeds[0]}..{seeds[-1]} (e.g. "
                f"{overlap[0]}): a baseline must not be tuned on its test layouts")
    summary = result.summary
    entries = sweep_entries(result.grid, summary)
    by_rank = {r: best_index(summary, r, tolerance) for r in RANKS}
    best = by_rank[rank]
    sweep = {
        "scenario": scenario_name,
        "seeds": seeds,
        "search_seeds": seeds,
        "test_seeds": test_seeds,
        "grid": [num_zeta, num_eta],
        "grid_order": GRID_ORDER,
        "zeta_range": [float(v) for v in zeta_range],
        "eta_range": [float(v) for v in eta_range],
        "zetas": zetas.tolist(),
        "etas": etas.tolist(),
        "solver": solver,
        "max_steps": result.num_steps,
        "compile_s": result.compile_s,
        "run_s": result.run_s,
        "episodes": result.grid.shape[0] * len(seeds),
        "memory_bytes": result.memory_bytes,
        "metrics": sorted(summary),
        "rank": rank,
        "collision_tolerance": tolerance,
        "best_index": best,
        "best_by_rank": by_rank,
        "collision_free": np.flatnonzero(collision_free(summary, tolerance)).tolist(),
        "results": entries,
    }
    write_json(out / OUTPUT_FILES["sweep"], sweep, "sweep file")
    ranking = {"rank": rank, "criterion": RANK_CRITERIA[rank],
               "collision_tolerance": tolerance, "scenario": scenario_name, "seeds": seeds}
    if best is None:
        write_json(out / OUTPUT_FILES["best"], {
            **ranking, "index": None,
            "reason": f"no combination is collision-free: every one has an episode "
                      f"overlapping deeper than {tolerance:g} m"}, "best file")
        _heatmap(summary, zetas, etas, out, None,
                 f"{scenario_name}: fixed CBF grid search, {len(seeds)} seeds ({solver}); "
                 "none collision-free")
        return entries, None
    best_entry = {**entries[best], **ranking, "rollout_seed": seeds[0]}
    write_json(out / OUTPUT_FILES["best"], best_entry, "best file")
    record = to_record(result.trajectory(best, 0), result.params)
    records.save_rollout(out / OUTPUT_FILES["best_rollout"], record)
    if html:
        theta = entries[best]
        write_viewer(record, out / VIEWER_FILE,
                     labels=[f"fixed CBF zeta {theta['zeta']:.3g}, eta {theta['eta']:.3g}"],
                     title=f"{scenario_name}: best fixed CBF, seed {seeds[0]}")
    _heatmap(summary, zetas, etas, out, divmod(best, num_eta),
             f"{scenario_name}: fixed CBF grid search, {len(seeds)} seeds ({solver})")
    return entries, best


def _heatmap(summary, zetas, etas, out: Path, best: tuple[int, int] | None, title: str):
    shape = (len(zetas), len(etas))
    plot_sweep_heatmap(zetas, etas, summary["episode_success"]["mean"].reshape(shape),
                       summary["spl"]["mean"].reshape(shape), out / OUTPUT_FILES["heatmap"],
                       best=best, title=title)


def summary_json(metrics: Mapping[str, np.ndarray]) -> dict[str, dict[str, float | None]]:
    flat = {k: np.asarray(v, np.float64).reshape(-1) for k, v in metrics.items()}
    return {"mean": {k: finite_or_none(v.mean()) for k, v in flat.items()},
            "std": {k: finite_or_none(v.std()) for k, v in flat.items()}}
