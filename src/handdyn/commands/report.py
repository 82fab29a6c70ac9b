"""``handdyn report``: one self-contained HTML page of a results folder."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from . import _options as O


def write_report(folder: Path, out: Optional[Path] = None, force: bool = False) -> Path:
    from ..core.results import write_file
    from ..errors import OutputError
    from ..report import build_report

    target = out or (Path(folder) / "report.html")
    if target.exists() and not force:          # before the work
        raise OutputError(f"{target}: exists; use --force to replace it")
    return write_file(target, build_report(folder), force=force, make_parents=False)


def register(app: typer.Typer) -> None:
    @app.command("report")
    def report(folder: Path = typer.Argument(..., help="A results folder (inverse, fit, forces, montecarlo, study, demo)."),
               out: Optional[Path] = typer.Option(None, "-o", "--out", help="HTML file (default FOLDER/report.html)."),
               force: bool = O.ForceOpt, quiet: bool = O.QuietOpt):
        """Write one self-contained HTML page (figures, tables, settings, finger animation) of a results folder."""
        path = write_report(folder, out, force)
        if not quiet:
            typer.echo(str(path))
