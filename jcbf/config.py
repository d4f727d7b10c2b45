"""Typed configuration with the paper's defaults (DESIGN section 1).

Two kinds of configuration live here:

* frozen dataclasses (:class:`ControllerConfig`, :class:`SolverConfig`) are plain Python,
  hashable, and safe to close over or mark static under ``jit``;
* :class:`EnvParams` (in :mod:`jcbf.model.env`) carries the same floats as arrays, so that a
  parameter sweep is a ``vmap``.
"""

from __future__ import annotations

import dataclasses
import json
import math
from typing import Any

# CBF parameter ranges (DESIGN 1): zeta in [0.1, 10], eta in [1, 2].
ZETA_RANGE = (0.1, 10.0)
ETA_RANGE = (1.0, 2.0)
# Order of the four CBF parameters everywhere in the project (arrays [..., 4]).
CBF_PARAM_NAMES = ("zeta_a", "zeta_o", "eta_a", "eta_o")

SOLVERS = ("osqp", "exact")
# How an agent's CBF row treats a neighbouring agent (ControllerConfig.neighbour_model).
NEIGHBOUR_MODELS = ("velocity", "reciprocal")


@dataclasses.dataclass(frozen=True)
class SolverConfig:
    """Which QP solver to use and its settings. Static under jit (hashable).

    ``exact`` (the default) is the finite active-set solver of :mod:`jcbf.model.qp.exact`;
    ``osqp`` is jaxopt's BoxOSQP, the generic reference. ``tol``, ``maxiter`` and
    ``check_infeasibility`` apply to osqp only.
    """

    name: str = "exact"
    tol: float = 1e-3
    maxiter: int = 4000
    check_infeasibility: bool = True

    def __post_init__(self):
        if self.name not in SOLVERS:
            raise ValueError(f"solver must be one of {SOLVERS}, got {self.name!r}")


@dataclasses.dataclass(frozen=True)
class ControllerConfig:
    """Constants of the model (DESIGN 1); defaults reproduce the paper.

    Units: metres, seconds, metres per second.
    """

    dt: float = 0.05  # s per step
    u_max: float = 0.5  # m/s, per axis
    sigma: float = 2.0  # m, sensing radius
    xi: float = 10.0  # slack weight in the QP objective
    eps: float = 1.0  # CLF decay rate
    goal_tol: float = 0.1  # m
    beta: float = 1.0  # weight of the infeasibility penalty in the reward
    # Optional shaping (DESIGN 1), off in the paper's reward: subtracted from an agent's
    # reward on every step that ends with it overlapping another agent or an obstacle.
    collision_penalty: float = 0.0
    # "velocity" (DESIGN 1, the paper): agent i predicts that neighbour j keeps its last
    # velocity v_j and takes the whole barrier decrease, 2 (p_i - p_j)^T (u_i - v_j) >=
    # -zeta_a h^eta_a. "reciprocal": no prediction, each agent of a pair takes half,
    # 2 (p_i - p_j)^T u_i >= -zeta_a h^eta_a / 2 (the switchable remedy of README, Safety).
    neighbour_model: str = "velocity"
    solver: SolverConfig = dataclasses.field(default_factory=SolverConfig)

    def __post_init__(self):
        for name in ("dt", "u_max", "sigma", "xi", "eps", "goal_tol"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a positive finite number, got {value}")
        if not (math.isfinite(self.beta) and self.beta >= 0):
            raise ValueError(f"beta must be a non-negative finite number, got {self.beta}")
        if self.neighbour_model not in NEIGHBOUR_MODELS:
            raise ValueError(f"neighbour_model must be one of {NEIGHBOUR_MODELS}, "
                             f"got {self.neighbour_model!r}")
        if not (math.isfinite(self.collision_penalty) and self.collision_penalty >= 0):
            raise ValueError("collision_penalty must be a non-negative finite number, "
                             f"got {self.collision_penalty}")


def to_jsonable(obj: Any) -> Any:
    """A resolved config as plain JSON data (nested dataclasses become dicts)."""
    if dataclasses.is_dataclass(obj):
        return {f.name: to_jsonable(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, (list, tuple)):
        return [to_jsonable(v) for v in obj]
    return obj


def dump_config(obj: Any) -> str:
    return json.dumps(to_jsonable(obj), indent=2, sort_keys=True)
