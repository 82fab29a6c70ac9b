"""``handdyn demo``: the whole pipeline on the bundled synthetic example, end to end."""

from __future__ import annotations

import importlib
import shutil
from pathlib import Path

import typer

from . import _options as O


def run_demo(out: Path, force: bool = False, quiet: bool = False) -> Path:
    from importlib import resources

    from ..core.results import OutputDir

    echo = (lambda *_: None) if quiet else typer.echo
    steps = []
    with OutputDir(out, force=force) as od:
        src = resources.files("handdyn").joinpath("data")
        trial = od.path("input/example_grasp.csv")
        for name in ("example_grasp.csv", "example_grasp.json"):
            shutil.copyfile(src.joinpath(name), od.path(f"input/{name}"))
        from .inverse import run_inverse

        run_inverse(trial, od.path("inverse"), force=True)
        steps.append("inverse")
        echo("demo: inverse dynamics done")
        # Later stages join the demo as they exist: each command module offers run_demo_step(trial, folder).
        for name in ("fit", "forces", "montecarlo"):
            try:
                mod = importlib.import_module(f"handdyn.commands.{name}")
            except ModuleNotFoundError:
                continue
            step = getattr(mod, "run_demo_step", None)
            if step is not None:
                step(trial, od.tmp)
                steps.append(name)
                echo(f"demo: {name} done")
        od.write_json("demo.json", {"steps": steps, "input": "input/example_grasp.csv"})
    from .report import write_report

    report = write_report(out, force=True)
    echo(f"demo: report written to {report}")
    return out


def register(app: typer.Typer) -> None:
    @app.command("demo")
    def demo(out: Path = typer.Option(Path("demo-out"), "-o", "--out", help="Results folder to create."),
             force: bool = O.ForceOpt, quiet: bool = O.QuietOpt):
        """Run the pipeline on the bundled synthetic grasp (inverse dynamics, then every stage that exists)."""
        run_demo(out, force=force, quiet=quiet)
        if not quiet:
            typer.echo(f"demo results in {out}/")
