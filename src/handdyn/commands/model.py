"""``handdyn model export``: the subject-scaled model as MJCF (MuJoCo), URDF (Pinocchio, ROS) or OpenSim ``.osim``."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from . import _options as O

#: file suffix -> format
FORMATS = {".xml": "mjcf", ".mjcf": "mjcf", ".urdf": "urdf", ".osim": "osim"}


def export_text(hand, fmt: str, hand_length_m: float, hand_breadth_m: float | None = None, gravity=None,
                comment: str = "", markers=None) -> str:
    """The model ``hand`` (:class:`handdyn.model.Model`) for a hand of ``hand_length_m`` (and breadth) m as
    the text of format ``fmt`` ("mjcf": with one torque motor per hinge; "urdf"; "osim": with one
    CoordinateActuator per coordinate); ``gravity`` (3,) m/s^2 in the hand frame (MJCF and .osim; None:
    none); ``comment`` the provenance line the file carries; ``markers`` (a
    :class:`~handdyn.core.markers.MarkerMap`, .osim only) the marker set for OpenSim's inverse kinematics."""
    from ..errors import InputError
    from ..model.export import hand_to_mjcf, hand_to_osim, hand_to_urdf

    if markers is not None and fmt != "osim":
        raise InputError("--marker-map is written into .osim files only")
    if fmt == "mjcf":
        return hand_to_mjcf(hand, hand_length_m, hand_breadth_m, gravity, actuators=True, comment=comment)
    if fmt == "urdf":
        if gravity is not None:
            raise InputError("URDF has no gravity: leave --gravity out for a .urdf")
        return hand_to_urdf(hand, hand_length_m, hand_breadth_m, comment=comment)
    if fmt == "osim":
        return hand_to_osim(hand, hand_length_m, hand_breadth_m, gravity, comment=comment, markers=markers)
    raise InputError(f"unknown model format {fmt!r}", hint="use mjcf, urdf or osim")


def run_export(out: Path, *, model_path=None, hand_length=None, hand_breadth=None, fmt: str | None = None,
               gravity=None, marker_map=None, force: bool = False) -> Path:
    """Library entry point of ``handdyn model export``: write the model file ``out`` (its format from
    ``fmt`` or the suffix); returns ``out``."""
    import datetime as _dt

    from .. import __version__
    from ..core.io import hand_size_m
    from ..core.results import write_file
    from ..errors import InputError, OutputError

    out = Path(out)
    fmt = fmt or FORMATS.get(out.suffix.lower())
    if fmt is None:
        raise InputError(f"{out}: cannot tell the format from the suffix {out.suffix!r}",
                         hint="name it .xml/.mjcf (MuJoCo), .urdf or .osim, or give --format")
    if out.exists() and not force:
        raise OutputError(f"{out}: exists; use --force to replace it")
    hl, hb = hand_size_m(hand_length, hand_breadth, "--hand-length/--hand-breadth")
    from ..core.gravity import as_gravity

    grav = as_gravity(gravity)
    g = None if grav.vector is None else [float(v) for v in grav.vector]
    hand = O.load_hand(model_path)
    markers = None
    if marker_map is not None:
        from ..core.markers import read_marker_map

        markers = read_marker_map(marker_map, hand)
    comment = (f"written by handdyn {__version__} on "
               f"{_dt.datetime.now(_dt.timezone.utc).isoformat(timespec='seconds')}: model {hand.name} "
               f"({'; '.join(hand.parameters.sources)}), hand length {1e3 * hl:g} mm"
               + (f", breadth {1e3 * hb:g} mm" if hb else "")
               + "; SI units (m, kg, kg m^2, rad); joints <chain>_<joint> as in handdyn's tables; the palm "
                 "is fixed (the world/ground frame is the hand frame of the model file)")
    return write_file(out, export_text(hand, fmt, hl, hb, g, comment, markers), force=force)


def register(app: typer.Typer) -> None:
    model_app = typer.Typer(help="The model as data: export it for other tools.", no_args_is_help=True)

    @model_app.command("export")
    def export(out: Path = typer.Option(..., "-o", "--out", help="Model file to write: .xml/.mjcf (MuJoCo), .urdf, .osim."),
               model: Optional[Path] = O.ModelOpt,
               hand_length: Optional[float] = typer.Option(None, "--hand-length", help="Hand length in mm (required)."),
               hand_breadth: Optional[float] = typer.Option(None, "--hand-breadth", help="Hand breadth in mm."),
               fmt: Optional[str] = typer.Option(None, "--format", help="mjcf, urdf or osim (default: from the suffix)."),
               gravity: Optional[str] = O.GravityOpt,
               marker_map: Optional[Path] = typer.Option(None, "--marker-map",
                                                         help="Marker map TOML: its markers go into the .osim."),
               force: bool = typer.Option(False, "--force", help="Replace an existing file."),
               quiet: bool = O.QuietOpt):
        """Write the subject-scaled model (bodies, joints with their axes and ranges, inertial properties, one
        torque actuator per degree of freedom in MJCF and .osim) for MuJoCo, Pinocchio/URDF tools or OpenSim."""
        path = run_export(out, model_path=model, hand_length=hand_length, hand_breadth=hand_breadth, fmt=fmt,
                          gravity=gravity, marker_map=marker_map, force=force)
        if not quiet:
            typer.echo(str(path))

    app.add_typer(model_app, name="model")
