"""The best fixed CBF of an experiment, chosen fairly: grid-searched on the *search* seeds
and tested on the disjoint *test* seeds, by both rankings of :mod:`jcbf.sweep`.

* ``best_fixed``: the collision-free ranking (the experiments' choice): among the
  combinations none of whose search episodes overlaps deeper than 1 mm, the highest
  episode success, then SPL;
* ``best_fixed_success``: the success ranking (the paper's, as far as it says): the
  highest episode success, then SPL, colliding or not.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from pathlib import Path

from jcbf import sweep
from jcbf.config import ControllerConfig
from jcbf.paper.methods import Evaluation, evaluate_fixed
from jcbf.paper.runs import log
from jcbf.scenarios import Scenario

# method name -> the sweep ranking that chooses it
FIXED_METHODS = {"best_fixed": "collision-free", "best_fixed_success": "success"}


@dataclasses.dataclass(frozen=True)
class FixedBaselines:
    """The search (sweep result and the best index by every ranking; None when no
    combination qualifies) and the chosen combinations' test evaluations by method."""

    search: sweep.SweepResult
    best_by_rank: dict[str, int | None]
    tested: dict[str, Evaluation]

    def results(self) -> dict:
        """JSON-ready: search seeds, the best index and parameters by ranking, and the
        search-seed means of the chosen combinations."""
        summary = self.search.summary
        out = {"search_seeds": list(self.search.seeds), "rankings": {}}
        for method, rank in FIXED_METHODS.items():
            index = self.best_by_rank[rank]
            out["rankings"][method] = {
                "rank": rank, "criterion": sweep.RANK_CRITERIA[rank], "index": index,
                "cbf_params": None if index is None else self.search.grid[index].tolist(),
                "search_means": None if index is None else {
                    k: float(v["mean"][index]) for k, v in summary.items()}}
        return out


def search_grid(scenario: Scenario, grid_size: tuple[int, int], search_seeds: Sequence[int],
                controller: ControllerConfig, max_steps: int | None = None
                ) -> tuple[sweep.SweepResult, dict[str, int | None]]:
    """The grid search on `search_seeds` and its best index by every ranking (None when
    no combination qualifies)."""
    grid = sweep.parameter_grid(num_zeta=grid_size[0], num_eta=grid_size[1])
    result = sweep.run_sweep(scenario, grid, search_seeds, controller, max_steps, log=log)
    return result, {rank: sweep.best_index(result.summary, rank) for rank in sweep.RANKS}


def fixed_baselines(scenario: Scenario, name: str, grid_size: tuple[int, int],
                    search_seeds: Sequence[int], test_seeds: Sequence[int],
                    controller: ControllerConfig, out_dir: str | Path,
                    max_steps: int | None = None) -> FixedBaselines:
    """Grid-search `scenario` on `search_seeds` (outputs in `out_dir`, sweep.json with both
    seed ranges), then play the best combination of each ranking on `test_seeds`."""
    zetas, etas = sweep.grid_axes(num_zeta=grid_size[0], num_eta=grid_size[1])
    result, by_rank = search_grid(scenario, grid_size, search_seeds, controller, max_steps)
    sweep.write_sweep(result, out_dir, scenario_name=name, zetas=zetas, etas=etas,
                      solver=controller.solver.name, rank="collision-free",
                      test_seeds=test_seeds)
    chosen = {method: result.grid[by_rank[rank]] for method, rank in FIXED_METHODS.items()
              if by_rank[rank] is not None}
    tested = (evaluate_fixed(scenario, chosen, test_seeds, controller, max_steps)
              if chosen else {})
    return FixedBaselines(search=result, best_by_rank=by_rank, tested=tested)
