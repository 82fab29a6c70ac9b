"""``handdyn inverse``: joint torques of a measured trial by inverse dynamics."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from . import _options as O


def run_inverse(trial_path: Path, out: Path, *, model_path=None, hand_length=None, hand_breadth=None,
                fill_gaps=False, force=False, cut="none", lowpass=None, gravity=None, contact=None,
                palm_motion=None, quiet=True, figure=True) -> Path:
    """Library entry point of the command; returns the results folder.  ``gravity``: a
    :class:`~handdyn.core.gravity.Gravity` or its command-line text (None: none); ``contact``: a contact-force
    CSV (:func:`handdyn.core.io.read_contact_forces`) or None; ``palm_motion``: a palm-motion CSV
    (:func:`handdyn.core.io.read_palm_motion`) or None; ``figure``: draw ``angles_torques.png``."""
    import numpy as np
    import pandas as pd

    from ..core.contact import contact_summary
    from ..core.palm_motion import palm_motion_summary
    from ..core.gravity import as_gravity
    from ..core.inverse import no_complete_chain, trial_inverse_dynamics
    from ..core.results import NETCDF_FILL_VALUE, OutputDir, provenance
    from ..errors import InputError
    from ..model.kinematics import hand_view

    if cut not in ("auto", "none"):
        raise InputError(f"--cut must be 'auto' or 'none', not {cut!r}")
    from ..core.results import check_output

    grav = as_gravity(gravity)
    check_output(out, force)
    hand = O.load_hand(model_path)
    model, lay = hand.parameters, hand.layout
    trial = O.read(trial_path, hand_length, hand_breadth, fill_gaps, lay)
    contact_forces, motion = O.read_extra_terms(contact, palm_motion, lay)
    res = trial_inverse_dynamics(trial, hand, cut=cut, cutoff_hz=lowpass, gravity=grav, contact=contact_forces,
                                 palm_motion=motion)
    if not res.digits:
        raise no_complete_chain(lay, trial.present, trial_path, "inverse dynamics needs them")
    kin = res.kin
    cols = {"time": kin.time + kin.t_offset}
    for i in res.digits:
        for k in range(len(lay.joints[i])):
            cols[lay.label(i, k)] = res.tau[:, i, k]
    df = pd.DataFrame(cols)
    peak = {lay.label(i, k): float(np.max(np.abs(res.tau[:, i, k]))) for i in res.digits
            for k in range(len(lay.joints[i]))}
    summary = {
        "command": "inverse", **provenance(), "input": {"file": str(trial_path), "sha256": trial.extra.get("sha256"),
                                                       **trial.metadata()},
        "model": {"sources": list(model.sources)}, "smoothing": kin.info,
        "settings": {"cut": cut, "lowpass_hz": lowpass, "fill_gaps": fill_gaps, "hand_length_mm": hand_length,
                     "hand_breadth_mm": hand_breadth},
        "digits_modelled": [lay.chains[i] for i in res.digits],
        "segments": hand.segments_table(trial.hand_length_m, trial.hand_breadth_m), "peak_abs_torque_Nm": peak,
        "gravity": {**grav.as_dict(), "peak_abs_gravity_torque_Nm": None if res.tau_gravity is None else {
            lay.label(i, k): float(np.max(np.abs(res.tau_gravity[:, i, k]))) for i in res.digits
            for k in range(len(lay.joints[i]))}},
        "contact": contact_summary(res, lay),
        "palm_motion": palm_motion_summary(res, lay),
        "units": {"time": "s", "torque": "N m", "length": "m", "mass": "kg", "inertia": "kg m^2"},
    }
    ang = {"time": kin.time + kin.t_offset}
    for i in range(lay.n_chains):
        for k in range(len(lay.joints[i])):
            if kin.present[i, k]:
                ang[lay.label(i, k)] = np.degrees(kin.theta[:, i, k])
    with OutputDir(out, force=force) as od:
        od.write_csv("torques.csv", df)
        od.write_csv("angles.csv", pd.DataFrame(ang))
        od.write_netcdf("kinematics.nc", kinematics_dataset(kin, res.tau, res.digits, res.tau_gravity,
                                                            res.tau_contact, res.tau_palm),
                        fill_value=NETCDF_FILL_VALUE)
        od.write_json("summary.json", summary)
        od.write_json("hand3d.json", hand_view(hand, trial.hand_length_m, trial.hand_breadth_m, ang["time"],
                                               {"measured": {i: kin.theta[:, i, :len(lay.joints[i])]
                                                             for i in res.digits}}))
        if figure:
            # by name: matplotlib is imported only where the figure is drawn (issue 22: its import alone is
            # a quarter of the command), in the command's drawing process when it runs
            od.figure("angles_torques.png", "handdyn.plots:angles_and_torques", kin.time + kin.t_offset,
                      kin.theta, res.tau, digits=res.digits, theta_raw=trial.angles, time_raw=trial.time,
                      layout=lay, title=f"{trial.name}: smoothed angles and inverse-dynamics torques")
    return out


def kinematics_dataset(kin, tau, digits, tau_gravity=None, tau_contact=None, tau_palm=None):
    """The smoothed kinematics and the torques (and, given, the gravity, contact and moving-palm parts of them:
    ``tau_gravity``, ``tau_contact``, ``tau_palm``) as :class:`~handdyn.core.netcdf.LabelledData` (time x
    digit x joint), SI units; ``.to_xarray()`` gives the xarray Dataset.  ``digit`` holds the model's chains
    (``kin.layout``); ``joint`` the joint names where every chain has the same ones, else the slots
    ``joint0``, ... with each chain's names in the attribute ``joints_<chain>``."""
    from ..core.netcdf import LabelledData
    from ..core.results import NETCDF_FILL_VALUE

    lay = kin.layout
    same = len(set(lay.joints)) == 1
    joints = list(lay.joints[0]) if same else [f"joint{k}" for k in range(lay.max_joints)]
    coords = {"time": kin.time + kin.t_offset, "digit": list(lay.chains), "joint": joints}
    dims = ("time", "digit", "joint")
    variables = {"theta": (dims, kin.theta, {"units": "rad", "long_name": "flexion angle (smoothed)"}),
                 "dtheta": (dims, kin.dtheta, {"units": "rad/s"}),
                 "ddtheta": (dims, kin.ddtheta, {"units": "rad/s^2"}),
                 "tau": (dims, tau, {"units": "N m", "long_name": "inverse-dynamics joint torque"})}
    if tau_gravity is not None:
        variables["tau_gravity"] = (dims, tau_gravity, {"units": "N m", "long_name": "generalized gravity torque "
                                                        "(included in tau)"})
    if tau_contact is not None:
        variables["tau_contact"] = (dims, tau_contact, {"units": "N m", "long_name": "joint torque J^T F of the "
                                                        "fingertip contact forces (included in tau)"})
    if tau_palm is not None:
        variables["tau_palm"] = (dims, tau_palm, {"units": "N m", "long_name": "joint torque of the palm's motion "
                                                  "(and of gravity, when the palm motion carries it; included in "
                                                  "tau)"})
    attrs = {"software": "handdyn", "modelled_digits": ",".join(lay.chains[i] for i in digits)}
    if not same:
        attrs.update({f"joints_{c}": ",".join(js) for c, js in zip(lay.chains, lay.joints)})
    attrs["missing_values"] = ("joint not recorded or digit not modelled (netCDF _FillValue "
                               f"{NETCDF_FILL_VALUE:g})")
    ds = LabelledData(variables, coords, attrs)
    ds.coord_attrs["time"] = {"units": "s"}
    return ds


