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
        # the whole hand (thumb and ab/adduction, 23 glove channels) on its own bundled example
        wh = od.path("input/example_whole_hand.csv")
        for name in ("example_whole_hand.csv", "example_whole_hand.json"):
            shutil.copyfile(src.joinpath(name), od.path(f"input/{name}"))
        whole_hand_steps(wh, Path(od.tmp) / "whole-hand")
        steps += [f"whole-hand {s}" for s in ("inverse", "fit", "forces")]
        echo("demo: whole hand (inverse, fit, forces) done")
        od.write_json("demo.json", {"steps": steps, "input": "input/example_grasp.csv",
                                    "whole_hand_input": "input/example_whole_hand.csv"})
    from .report import write_report

    report = write_report(out, force=True)
    echo(f"demo: report written to {report}")
    return out


def whole_hand_steps(trial: Path, folder: Path) -> None:
    """The demo's whole-hand part: inverse dynamics, the Stage I fit of every chain (one actuator per degree
    of freedom) and Stage II tendon forces from that fit (digits 2-5 with their ab/adduction torque; the
    thumb reported without a network) of ``trial`` on the bundled whole-hand model, into ``folder``."""
    from .fit import run_fit
    from .forces import run_forces
    from .inverse import run_inverse

    run_inverse(trial, folder / "inverse", model_path="whole-hand", force=True)
    run_fit(trial, folder / "fit", model_path="whole-hand", force=True)
    run_forces(trial, folder / "forces", model_path="whole-hand", from_fit=folder / "fit", force=True)


def register(app: typer.Typer) -> None:
    @app.command("demo")
    def demo(out: Path = typer.Option(Path("demo-out"), "-o", "--out", help="Results folder to create."),
             force: bool = O.ForceOpt, quiet: bool = O.QuietOpt):
        """Run the pipeline on the bundled synthetic grasps: the seed's four fingers (inverse dynamics, fit, forces,
        Monte-Carlo) and the whole hand (inverse dynamics, fit, forces), then the report."""
        run_demo(out, force=force, quiet=quiet)
        if not quiet:
            typer.echo(f"demo results in {out}/")
