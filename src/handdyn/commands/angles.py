"""``handdyn angles``: joint angles of a model from motion-capture markers (``.trc`` or ``.c3d``), as a trial file."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from . import _options as O


def run_angles(markers: Path, out: Path, *, marker_map: Path, model_path=None, hand_length=None,
               hand_breadth=None, max_gap_s: float = 0.1, fit_scale: bool = False, calibration=None,
               estimate_markers: bool = False, smooth: bool = True, palm_motion=None, lab_up=None,
               force: bool = False, robust_mm: float | None = None, calibration_pose=None) -> Path:
    """Library entry point of ``handdyn angles``: write the trial ``out`` (CSV, deg, the model's columns as
    recorded; empty cells where a chain could not be solved), its JSON sidecar, and ``<out stem>.markers.json``
    (what was done: residual per marker, gaps bridged, frames left empty, fitted scale).  ``calibration``: a
    static ``.trc`` or ``.c3d`` held still in the neutral posture (every joint at 0), or in the posture that the
    TOML ``calibration_pose`` gives (:func:`handdyn.core.markers.read_pose`), from which the markers' positions
    on their segments are estimated first (:func:`handdyn.model.kinematics.calibrate_markers`); without one,
    ``estimate_markers`` estimates them from the movement itself, the map's positions as the prior
    (:func:`handdyn.model.kinematics.calibrate_markers_from_movement`).  ``smooth``: the
    per-frame angles are pooled over the movement (:mod:`handdyn.core.smoother`); False keeps the per-frame
    solutions.  ``palm_motion``: also write the palm's motion in the lab (angular velocity and acceleration,
    the hand frame's acceleration, and with ``lab_up`` (the lab's up axis: x, y, z, -x, -y, -z) gravity, all
    in hand coordinates; :mod:`handdyn.core.palm_motion`) to that CSV, for ``inverse --palm-motion``.
    ``robust_mm``: down-weight a marker's glitches beyond this distance (mm) by Cauchy weights
    (:func:`handdyn.model.kinematics.angles_from_markers`); None: plain least squares.  Returns ``out``."""
    import json

    import numpy as np

    from .. import __version__
    from ..core.io import build_trial, hand_size_m, write_trial_csv
    from ..core.markers import read_marker_map, read_markers, read_pose
    from ..core.results import jsonable, write_file
    from ..errors import InputError, OutputError
    from ..model.kinematics import angles_from_markers, calibrate_markers, calibrate_markers_from_movement

    out = Path(out)
    if out.suffix.lower() != ".csv":
        raise InputError(f"{out}: the trial is written as CSV: name it .csv")
    report = out.with_name(out.stem + ".markers.json")
    from ..core.palm_motion import UP_AXES

    if lab_up is not None and lab_up not in UP_AXES:
        raise InputError(f"--lab-up must be one of {', '.join(UP_AXES)}, not {lab_up!r}")
    if lab_up is not None and palm_motion is None:
        raise InputError("--lab-up says where gravity points for --palm-motion: give --palm-motion FILE.csv too")
    for p in [out, out.with_suffix(".json"), report] + ([Path(palm_motion)] if palm_motion is not None else []):
        if p.exists() and not force:
            raise OutputError(f"{p}: exists; use --force to replace it")
    hl, hb = hand_size_m(hand_length, hand_breadth, "--hand-length/--hand-breadth")
    hand = O.load_hand(model_path)
    data = read_markers(markers)
    mmap = read_marker_map(marker_map, hand)
    if calibration is not None and estimate_markers:
        raise InputError("--calibration and --estimate-markers both estimate the markers' positions: give one")
    if calibration_pose is not None and calibration is None:
        raise InputError("--calibration-pose gives the posture of a static trial: give --calibration STATIC too")
    pose = None if calibration_pose is None else read_pose(calibration_pose, hand)
    cal = moving = None
    hl_given, scale_fitted = hl, fit_scale
    if calibration is not None:
        cal = calibrate_markers(hand, read_markers(calibration), mmap, hl, hb, pose=pose)
        mmap = cal.markers
    if estimate_markers:
        moving, hl, history = calibrate_markers_from_movement(hand, data, mmap, hl, hb, fit_scale=fit_scale)
        mmap = moving.markers
        fit_scale = False           # fitted in the first round; the markers' positions were estimated with it
    if palm_motion is not None and len(mmap.on("palm")) < 3:
        raise InputError("--palm-motion needs the palm's pose: the marker map has fewer than three palm markers",
                         file=marker_map)
    if robust_mm is not None and not float(robust_mm) > 0:
        raise InputError(f"--robust must be a positive distance in mm, not {robust_mm!r}")
    res = angles_from_markers(hand, data, mmap, hl, hb, max_gap_s=max_gap_s, fit_scale=fit_scale, smooth=smooth,
                              robust_mm=robust_mm)
    motion = None
    if palm_motion is not None:           # before anything is written: a palm not seen is an error
        from ..core.palm_motion import palm_motion_from_pose

        unseen = np.flatnonzero(~np.isfinite(res.palm_position).all(axis=1))
        if unseen.size:
            raise InputError(f"--palm-motion: the palm is not seen at {res.time[unseen[0]]:.4g} s (fewer than "
                             "three palm markers)", file=markers)
        motion = palm_motion_from_pose(res.time, res.palm_rotation, res.palm_position, lab_up,
                                       file=str(palm_motion))
    lay = hand.layout
    cols = {}
    for i, c in enumerate(hand.chains):
        if res.solved[:, i].any():
            for k, j in enumerate(c.joints):
                cols[j.column] = np.degrees(res.angles[:, i, k]) * j.sign
    if not cols:
        raise InputError("no chain could be solved in any frame (every chain lacks a marker somewhere)",
                         file=markers)
    trial = build_trial(res.time, cols, hand_length_mm=1e3 * res.hand_length_m,
                        hand_breadth_mm=None if hb is None else 1e3 * hb, file=str(markers), layout=lay,
                        name=out.stem, source=f"handdyn {__version__} angles from {Path(markers).name}")
    write_trial_csv(trial, out, force=True)
    summary = {"command": "angles", "markers": str(markers), "marker_map": str(marker_map), "model": hand.name,
               "frames": int(res.time.size), "hand_length_mm": 1e3 * res.hand_length_m,
               "scale": res.hand_length_m / hl_given, "scale_fitted": bool(scale_fitted),
               "residual_rms_mm": res.residual_mm, "palm_rms_mm": res.palm_rms_mm,
               "gaps_bridged": res.bridged, "max_gap_s": max_gap_s,
               "frames_left_empty": res.unsolved_frames, "markers_ignored": list(res.ignored),
               "calibration": None if cal is None else {
                   "file": str(calibration), "frames": cal.frames,
                   "pose": "neutral (every joint at 0)" if pose is None else {
                       "file": str(calibration_pose),
                       "deg": {j.column: float(np.degrees(pose[c.name][k]) * j.sign)
                               for c in hand.chains for k, j in enumerate(c.joints)}},
                   "scatter_rms_mm": cal.residual_mm, "moved_from_map_mm": cal.moved_mm,
                   "positions_m": {n: p.tolist() for n, p in zip(cal.markers.names, cal.markers.position)}},
               "markers_from_movement": None if moving is None else {
                   "rounds_residual_rms_mm": history, "moved_from_map_mm": moving.moved_mm,
                   "residual_rms_mm": moving.residual_mm, "frames": moving.frames,
                   "note": "positions estimated from the movement with the map's as the prior; each joint's zero "
                           "is the map's (the movement cannot tell it)",
                   "positions_m": {n: p.tolist() for n, p in zip(moving.markers.names, moving.markers.position)}},
               "method": "palm pose by Kabsch from the palm markers; per chain damped Gauss-Newton on the markers' "
                         "forward kinematics, frame by frame, warm-started; a chain is solved only in frames "
                         "where all its markers are seen" + (
                             "; then pooled over the movement: palm markers and each chain's angles by a "
                             "Rauch-Tung-Striebel smoother with a white-jerk prior, its densities by maximum "
                             "likelihood, the frames weighted by their fits' information" if smooth else ""),
               "smoothing": res.smoothing or None,
               "robust": res.robust or None}
    if motion is not None:
        from ..core.io import write_palm_motion

        write_palm_motion(palm_motion, motion, force=True)
        summary["palm_motion"] = {"file": str(palm_motion), "lab_up": lab_up}
    write_file(report, json.dumps(jsonable(summary), indent=2), force=True)
    return out


def register(app: typer.Typer) -> None:
    @app.command("angles")
    def angles(markers: Path = typer.Argument(..., help="Marker trajectories (.trc or .c3d)."),
               out: Path = typer.Option(..., "-o", "--out", help="Trial file to write (.csv, with its .json sidecar)."),
               marker_map: Path = typer.Option(..., "--marker-map", help="TOML: which marker sits where (docs/model-exchange.md)."),
               model: Optional[Path] = O.ModelOpt,
               hand_length: Optional[float] = typer.Option(None, "--hand-length", help="Hand length in mm (required)."),
               hand_breadth: Optional[float] = typer.Option(None, "--hand-breadth", help="Hand breadth in mm."),
               max_gap: float = typer.Option(0.1, "--max-gap", help="Bridge occlusions up to this long (s)."),
               fit_scale: bool = typer.Option(False, "--fit-scale", help="Fit the hand length to the markers too."),
               calibration: Optional[Path] = typer.Option(None, "--calibration",
                                                          help="Static .trc or .c3d in the neutral posture (or "
                                                               "--calibration-pose): estimate the markers' positions "
                                                               "on their segments from it first."),
               calibration_pose: Optional[Path] = typer.Option(None, "--calibration-pose",
                                                               help="TOML \\[pose]: the joint angles (trial columns, "
                                                                    "deg) the --calibration trial was held in; "
                                                                    "others at 0."),
               estimate_markers: bool = typer.Option(False, "--estimate-markers",
                                                     help="No static trial: estimate the markers' positions on "
                                                          "their segments from the movement (the map's as prior)."),
               palm_motion: Optional[Path] = typer.Option(None, "--palm-motion",
                                                          help="Also write the palm's motion (for inverse "
                                                               "--palm-motion) to this CSV."),
               lab_up: Optional[str] = typer.Option(None, "--lab-up",
                                                    help="The lab's up axis (x, y, z, -x, -y, -z): adds gravity "
                                                         "per frame to the --palm-motion file."),
               smooth: bool = typer.Option(True, "--smooth/--no-smooth",
                                           help="Pool the frames over the movement (Kalman smoother, white-jerk "
                                                "prior, smoothing by maximum likelihood) or keep per-frame angles."),
               robust: Optional[float] = typer.Option(None, "--robust", help="Down-weight a marker beyond this "
                                                      "distance (mm) from the fitted model in a frame (glitches, "
                                                      "swaps) by Cauchy weights, 1 / (1 + (d / MM)^2); default: "
                                                      "plain least squares."),
               force: bool = typer.Option(False, "--force", help="Replace existing files."),
               quiet: bool = O.QuietOpt):
        """Joint angles of the model from 3-D markers: the palm's pose from its markers, each chain's angles by a
        least-squares fit of its markers' forward kinematics, frame by frame, then pooled over the movement by
        a smoother (--no-smooth: per frame); short occlusions bridged, longer ones left empty and counted.
        Writes a trial every other command reads."""
        path = run_angles(markers, out, marker_map=marker_map, model_path=model, hand_length=hand_length,
                          hand_breadth=hand_breadth, max_gap_s=max_gap, fit_scale=fit_scale,
                          calibration=calibration, estimate_markers=estimate_markers, smooth=smooth,
                          palm_motion=palm_motion, lab_up=lab_up, force=force, robust_mm=robust,
                          calibration_pose=calibration_pose)
        if not quiet:
            typer.echo(str(path))
