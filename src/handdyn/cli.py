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


def _skip_runtime_teardown() -> None:
    """The last exit handler of a command that loaded JAX: flush what the process wrote, then end it
    without the interpreter's teardown of JAX's runtime (its client, thread pools and loaded kernels:
    0.3 s of every such command on the 2-core machine, issue 22), which writes nothing.  Registered first,
    so it runs after every other exit handler (they run last-in, first-out); non-daemon threads are joined
    before any of them, and every result file is complete (written atomically) by then."""
    if "jax" not in sys.modules:
        return          # nothing to skip: the usual exit
    import logging

    logging.shutdown()
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):
            pass
    os._exit(_EXIT_CODE[0])


_EXIT_CODE = [0]


def _exit(code: int):
    """``sys.exit(code)``, the code kept for :func:`_skip_runtime_teardown`."""
    _EXIT_CODE[0] = code
    sys.exit(code)


def main() -> None:
    """Entry point: run the app and turn handdyn errors into one line and an exit code."""
    import atexit

    atexit.register(_skip_runtime_teardown)
    try:
        rc = app(standalone_mode=False)
        # Without standalone mode typer turns an interrupt (SIGINT) into a returned 130, not an exception.
        if isinstance(rc, int) and rc != 0:
            if rc == 130:
                typer.echo("handdyn: interrupted (finished work is kept; re-run to resume)", err=True)
            _exit(rc)
    except HanddynError as e:
        kind = "internal error" if isinstance(e, InternalError) else "error"
        typer.echo(f"handdyn: {kind}: {e}", err=True)
        _exit(e.exit_code)
    except (typer.Exit, SystemExit) as e:  # normal exits
        code = getattr(e, "exit_code", getattr(e, "code", 0))
        _exit(code if isinstance(code, int) else 0)
    except typer.Abort:
        typer.echo("handdyn: aborted", err=True)
        _exit(130)
    except KeyboardInterrupt:
        typer.echo("handdyn: interrupted (finished work is kept; re-run to resume)", err=True)
        _exit(130)
    except Exception as e:  # click usage errors and the unexpected
        if hasattr(e, "show") and hasattr(e, "exit_code"):  # click/typer usage errors
            e.show()
            _exit(e.exit_code)
        if os.environ.get("HANDDYN_DEBUG"):
            _EXIT_CODE[0] = 1       # the traceback's exit status, also past _skip_runtime_teardown
            raise
        typer.echo(f"handdyn: internal error: {type(e).__name__}: {e} (set HANDDYN_DEBUG=1 for details)", err=True)
        _exit(1)


if __name__ == "__main__":
    main()
