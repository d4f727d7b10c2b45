"""Atomic file output (a file appears under its final name complete, or not at all), and
the one JSON writer every output uses."""

from __future__ import annotations

import json
import math
import os
import tempfile
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np

from jcbf.common.errors import InputError


def atomic_write(path: str | os.PathLike, write: Callable[[BinaryIO], None],
                 what: str = "file") -> Path:
    """Call `write(fh)` on a temporary file beside `path`, then rename it into place.

    The parent folder is created if needed. An OSError becomes an InputError naming
    `what` and the path; an interruption leaves no partial file under `path`.
    """
    path = Path(path)
    parent = path.parent
    try:
        parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=parent)
    except OSError as err:
        raise InputError(f"cannot write {what} '{path}': {err.strerror}") from None
    try:
        # mkstemp creates the file 0600; give it the permissions an open() would.
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        with os.fdopen(fd, "wb") as fh:
            write(fh)
        os.replace(tmp, path)
    except OSError as err:
        Path(tmp).unlink(missing_ok=True)
        raise InputError(f"cannot write {what} '{path}': {err.strerror}") from None
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def check_writable(path: str | os.PathLike, what: str = "file") -> None:
    """Fail early (before a long run) if a file cannot be created beside `path`."""
    parent = Path(path).parent
    try:
        parent.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=parent, prefix=".probe.", delete=True):
            pass
    except OSError as err:
        raise InputError(f"cannot write {what} '{path}': {err.strerror}") from None


def write_text(path: str | os.PathLike, text: str, what: str = "file") -> Path:
    """Write `text` (UTF-8) to `path` atomically (:func:`atomic_write`)."""
    return atomic_write(path, lambda fh: fh.write(text.encode("utf-8")), what)


def finite_or_none(x) -> float | None:
    """`x` as a float, or None when it is NaN or infinite (JSON has no NaN)."""
    x = float(x)
    return x if math.isfinite(x) else None


def plain_json(data: Any) -> Any:
    """Nested data as plain JSON values: mappings with string keys, NumPy scalars and
    arrays as numbers and lists, non-finite floats as None, paths as strings."""
    if isinstance(data, Mapping):
        return {str(k): plain_json(v) for k, v in data.items()}
    if isinstance(data, list | tuple):
        return [plain_json(v) for v in data]
    if isinstance(data, np.ndarray):
        return plain_json(data.tolist())
    if isinstance(data, bool | np.bool_):
        return bool(data)
    if isinstance(data, int | np.integer):
        return int(data)
    if isinstance(data, float | np.floating):
        return finite_or_none(data)
    if isinstance(data, Path):
        return str(data)
    return data


def write_json(path: str | os.PathLike, data: Any, what: str = "file", *,
               sort_keys: bool = True) -> Path:
    """Write `data` (:func:`plain_json` of it) as indented JSON with a final newline,
    atomically. NaN never reaches the file (it becomes null)."""
    text = json.dumps(plain_json(data), indent=2, sort_keys=sort_keys, allow_nan=False) + "\n"
    return write_text(path, text, what)
