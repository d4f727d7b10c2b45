"""Input errors that name what was wrong.

Library code raises :class:`InputError` (a ``ValueError``) whose message names the
*field* at fault (``num_seeds must be an integer >= 1, got 0``). Only the CLI layer
(:mod:`jcbf.cli`) knows flags: it maps an error's field to the flag that set it and
prints one line (``error: --seeds must be an integer >= 1, got 0``) with exit status 2.
"""

from __future__ import annotations


class InputError(ValueError):
    """Bad input. The message is one line that names the field, index or flag.

    ``field`` (optional) is the library name of the value at fault and ``detail`` the
    rest of the message, so that ``str(err) == f"{field}{sep}{detail}"``; the CLI layer
    rewrites it as ``f"{flag}{sep}{detail}"``.
    """

    def __init__(self, message: str, *, field: str | None = None, detail: str | None = None,
                 sep: str = " "):
        super().__init__(message)
        self.field = field
        self.detail = detail
        self.sep = sep

    @classmethod
    def for_field(cls, field: str, detail: str, sep: str = " ") -> InputError:
        """The error ``"<field><sep><detail>"``, e.g. ``for_field("seed", "must be >= 0")``
        or ``for_field("run", "'x' is not a folder", sep=": ")``."""
        return cls(f"{field}{sep}{detail}", field=field, detail=detail, sep=sep)

    def renamed(self, name: str) -> InputError:
        """The same error with its field called `name` (a flag, say)."""
        if self.field is None:
            return self
        return InputError.for_field(name, self.detail, self.sep)
