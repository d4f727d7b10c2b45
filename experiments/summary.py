"""results/summary.md: the summaries of the paper's experiments, in one file.

    python experiments/summary.py [--results results]

Concatenates RESULTS/<name>/summary.md of every experiment in jcbf.paper.EXPERIMENTS
(poc, feasibility, generalization, box_singularity, robustness: written by the scripts of
those names) under one title into RESULTS/summary.md; an experiment without a summary is
listed as not run. The last step of `make experiments`.
"""

from __future__ import annotations

import sys

from jcbf import paper as ex
from jcbf.cli import experiments as excli
from jcbf.cli.common import cli_main


@cli_main
def main(argv: list[str] | None = None) -> int:
    parser = excli.ExperimentParser(prog="python experiments/summary.py",
                                 description=__doc__.split("\n\n")[0])
    parser.add_argument("--results", default="results",
                        help="folder holding the experiments' folders (default results)")
    args = parser.parse_args(argv)
    print(ex.write_overall_summary(args.results))
    return 0


if __name__ == "__main__":
    sys.exit(main())
