"""Benchmarks and CI speed gates (DESIGN 6); the command line is :mod:`jcbf.cli.bench`
(``python -m jcbf.bench qp|env|train|reference|all|gates``).

Throughput is in agent-steps/s (one agent's QP and step = one agent-step), or QPs/s for
the QP solvers, timed after a warm-up call, best of a few repeats, compile time apart.

* :mod:`~jcbf.bench.instances`: what the benches run on (random realistic, degenerate and
  infeasible QPs; the benchmarked environments);
* :mod:`~jcbf.bench.clarabel_qp`: the independent float64 Clarabel reference for a QP;
* :mod:`~jcbf.bench.timing`: compile, warm up, best-of-repeats timing, machine info;
* :mod:`~jcbf.bench.costs`: XLA's static cost figures of a compiled program;
* :mod:`~jcbf.bench.qp`: the batched QP solvers side by side;
* :mod:`~jcbf.bench.reference`: the research-code loop (NumPy, a QP package per agent
  per step) and :mod:`~jcbf.bench.reference_bench`, its bench;
* :mod:`~jcbf.bench.rollouts`: fixed-CBF and policy-driven rollouts against E;
* :mod:`~jcbf.bench.train`: full PPO updates, their profile and memory;
* :mod:`~jcbf.bench.ratios`: the headline ratios of a combined report;
* :mod:`~jcbf.bench.gates`: the CI speed gates (cost figures against
  ``tests/data/perf_baseline.json``, compile counts);
* :mod:`~jcbf.bench.report`: the text tables.
"""
