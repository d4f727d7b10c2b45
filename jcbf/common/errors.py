"""User-facing input errors and the CLI wrapper that reports them.

Every command-line entry point runs through :func:`cli_main`: an :class:`InputError`
becomes one line on stderr (``error: <message>``) and exit status 2, with no traceback.
Anything else is a bug and keeps its traceback.
"""

from __future__ import annotations

import functools
import sys
from collections.abc import Callable


class InputError(ValueError):
    """Bad user input. The message is one line that names the field, index or flag."""


EXIT_INPUT_ERROR = 2


def cli_main(fn: Callable[..., int | None]) -> Callable[..., int]:
    """Wrap a CLI ``main(argv)`` so that input errors exit 2 with a one-line message."""

    @functools.wraps(fn)
    def wrapper(*args, **kwargs) -> int:
        try:
            code = fn(*args, **kwargs)
        except InputError as err:
            print(f"error: {err}", file=sys.stderr)
            return EXIT_INPUT_ERROR
        return 0 if code is None else int(code)

    return wrapper