def register(app: typer.Typer) -> None:
    @app.command("inverse")
    def inverse(
        trial: Path = typer.Argument(..., help="Trial file: CSV (time in s, the model's joint columns, default "
                                               "<digit>_<joint>, in deg) or .mot/.sto."),
        out: Path = O.OutOpt,
        model: Optional[Path] = O.ModelOpt,
        hand_length: Optional[float] = O.HandLengthOpt,
        hand_breadth: Optional[float] = O.HandBreadthOpt,
        fill_gaps: bool = O.FillGapsOpt,
        cut: str = typer.Option("none", "--cut", help="'none' (default): whole record; 'auto': flexion phase only."),
        lowpass: Optional[float] = O.CutoffOpt,
        gravity: Optional[str] = O.GravityOpt,
        contact: Optional[Path] = O.ContactOpt,
        palm_motion: Optional[Path] = O.PalmMotionOpt,
        force: bool = O.ForceOpt,
        quiet: bool = O.QuietOpt,
        figure: bool = O.FigureOpt,
    ):
        """Joint torques (N m) of digits 2-5 (or of the chains of --model) by inverse dynamics of the smoothed
        measurement.

        Writes OUT/torques.csv (time s, <chain>_<joint> N m), OUT/angles.csv (smoothed angles, deg),
        OUT/kinematics.nc (xarray: theta rad, dtheta rad/s, ddtheta rad/s^2, tau N m), OUT/summary.json (smoothing, segment lengths m,
        masses kg, COM m, inertias kg m^2, peak torques, the gravity setting) and OUT/angles_torques.png (not
        with --no-figure).
        With --gravity the torques include the weight of the segments in that orientation of the hand; with
        --contact the joint torques J^T F that hold the fingertip forces; with --palm-motion those of the
        palm's turning and acceleration (and of gravity per frame, when the file carries it).
        """
        if figure and trial.is_file():
            from ..figure_process import start
            start(1)    # the figure's process forks now: matplotlib loads beside the computation
        run_inverse(trial, out, model_path=model, hand_length=hand_length, hand_breadth=hand_breadth,
                    fill_gaps=fill_gaps, force=force, cut=cut, lowpass=lowpass, gravity=gravity, contact=contact,
                    palm_motion=palm_motion, quiet=quiet, figure=figure)
        if not quiet:
            typer.echo(f"wrote {out}/torques.csv, summary.json" + (", angles_torques.png" if figure else ""))
