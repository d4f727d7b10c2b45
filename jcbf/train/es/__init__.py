"""Evolution strategies on the deployed (mean-action) controller (``--algo es``), after
Salimans et al. 2017; see :mod:`jcbf.train.es.update`."""

from jcbf.train.es.update import (
    PERTURBED,
    ascent_direction,
    centred_ranks,
    compile_es_update,
    compiled_es_update,
    es_update,
    fitness,
    geodesic_fields,
    geodesic_remaining,
    init_es_runner,
    resolve_horizon,
)

__all__ = [
    "PERTURBED", "ascent_direction", "centred_ranks", "compile_es_update",
    "compiled_es_update", "es_update", "fitness", "geodesic_fields", "geodesic_remaining",
    "init_es_runner", "resolve_horizon",
]
