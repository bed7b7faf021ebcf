"""The one exception type for bad user input (the CLI turns it into exit code 2), and the shared value check."""

from __future__ import annotations

import numpy as np


class InputError(ValueError):
    """Bad input: names the source (file), the place (line or key) and what is wrong."""

    def __init__(self, message: str, source: str | None = None, where: str | None = None):
        self.message = message
        self.source = source
        self.where = where
        super().__init__(str(self))

    def __str__(self) -> str:
        head = ": ".join(part for part in (self.source, self.where) if part)
        return f"{head}: {self.message}" if head else self.message

    def located(self, source: str | None = None, where: str | None = None) -> InputError:
        """The same error with the file and/or place filled in where still missing."""
        return InputError(self.message, self.source or source, self.where or where)


def check_vector(value: object, size: int, where: str, source: str | None = None) -> np.ndarray:
    """A parsed TOML value as a float array of ``size`` finite numbers, else InputError at ``where``."""
    if (not isinstance(value, list) or len(value) != size
            or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value)):
        raise InputError(f"must be a list of {size} numbers", source=source, where=where)
    out = np.array(value, dtype=float)
    if not np.isfinite(out).all():
        raise InputError("must be finite numbers", source=source, where=where)
    return out
