"""Baselines from outside the CLF-CBF family, run on jcbf's own layouts and scored by
jcbf's metrics (DESIGN 2) and failure causes.

* :mod:`~jcbf.baselines.orca`: ORCA (optimal reciprocal collision avoidance; van den Berg,
  Guy, Lin and Manocha, "Reciprocal n-body collision avoidance", ISRR 2009) through RVO2's
  Python bindings ``pyrvo``, an optional extra: ``pip install -e '.[baselines]'``.
"""
