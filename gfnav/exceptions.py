"""The one exception type for bad user input (the CLI turns it into exit code 2); the checks are in gfnav.validation."""

from __future__ import annotations

import os


class InputError(ValueError):
    """Bad input: names the source (file), the place (line or key) and what is wrong."""

    def __init__(self, message: str, source: str | os.PathLike | None = None, where: str | None = None):
        self.message = message
        self.source = None if source is None else str(source)
        self.where = where
        super().__init__(str(self))

    def __str__(self) -> str:
        head = ": ".join(part for part in (self.source, self.where) if part)
        return f"{head}: {self.message}" if head else self.message

    def located(self, source: str | None = None, where: str | None = None) -> InputError:
        """The same error with the file and/or place filled in where still missing."""
        return InputError(self.message, self.source or source, self.where or where)

