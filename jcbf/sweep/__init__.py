"""The fixed-CBF baseline: the best fixed (zeta, eta) by exhaustive grid search (paper,
Sec. V), and the random-CBF baseline on the same seeds.

* :mod:`~jcbf.sweep.grid`: the parameter grid (the paper's 10 x 10 by default);
* :mod:`~jcbf.sweep.search`: every combination x seed in one compiled call; ranking;
* :mod:`~jcbf.sweep.outputs`: sweep.json, best.json, best_rollout.npz, heatmap.png (and
  the best rollout's viewer, best_rollout.html, on request).

The command line is :mod:`jcbf.cli.sweep` (``python -m jcbf.sweep``).
"""

from jcbf.sweep.grid import DEFAULT_GRID, GRID_ORDER, grid_axes, parameter_grid
from jcbf.sweep.outputs import (
    BEST_CRITERION,
    OUTPUT_FILES,
    RANDOM_FILE,
    RANK_CRITERIA,
    VIEWER_FILE,
    summary_from_entries,
    summary_json,
    sweep_entries,
    write_sweep,
)
from jcbf.sweep.search import (
    COLLISION_TOLERANCE,
    RANKS,
    RandomResult,
    SweepResult,
    best_index,
    check_rank,
    collision_free,
    run_random_baseline,
    run_sweep,
    sweep_summary,
)

DEFAULT_SEEDS = 20  # the paper's "20 random initializations"

__all__ = [
    "BEST_CRITERION", "COLLISION_TOLERANCE", "RANKS", "RANK_CRITERIA", "check_rank",
    "collision_free", "summary_from_entries", "DEFAULT_GRID", "DEFAULT_SEEDS", "GRID_ORDER",
    "OUTPUT_FILES",
    "RANDOM_FILE", "RandomResult", "SweepResult", "best_index", "grid_axes", "parameter_grid",
    "run_random_baseline", "run_sweep", "summary_json", "sweep_entries", "sweep_summary",
    "VIEWER_FILE", "write_sweep",
]
