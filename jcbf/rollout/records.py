"""The rollout file (DESIGN section 4): the project's public record of one episode.

A rollout file is an ``.npz`` with the keys of :data:`ROLLOUT_KEYS` and, when a policy
declared outputs beyond the gains (:mod:`jcbf.model.cbf_params`), their DESIGN-4 keys
(:data:`jcbf.model.cbf_params.RECORD_OUTPUTS`); nothing else. It is
written atomically (temporary file, then rename), so an interrupted write never leaves a
half-written file under the final name.
"""

from __future__ import annotations

import os
import zipfile
from pathlib import Path

import numpy as np

from jcbf.common.errors import InputError
from jcbf.common.files import atomic_write
from jcbf.model.cbf_params import RECORD_OUTPUTS

# key -> (rank, dtype kind); shapes are checked against each other in `validate_record`.
ROLLOUT_KEYS: dict[str, tuple[int, str]] = {
    "positions": (3, "f"),  # [T+1, N, 2]
    "controls": (3, "f"),  # [T, N, 2]
    "cbf_params": (3, "f"),  # [T, N, 4]
    "feasible": (2, "b"),  # [T, N]
    "reached": (2, "b"),  # [T+1, N]
    "goals": (2, "f"),  # [N, 2]
    "obstacles": (2, "f"),  # [M, 2]
    "agent_radii": (1, "f"),  # [N]
    "obstacle_radii": (1, "f"),  # [M]
    "dt": (0, "f"),
    "u_max": (0, "f"),
    "sigma": (0, "f"),
    "xi": (0, "f"),
    "eps": (0, "f"),
    "goal_tol": (0, "f"),
}


# DESIGN 4's optional scalar string keys and the values they may take.
CONTROLLERS = ("clf_cbf_qp", "orca")
NEIGHBOUR_MODELS = ("velocity", "reciprocal")
OPTIONAL_STRINGS: dict[str, tuple[str, ...]] = {"controller": CONTROLLERS,
                                                "neighbour_model": NEIGHBOUR_MODELS}


def controller_of(record: dict[str, np.ndarray]) -> str:
    """The method that produced a record (DESIGN 4's ``controller``; ``clf_cbf_qp`` when
    absent): only a ``clf_cbf_qp`` record has QPs to re-solve."""
    return str(record["controller"]) if "controller" in record else "clf_cbf_qp"


def validate_record(record: dict[str, np.ndarray]) -> None:
    """Raise InputError if `record` does not have exactly the DESIGN keys and shapes
    (its optional output and string keys included)."""
    missing = sorted(set(ROLLOUT_KEYS) - set(record))
    extra = sorted(set(record) - set(ROLLOUT_KEYS) - set(RECORD_OUTPUTS)
                   - set(OPTIONAL_STRINGS))
    if missing:
        raise InputError(f"rollout record is missing keys {missing}")
    if extra:
        raise InputError(f"rollout record has unknown keys {extra}")
    for key, allowed in OPTIONAL_STRINGS.items():
        if key in record:
            value = np.asarray(record[key])
            if value.ndim != 0 or value.dtype.kind != "U" or str(value) not in allowed:
                raise InputError(f"rollout key '{key}' must be one of {allowed} (a scalar "
                                 f"string), got {value!r}")
    for key, (rank, kind) in ROLLOUT_KEYS.items():
        arr = np.asarray(record[key])
        if arr.ndim != rank:
            raise InputError(f"rollout key '{key}' must have rank {rank}, got shape {arr.shape}")
        if kind == "b" and arr.dtype != np.bool_:
            raise InputError(f"rollout key '{key}' must be boolean, got {arr.dtype}")
        if kind == "f" and not np.issubdtype(arr.dtype, np.floating):
            raise InputError(f"rollout key '{key}' must be floating point, got {arr.dtype}")
    t1, n, _ = record["positions"].shape
    m = record["obstacles"].shape[0]
    expected = {
        "positions": (t1, n, 2),
        "controls": (t1 - 1, n, 2),
        "cbf_params": (t1 - 1, n, 4),
        "feasible": (t1 - 1, n),
        "reached": (t1, n),
        "goals": (n, 2),
        "obstacles": (m, 2),
        "agent_radii": (n,),
        "obstacle_radii": (m,),
    }
    for key, (per, trailing) in RECORD_OUTPUTS.items():
        if key not in record:
            continue
        arr = np.asarray(record[key])
        lead = (t1 - 1, n)
        ok = (np.issubdtype(arr.dtype, np.floating) and arr.shape[:2] == lead
              and (arr.shape[2:] == trailing if per == "agent"
                   else arr.ndim == 3 + len(trailing) and arr.shape[3:] == trailing))
        if not ok:
            want = lead + trailing if per == "agent" else lead + ("K",) + trailing
            raise InputError(f"rollout key '{key}' must be floating point of shape {want}, "
                             f"got {arr.dtype} {tuple(arr.shape)}")
    for key, shape in expected.items():
        if tuple(record[key].shape) != shape:
            raise InputError(
                f"rollout key '{key}' must have shape {shape}, got {tuple(record[key].shape)}"
            )


def save_rollout(path: str | os.PathLike, record: dict[str, np.ndarray]) -> Path:
    """Validate and write `record` to `path` atomically. Returns the path."""
    record = {k: np.asarray(v) for k, v in record.items()}
    validate_record(record)
    path = Path(path)
    if path.suffix != ".npz":
        raise InputError(f"rollout output '{path}' must end in .npz")
    return atomic_write(path, lambda fh: np.savez(fh, **record), "rollout file")


def load_rollout(path: str | os.PathLike) -> dict[str, np.ndarray]:
    """Read and validate a rollout file."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"rollout file '{path}' does not exist")
    try:
        with np.load(path, allow_pickle=False) as data:
            record = {k: data[k] for k in data.files}
    except (OSError, ValueError, zipfile.BadZipFile) as err:
        raise InputError(f"rollout file '{path}' is not a readable .npz: {err}") from None
    validate_record(record)
    return record
