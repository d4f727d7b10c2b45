"""XLA's static cost figures of a compiled program: flops, transcendentals, bytes
accessed (its cost analysis) and the size of its optimised HLO.

They come from the executable alone, without running it, so on one jax/jaxlib version they
are identical on every run: the ``qp`` bench reports flops per QP from them and the CI
speed gates (:mod:`jcbf.bench.gates`) compare them with a committed baseline.
"""

from __future__ import annotations

from typing import Any


def cost_analyses(compiled) -> list[dict[str, Any]]:
    """``compiled.cost_analysis()`` as a list of dicts: it is a dict on recent jax and a
    list of dicts (one per computation) on older ones."""
    analysis = compiled.cost_analysis()
    if analysis is None:
        return []
    if isinstance(analysis, dict):
        return [analysis]
    return list(analysis)


def flops_per_item(compiled, batch: int) -> float | None:
    """The first computation's flops divided by `batch`; None when XLA gives none."""
    analyses = cost_analyses(compiled)
    flops = (analyses[0] if analyses else {}).get("flops")
    return None if flops is None else float(flops) / batch


def hlo_op_count(hlo_text: str) -> int:
    """Instructions in an HLO module's text (one ``name = op(...)`` line each)."""
    return sum(1 for line in hlo_text.splitlines() if " = " in line)


def cost_figures(compiled) -> dict[str, float]:
    """XLA's cost analysis of an executable (flops, transcendentals, bytes accessed, each
    summed over its computations) and the number of instructions in its optimised HLO."""
    analyses = cost_analyses(compiled)
    out = {}
    for key, name in (("flops", "flops"), ("transcendentals", "transcendentals"),
                      ("bytes accessed", "bytes_accessed")):
        out[name] = float(sum(float(a.get(key, 0.0)) for a in analyses))
    out["hlo_ops"] = float(hlo_op_count(compiled.as_text()))
    return out
