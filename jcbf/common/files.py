"""Atomic file output: a file appears under its final name complete, or not at all."""

from __future__ import annotations

import os
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import BinaryIO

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
