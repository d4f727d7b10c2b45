"""The paper's experiments as library code, shared by the thin scripts in
``experiments/`` (``poc.py``, Fig. 2; ``feasibility.py``, Fig. 4; ``generalization.py``,
Fig. 5; ``summary.py``; ``make experiments``).

* :mod:`~jcbf.paper.scale`: :class:`Scale` (training size, seeds, grid, episode cap) with
  the CPU-friendly defaults :data:`CPU_SCALE` and the smoke-test ones :data:`QUICK_SCALE`;
  their flags are in :mod:`jcbf.cli.experiments`;
* :mod:`~jcbf.paper.runs`: :func:`train_or_load` trains a run folder (the layout of
  ``python -m jcbf.train``), resumes it when it is an interrupted run of the same config,
  or loads it when it is complete; :func:`load_run` loads any run folder as it is;
* :mod:`~jcbf.paper.methods`: the methods on shared seeds, each an :class:`Evaluation`;
* :mod:`~jcbf.paper.seeds`: the search (1000..), test (0..) and training seeds;
* :mod:`~jcbf.paper.fixed`: the best fixed CBF by both rankings, searched on the search
  seeds and tested on the test seeds;
* :mod:`~jcbf.paper.learned`: a learned row, several training seeds, learning curves on
  the search seeds, mean and sampled test evaluations, time to 0.9 success;
* :mod:`~jcbf.paper.reports`: results.json, Markdown tables, Fig. 2's trace extremes,
  results/summary.md.
"""

from jcbf.common.files import plain_json as jsonable
from jcbf.common.files import write_json, write_text
from jcbf.paper import fixed, learned
from jcbf.paper.fixed import FIXED_METHODS, FixedBaselines, fixed_baselines
from jcbf.paper.learned import (
    QUALITY,
    LearnedRow,
    across_seeds,
    evaluate_learned,
    format_time_to_quality,
    learned_row,
    plot_curves,
    train_learned_row,
)
from jcbf.paper.methods import (
    Evaluation,
    evaluate_fixed,
    evaluate_online,
    evaluate_orca,
    evaluate_random,
    evaluation_from_sweep,
    experiment_env_params,
    level_summary,
    perception_metrics,
    write_evaluation,
)
from jcbf.paper.reports import (
    CONFIG_FILE,
    EXPERIMENTS,
    FAIR_LABELS,
    FAIR_METRICS,
    METRIC_LABELS,
    RESULTS_FILE,
    SUMMARY_FILE,
    TABLE_METRICS,
    claim_verdict,
    comparison_table,
    describe_policy,
    format_cbf_params,
    format_mean_std,
    markdown_table,
    method_results,
    methods_table,
    metric_label,
    metric_table_rows,
    trace_extremes,
    write_overall_summary,
)
from jcbf.paper.runs import TrainedPolicy, load_run, log, seed_run_dirs, train_or_load
from jcbf.paper.scale import CPU_SCALE, QUICK_SCALE, Scale, train_config
from jcbf.paper.seeds import (
    SEARCH_FIRST_SEED,
    TEST_FIRST_SEED,
    TRAIN_SEEDS,
    check_disjoint,
    split_seeds,
)
from jcbf.runs import config_differences

__all__ = [
    "FIXED_METHODS", "QUALITY", "SEARCH_FIRST_SEED", "TEST_FIRST_SEED", "TRAIN_SEEDS",
    "FixedBaselines", "LearnedRow",
    "fixed", "learned", "across_seeds", "check_disjoint", "evaluate_learned",
    "fixed_baselines", "format_time_to_quality", "learned_row", "plot_curves",
    "split_seeds", "train_learned_row",
    "FAIR_LABELS", "FAIR_METRICS", "claim_verdict", "comparison_table",
    "CONFIG_FILE", "CPU_SCALE", "EXPERIMENTS", "METRIC_LABELS", "QUICK_SCALE", "RESULTS_FILE",
    "SUMMARY_FILE", "TABLE_METRICS", "Evaluation", "Scale", "TrainedPolicy",
    "config_differences", "describe_policy", "evaluate_fixed", "evaluate_online",
    "evaluate_orca", "evaluate_random", "evaluation_from_sweep", "experiment_env_params",
    "format_cbf_params",
    "format_mean_std", "jsonable", "load_run", "log", "markdown_table", "method_results",
    "level_summary", "methods_table", "metric_label", "metric_table_rows",
    "perception_metrics",
    "seed_run_dirs", "trace_extremes", "train_config",
    "train_or_load", "write_evaluation", "write_json", "write_overall_summary", "write_text",
]
