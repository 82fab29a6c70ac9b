"""The ``handdyn`` command line: one sub-command per job, each in ``handdyn.commands``.

Every error a user can cause is reported as one line on stderr and a non-zero exit code, never a
traceback (set ``HANDDYN_DEBUG=1`` to see one).
"""

from __future__ import annotations

import importlib
import os
import sys

import typer

from .errors import HanddynError, InternalError

app = typer.Typer(
    name="handdyn",
    help="Biodynamic modelling of multi-fingered hand movement (angles in deg at the boundary, SI inside).",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)

# Command modules; a module that is missing (stage not built yet) is simply not offered.
_COMMANDS = ("inverse", "fit", "compare_time_functions", "forces", "montecarlo", "study", "synergies", "report",
             "model", "angles", "demo")


def _register_all() -> None:
    for name in _COMMANDS:
        try:
            mod = importlib.import_module(f"handdyn.commands.{name}")
        except ModuleNotFoundError as e:
            if e.name == f"handdyn.commands.{name}":
                continue
            raise
        mod.register(app)


@app.callback()
def _root(
    verbose: int = typer.Option(0, "-v", "--verbose", count=True, help="Log more (-v info, -vv debug) to stderr."),
    json_progress: bool = typer.Option(False, "--json", help="Progress as JSON lines on stderr (for scripts)."),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="No progress output."),
) -> None:
    """Biodynamic modelling of multi-fingered hand movement.  Angles in degrees at the boundary, SI inside."""
    from .progress import configure_logging, set_default_mode

    configure_logging(verbose)
    set_default_mode("quiet" if quiet else "json" if json_progress else "bar")


_register_all()


def main() -> None:
    """Entry point: run the app and turn handdyn errors into one line and an exit code."""
    try:
        rc = app(standalone_mode=False)
        # Without standalone mode typer turns an interrupt (SIGINT) into a returned 130, not an exception.
        if isinstance(rc, int) and rc != 0:
            if rc == 130:
                typer.echo("handdyn: interrupted (finished work is kept; re-run to resume)", err=True)
            sys.exit(rc)
    except HanddynError as e:
        kind = "internal error" if isinstance(e, InternalError) else "error"
        typer.echo(f"handdyn: {kind}: {e}", err=True)
        sys.exit(e.exit_code)
    except (typer.Exit, SystemExit) as e:  # normal exits
        code = getattr(e, "exit_code", getattr(e, "code", 0))
        sys.exit(code if isinstance(code, int) else 0)
    except typer.Abort:
        typer.echo("handdyn: aborted", err=True)
        sys.exit(130)
    except KeyboardInterrupt:
        typer.echo("handdyn: interrupted (finished work is kept; re-run to resume)", err=True)
        sys.exit(130)
    except Exception as e:  # click usage errors and the unexpected
        if hasattr(e, "show") and hasattr(e, "exit_code"):  # click/typer usage errors
            e.show()
            sys.exit(e.exit_code)
        if os.environ.get("HANDDYN_DEBUG"):
            raise
        typer.echo(f"handdyn: internal error: {type(e).__name__}: {e} (set HANDDYN_DEBUG=1 for details)", err=True)
        sys.exit(1)


if __name__ == "__main__":
    main()
