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
            where.append(_one_line(self.file, 200))
        if self.column is not None:
            where.append(f"column '{_one_line(self.column)}'")
        if self.row is not None:
            where.append(f"row {self.row}")
        if self.time is not None:
            where.append(f"t = {self.time:.4g} s")
        text = (": ".join([", ".join(where), self.reason]) if where else self.reason)
        if self.hint:
            text += f" ({_one_line(self.hint, 120)})"
        # The contract is a one-line error: a damaged header can make a whole file body one "column name",
        # and any text quoted from a user file may carry line breaks.
        return _one_line(text, 1000)


def _one_line(text: object, limit: int = 40) -> str:
    """``text`` with control characters escaped (so it stays on one line) and cut to ``limit`` characters."""
    s = str(text)
    if any(ord(c) < 32 or ord(c) == 127 for c in s):
        s = "".join(c if 32 <= ord(c) != 127 else repr(c)[1:-1] for c in s)
    return s if len(s) <= limit else s[: limit - 1] + "…"


class OutputError(HanddynError):
    """An output location that cannot be written, or that exists and needs ``--force``."""


class ModelFileError(InputError):
    """A model-parameter file that is unreadable, incomplete or non-physical."""


class InternalError(HanddynError):
    """An internal invariant that failed (e.g. a writer handed values its caller should have declared or
    handled): a bug in handdyn, not a fault of the user's input, hence exit code 1 and a message saying so."""

    exit_code = 1

    def __init__(self, message: str):
        self.reason = message
        super().__init__(_one_line(f"{message} (an internal check failed: this is a bug in handdyn, not a fault "
                                   "of the input; please report it)", 1000))


class NumericalError(HanddynError):
    """A computation that failed numerically (diverged, infeasible) where no partial answer is acceptable."""

    exit_code = 3
