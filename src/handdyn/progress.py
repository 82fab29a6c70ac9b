"""Progress reporting for long commands: a rich progress bar (counts, ETA), JSON lines for scripts, or nothing.

``Progress(total, description, mode)`` with mode ``"bar"`` (default on a terminal or not), ``"json"`` (one JSON
object per line on stderr: ``{"event": "progress", "done": 3, "total": 10, "task": ..., "elapsed_s": ...}``)
or ``"quiet"``.
"""

from __future__ import annotations

import json
import logging
import sys
import time

log = logging.getLogger("handdyn")


def configure_logging(verbose: int = 0) -> None:
    """``-v`` -> INFO, ``-vv`` -> DEBUG on stderr; default WARNING."""
    level = logging.WARNING if verbose <= 0 else logging.INFO if verbose == 1 else logging.DEBUG
    logging.basicConfig(level=level, format="%(levelname)s %(name)s: %(message)s", stream=sys.stderr, force=True)


class Progress:
    """Context manager around one counted job."""

    def __init__(self, total: int, description: str = "working", mode: str = "bar"):
        if mode not in ("bar", "json", "quiet"):
            raise ValueError(f"progress mode must be bar, json or quiet, not {mode!r}")
        self.total, self.description, self.mode = int(total), description, mode
        self.done = 0
        self._t0 = time.perf_counter()
        self._rich = None
        self._task = None

    def __enter__(self) -> "Progress":
        if self.mode == "bar":
            from rich.progress import (BarColumn, MofNCompleteColumn, Progress as RichProgress, TextColumn,
                                       TimeElapsedColumn, TimeRemainingColumn)
            from rich.console import Console

            self._rich = RichProgress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
                                      TimeElapsedColumn(), TextColumn("ETA"), TimeRemainingColumn(),
                                      console=Console(stderr=True), transient=False)
            self._rich.__enter__()
            self._task = self._rich.add_task(self.description, total=self.total)
        self._emit("start")
        return self

    def _emit(self, event: str, **extra) -> None:
        if self.mode == "json":
            rec = {"event": event, "task": self.description, "done": self.done, "total": self.total,
                   "elapsed_s": round(time.perf_counter() - self._t0, 3), **extra}
            sys.stderr.write(json.dumps(rec) + "\n")
            sys.stderr.flush()

    def advance(self, n: int = 1, item: str | None = None, status: str = "ok") -> None:
        self.done += n
        if self._rich is not None:
            self._rich.update(self._task, advance=n)
        self._emit("progress", item=item, status=status)

    def __exit__(self, *exc) -> None:
        self._emit("end" if exc[0] is None else "error")
        if self._rich is not None:
            self._rich.__exit__(*exc)


_DEFAULT_MODE = "bar"


def set_default_mode(mode: str) -> None:
    """Set by the CLI's global ``--json`` / ``--quiet`` options; commands' own ``--quiet`` still wins."""
    global _DEFAULT_MODE
    _DEFAULT_MODE = mode


def progress_mode(quiet: bool = False, json_progress: bool = False) -> str:
    """The progress mode a command should use: its own flags first, then the global CLI options."""
    return "quiet" if quiet else "json" if json_progress else _DEFAULT_MODE
