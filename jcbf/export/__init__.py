"""An exported controller: one robot's command (policy + QP) as a ``jax.export``
artifact that runs without jcbf, flax, optax or orbax (README, Robot controller,
"Exported controller").

* :mod:`~jcbf.export.artifact`: :func:`export_controller` writes a folder from a
  :class:`jcbf.robot.RobotController`: ``controller.jax`` (the serialised function, the
  network weights baked in as constants), ``schema.json`` (inputs, outputs, units,
  sizes, padding rule, provenance) and ``loader.py``;
* :mod:`~jcbf.export.loader`: reads such a folder with jax, numpy and the standard
  library alone (the same file is copied into every artifact, so the folder is
  self-contained), checks and pads a plain-dict observation, returns a dict command, and
  serves JSON lines (``python loader.py``).

``python -m jcbf.export`` is the command line (:mod:`jcbf.cli.export`).

Layering: jcbf.export sits above jcbf.robot (it exports a RobotController) and below
jcbf.bench (which times the exported function) and jcbf.cli. This ``__init__`` imports
nothing, so that ``import jcbf.export.loader`` loads jax and numpy only;
:func:`export_controller` is resolved on first use.
"""

from __future__ import annotations

__all__ = ["export_controller"]


def __getattr__(name: str):
    # Lazy: the exporter imports jcbf.robot (flax, the model); the loader must not.
    if name == "export_controller":
        from jcbf.export.artifact import export_controller

        return export_controller
    raise AttributeError(f"module 'jcbf.export' has no attribute {name!r}")
