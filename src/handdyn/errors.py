"""Errors that reach the user as one clear line (file, column, row or time) and a non-zero exit code."""

from __future__ import annotations

from pathlib import Path


class HanddynError(Exception):
    """Base class of every error handdyn reports to users without a traceback."""

    exit_code = 2


class InputError(HanddynError):
    """Bad user input: names the place (file, column, row/time) and what is wrong with it."""

    def __init__(self, message: str, *, file: str | Path | None = None, column: str | None = None,
                 row: int | None = None, time: float | None = None, hint: str | None = None):
        self.file = str(file) if file is not None else None
        self.column = column
        self.row = row
        self.time = time
        self.reason = message
        self.hint = hint
        super().__init__(self._format())

    def _format(self) -> str:
        where = []
        if self.file:
            where.append(self.file)
        if self.column is not None:
            where.append(f"column '{self.column}'")
        if self.row is not None:
            where.append(f"row {self.row}")
        if self.time is not None:
            where.append(f"t = {self.time:.4g} s")
        text = (": ".join([", ".join(where), self.reason]) if where else self.reason)
        if self.hint:
            text += f" ({self.hint})"
        return text


class OutputError(HanddynError):
    """An output location that cannot be written, or that exists and needs ``--force``."""


class ModelFileError(InputError):
    """A model-parameter file that is unreadable, incomplete or non-physical."""


class NumericalError(HanddynError):
    """A computation that failed numerically (diverged, infeasible) where no partial answer is acceptable."""

    exit_code = 3
