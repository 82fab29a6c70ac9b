"""``handdyn fit``: Stage I identification of a trial (or of every trial in a folder)."""

from __future__ import annotations

import time
from pathlib import Path
from typing import NamedTuple, Optional

import typer

from . import _options as O

#: the controllers of a fit: the full one (6 parameters per joint), the central one from k inputs through
#: the PCA map of fitted trials, the same through a map learned by the tracking error, and shared timing
#: (the chains share onset and time functions; issue 23)
CONTROLLERS = ("full", "central", "learned", "central-boundary", "learned-boundary", "learned-strokes",
               "shared-timing", "minjerk")
#: the controllers whose map generates the start and end postures too (BoundaryInMap digit vectors)
BOUNDARY_CONTROLLERS = ("central-boundary", "learned-boundary", "learned-strokes")
#: the controllers whose map generates a sub-movement per chain too (two strokes, their timing relative to
#: the window: RelativeStrokeActuator inside BoundaryInMap)
STROKE_CONTROLLERS = ("learned-strokes",)


def _fitted(fits) -> list[int]:
    """The chains (layout indices, in order) fitted by identifiers [(group, identifier)]."""
    return sorted(i for _, idf in fits for i in idf.digits_)


def _by_chain(fits) -> dict:
    """{chain name: the identifier that fitted it} of identifiers [(group, identifier)]."""
    return {idf.digit_names_[i]: idf for _, idf in fits for i in idf.digits_}


def _summary(trial, trial_path, model, kin, sel, info, fits, hf, method, drift=None) -> dict:
    from ..core.results import provenance

    lay = kin.layout
    r = hf.result_
    fitted = _fitted(fits)
    by = _by_chain(fits)
    strokes = {}
    for _, idf in fits:
        if hasattr(idf, "strokes_summary"):
            strokes.update(idf.strokes_summary())
    return {
        "command": "fit", **provenance(),
        "input": {"file": str(trial_path), "sha256": trial.extra.get("sha256"), **trial.metadata()},
        "model": {"sources": list(model.sources), "stage1": {k: v for k, v in model.section("stage1").items()
                                                             if not isinstance(v, dict)}},
        "smoothing": kin.info, "window": {**info, "t_offset_s": kin.t_offset, "duration_s": float(kin.time[-1])},
        "selection": {d: {"qualifies": s.ok, "reasons": s.reasons} for d, s in sel.items()},
        "method": method, "wall_time_s": r.wall_time_s, "success": r.success, "message": r.message,
        "settings": {"method": method, "window": info.get("status"), "lowpass_hz": kin.info.get("lowpass_hz"),
                     "digits_fitted": [lay.chains[i] for i in fitted]},
        "n_simulations": r.n_simulations,
        "digits": {d: f.as_dict() for d, f in r.digits.items()},
        "rmse_deg": {d: {j: float(v) for j, v in zip(f.joints, f.rmse_deg)} for d, f in r.digits.items()},
        "torque_nmse": {d: {j: float(v) for j, v in zip(f.joints, f.torque_nmse)} for d, f in r.digits.items()},
        "inverse_simulation": drift,
        # free parameters (inputs) each digit's fit used: 6 per joint for the source's actuator (18 for a
        # finger), more per stroke
        "n_inputs": {d: int(getattr(by[d], "n_inputs_", {}).get(d, 6 * len(f.joints))) for d, f in r.digits.items()},
        "strokes": strokes if any(hasattr(idf, "strokes_summary") for _, idf in fits) else None,
        "units": {"angles": "deg", "torque": "N m", "time": "s", "kp": "N m/rad", "kd": "N m s/rad",
                  "alpha": "1/s", "beta": "1"},
        "not_fitted": [d for i, d in enumerate(lay.chains) if i not in fitted],
    }


def _simulated_frame(hf, kin, digits, gravity=None, passive=None, contact=None):
    """simulated.csv: time (s, trial clock), simulated angles (deg) and torques (N m), columns
    ``<chain>_<joint>`` of the model's layout; before a chain's onset the model is not running: angles hold
    the onset state, torques are 0 and ``active_<chain>`` is 0.  ``gravity``: None or (the gravity torques
    at the simulated and at the measured angles, (n, C, J) N m, whether the fit compensates them): their
    ``tau_gravity_*`` columns, and, compensated, the weight added to ``tau`` (the controller's torque) and to
    ``tau_star`` (the complete reference torque).  ``passive``: None or (the passive joint moments at the
    simulated and at the measured angles, (n, C, J) N m): added to ``tau`` and ``tau_star`` (so both are the
    net joint torques that Stage II splits into tendon and passive parts) and written as ``tau_passive_*``.
    ``contact``: None or (the fingertip forces' torques J^T F at the simulated and at the measured angles,
    (n, C, J) N m): added likewise (compensated: the controller adds the load's torque to the identified
    actuator) and written as ``tau_contact_*``."""
    import numpy as np
    import pandas as pd

    lay = kin.layout
    cols = {"time": hf.time + kin.t_offset}
    theta, tau, tau_flex, tau_ext = hf.whole_window(digits)
    tau_star = hf.tau_star_
    if gravity is not None:
        g_sim, g_meas, compensated = gravity
        if compensated:
            tau, tau_star = tau + g_sim, tau_star + g_meas
    if passive is not None:
        tau, tau_star = tau + passive[0], tau_star + passive[1]
    if contact is not None:
        tau, tau_star = tau + contact[0], tau_star + contact[1]
    for i in digits:
        d = lay.chains[i]
        J = range(len(lay.joints[i]))
        on = int(hf.onset_index_[i])
        act = np.zeros(hf.time.size); act[on:] = 1
        cols[f"active_{d}"] = act
        for k in J:
            cols[lay.label(i, k)] = np.degrees(theta[:, i, k])
        for pre, arr in (("tau", tau), ("tau_flex", tau_flex), ("tau_ext", tau_ext)):
            for k in J:
                cols[f"{pre}_{lay.label(i, k)}"] = arr[:, i, k]
        for k in J:
            cols[f"tau_star_{lay.label(i, k)}"] = tau_star[:, i, k]
        if gravity is not None:
            for k in J:
                cols[f"tau_gravity_{lay.label(i, k)}"] = g_sim[:, i, k]
        if passive is not None:
            for k in J:
                cols[f"tau_passive_{lay.label(i, k)}"] = passive[0][:, i, k]
        if contact is not None:
            for k in J:
                cols[f"tau_contact_{lay.label(i, k)}"] = contact[0][:, i, k]
    return pd.DataFrame(cols)


def _write_trial(od, prefix, trial, trial_path, hand, kin, sel, info, fits, method, groups, gravity: "FitGravity",
                 passive: "FitPassive", figures=True, contact=None):
    """Write one trial's fit (``fits``: [(group, fitted identifier)], one per chain group) into ``od`` under
    ``prefix``; returns the :class:`HandFit` on the model's layout.  ``gravity``, ``passive``: the fit's
    :class:`FitGravity` and :class:`FitPassive`; ``contact``: None or the trial's
    :class:`~handdyn.core.contact.ContactForces` (compensated: added to the written torques)."""
    from ..stage1.diagnostics import inverse_simulation_drift
    from ..stage1.hand import hand_fit

    import numpy as np

    from ..core.io import write_mot
    from ..model.kinematics import hand_view

    model, lay = hand.parameters, kin.layout
    hf = hand_fit(kin, fits)
    if figures:
        # first: the drawing processes (when they run, od.figure) draw while the rest is computed and written
        for name, draw, args, kwargs in fit_figures(hf, groups, lay, trial.name):
            od.figure(f"{prefix}{name}", draw, *args, **kwargs)
    drift = {}
    for _, idf in fits:
        drift.update(inverse_simulation_drift(idf))
    drift = {d: drift[d] for d in lay.chains if d in drift}
    summary = _summary(trial, trial_path, model, kin, sel, info, fits, hf, method, drift)
    summary.setdefault("segments", hand.segments_table(trial.hand_length_m, trial.hand_breadth_m))
    summary["gravity"] = gravity.record_with(passive)
    summary["passive"] = dict(passive.record)
    # A digit whose simulation is not finite after its onset (diverged) is reported, never written as NaN:
    # its columns are left out of the tables and its status says why.
    size = [len(j) for j in lay.joints]
    fitted = _fitted(fits)
    written = [i for i in fitted if all(np.isfinite(a[int(hf.onset_index_[i]):, i, :size[i]]).all()
                                        for a in (hf.theta_sim_, hf.tau_, hf.tau_flex_, hf.tau_ext_))]
    diverged = [lay.chains[i] for i in fitted if i not in written]
    for d in diverged:
        rec = summary["digits"][d]
        rec.update(success=False, status=f"{rec['status']}; simulation-not-finite",
                   message=f"{rec['message']}; the simulation diverged (non-finite angles or torques): "
                           "left out of simulated.csv/.mot/.sto")
        summary["success"] = False
        summary["message"] = f"{summary['message']}; simulation diverged: {', '.join(diverged)}"
    summary["diverged_digits"] = diverged
    theta_sim = hf.whole_window(written)[0]
    g_parts = None
    if gravity.setting.vector is not None:
        from ..core.gravity import gravity_torques

        g_sim, g_meas = (gravity_torques(hand, th, written, gravity.setting.vector, trial.hand_length_m,
                                         trial.hand_breadth_m) for th in (theta_sim, kin.theta))
        g_parts = (g_sim, g_meas, gravity.compensated)
        summary["gravity"]["peak_abs_gravity_torque_Nm"] = {
            lay.label(i, k): float(np.max(np.abs(g_sim[:, i, k]))) for i in written for k in range(size[i])}
    p_parts = None
    if passive.on:
        p_parts = (_passive_torques(passive.coefficients, theta_sim), _passive_torques(passive.coefficients,
                                                                                      kin.theta))
        summary["passive"]["peak_abs_passive_torque_Nm"] = {
            lay.label(i, k): float(np.max(np.abs(p_parts[0][:, i, k]))) for i in written if i in passive.coefficients
            for k in range(size[i]) if np.any(passive.coefficients[i][k] != 0)}
    c_parts = None
    summary["contact"] = {"file": None}
    if contact is not None:
        from ..core.contact import contact_record, contact_torques

        F = contact.at(hf.time + kin.t_offset, lay.n_chains)
        c_parts = tuple(np.nan_to_num(contact_torques(hand, th, written, F, trial.hand_length_m,
                                                      trial.hand_breadth_m)) for th in (theta_sim, kin.theta))
        summary["contact"] = {
            **contact_record(contact, written, c_parts[0], lay, F), "control": "compensated",
            "control_meaning": "the controller adds the fingertip forces' joint torques J(q)^T F at the simulated "
                               "posture to the identified actuator, which tracks the free-motion torque"}
    od.write_json(f"{prefix}summary.json", summary)
    frame = _simulated_frame(hf, kin, written, g_parts, p_parts, c_parts)
    # the smoothed measurement beside the simulation (report animation, users' own plots)
    for i in written:
        for k in range(size[i]):
            frame[f"measured_{lay.label(i, k)}"] = np.degrees(kin.theta[:, i, k])
    od.write_csv(f"{prefix}simulated.csv", frame)
    # joint and fingertip positions in 3-D (the report's rotatable view)
    od.write_json(f"{prefix}hand3d.json", hand_view(
        hand, trial.hand_length_m, trial.hand_breadth_m, frame["time"].to_numpy(),
        {"measured": {i: kin.theta[:, i, :size[i]] for i in written},
         "simulated": {i: theta_sim[:, i, :size[i]] for i in written}}))
    # OpenSim: simulated coordinates (deg) and net joint torques (N m)
    labels = [lay.label(i, k) for i in written for k in range(size[i])]
    angle_cols = {c: frame[c].to_numpy() for c in labels}
    write_mot(od.path(f"{prefix}simulated.mot"), frame["time"].to_numpy(), angle_cols, in_degrees=True,
              name="handdyn simulated kinematics", force=True)
    tau_cols = {f"{c}_moment": frame[f"tau_{c}"].to_numpy() for c in labels}
    write_mot(od.path(f"{prefix}torques.sto"), frame["time"].to_numpy(), tau_cols, in_degrees=False,
              name="handdyn actuator torques", kind="sto", force=True, metadata={"units": "N*m"})
    return hf


def fit_figures(hf, groups, layout, name: str) -> list[tuple[str, str, tuple, dict]]:
    """The figures of one fitted trial as (file name, drawing function's ``"module:function"`` name, args,
    kwargs) for :meth:`~handdyn.core.results.OutputDir.figure`.  They are drawn by the command's drawing
    processes when they run (:mod:`handdyn.figure_process`), which import neither matplotlib's users here
    nor JAX: the functions go by name, and the fit by its arrays (a plain namespace, not the
    :class:`~handdyn.stage1.identify.HandFit`, whose module imports JAX when a pickle is loaded; its
    identification result is not drawn)."""
    from types import SimpleNamespace

    drawn = SimpleNamespace(**{k: v for k, v in hf._asdict().items() if k != "result_"})
    F = "handdyn.stage1.figures"
    return [("trajectories.png", f"{F}:trajectories_figure", (drawn, groups),
             {"layout": layout, "title": f"{name}: flexion plane"}),
            ("angles.png", f"{F}:angles_figure", (drawn,), {"layout": layout, "title": f"{name}: measured vs simulated"}),
            ("torque_components.png", f"{F}:torque_components_figure", (drawn,),
             {"layout": layout, "title": f"{name}: torques"})]


def _identifier(method, model, strokes, gain_max=None):
    """The source's single-actuator identifier for ``strokes`` "1", else the sub-movement one; ``gain_max``
    (N m/rad, N m s/rad): the gains' ceiling (None: the model's ``[stage1] gain_max``)."""
    from ..stage1.identify import ActuatorIdentifier
    from ..stage1.strokes import StrokeIdentifier

    if str(strokes) == "1":
        return ActuatorIdentifier(method, model=model, gain_max=gain_max)
    return StrokeIdentifier(strokes, method, model=model, gain_max=gain_max)


#: how a Stage I fit under gravity holds the segments' weight (``fit --gravity-control``)
GRAVITY_CONTROLS = {
    "compensated": "the controller adds the segments' weight at the simulated posture (an internal model of "
                   "gravity) to the identified actuator, which tracks the free-motion torque",
    "actuator": "the identified actuator alone holds the weight: it tracks the complete torque in a "
                "simulation under gravity, with the gain ceiling of [stage1.complete_moments]",
}


class FitGravity(NamedTuple):
    """The gravity of a Stage I fit: ``setting`` (:class:`~handdyn.core.gravity.Gravity`), ``record`` (for
    summary.json), ``chains`` (the gravity the fit's chains carry: None or (3,) m/s^2, hand frame) and
    ``gain_max`` (the gains' ceiling; None: the model's ``[stage1] gain_max``)."""

    setting: object
    record: dict
    chains: object
    gain_max: float | None

    @property
    def compensated(self) -> bool:
        """True when the weight is added to the fit's torques rather than simulated."""
        return self.setting.vector is not None and self.chains is None

    def gain_max_with(self, passive: "FitPassive") -> float | None:
        """The gains' ceiling (N m/rad, N m s/rad) of a fit with this gravity and ``passive``: the
        complete-moments one (``[stage1.complete_moments] gain_max``) when the simulation holds the weight
        or the passive moments, else None (the model's ``[stage1] gain_max``)."""
        return self.gain_max if self.gain_max is not None else passive.gain_max

    def record_with(self, passive: "FitPassive") -> dict:
        """``record`` for summary.json, its ``stage1_gain_max`` the ceiling a fit with ``passive`` used."""
        ceiling = self.gain_max_with(passive)
        return {**self.record, **({} if ceiling is None else {"stage1_gain_max": ceiling})}


def _gravity_setting(gravity, model, control: str = "compensated") -> FitGravity:
    """The :class:`FitGravity` of a fit under ``gravity`` (None or a setting of
    :func:`handdyn.core.gravity.as_gravity`).  ``control``: a key of :data:`GRAVITY_CONTROLS`.
    Compensated, the fit is the free-motion one and the weight is added to its torques; "actuator": the
    chains are simulated under gravity and the gains may reach ``[stage1.complete_moments] gain_max`` (the
    source's ceiling would let a finger sag under its weight)."""
    from ..core.gravity import as_gravity
    from ..errors import InputError
    from ..stage1.config import stage1_config

    if control not in GRAVITY_CONTROLS:
        raise InputError(f"--gravity-control must be one of {', '.join(GRAVITY_CONTROLS)}, not {control!r}")
    grav = as_gravity(gravity)
    cfg = stage1_config(model)
    on = grav.vector is not None
    simulated = on and control == "actuator"
    gain_max = cfg.complete_moments.gain_max if simulated else None
    record = {**grav.as_dict(), "control": control if on else None,
              "control_meaning": GRAVITY_CONTROLS[control] if on else None,
              "stage1_gain_max": cfg.gain_max if gain_max is None else gain_max,
              "torques": "complete: free motion plus gravity" if on else "free motion (no gravity)"}
    return FitGravity(grav, record, grav.vector if simulated else None, gain_max)


class FitPassive(NamedTuple):
    """The passive joint moments of a Stage I fit (``fit --passive``): ``record`` (for summary.json) and
    ``coefficients`` (None: none, the source's Stage I; else {chain index: (J, 4) cubic coefficients},
    :func:`handdyn.stage2.tendons.chain_passive_coefficients`, the model Stage II subtracts)."""

    record: dict
    coefficients: dict | None
    gain_max: float | None = None

    @property
    def on(self) -> bool:
        return self.coefficients is not None

    def hand_record(self) -> dict:
        """``record`` for the controllers that fit a hand as a whole (central, learned, the boundary maps,
        shared timing): their simulated.csv has no ``tau_star`` column, so the record does not describe one."""
        if not self.on:
            return dict(self.record)
        return {**self.record, "torques": "tau = actuator + passive moment at the simulated angles (tau_passive_*); "
                                          "the actuator tracked the measured movement's inverse-dynamics torque "
                                          "less the passive moment at the measured angles"}


def _passive_setting(passive: bool, hand) -> FitPassive:
    """The :class:`FitPassive` of a fit: with ``passive`` the chains that have a tendon network carry the
    model's passive MCP moment (``[tendons.passive_mcp]``) in their simulation and in the reference torque,
    and the gains may reach ``[stage1.complete_moments] gain_max`` (the source's ceiling, 0.01 N m/rad, is
    below the passive stiffness the actuator must then overcome)."""
    import numpy as np

    from ..stage1.config import stage1_config
    from ..stage2.tendons import chain_passive_coefficients

    if not passive:
        return FitPassive({"stage1": False, "torques": "without passive joint moments (the source's Stage I)"},
                          None)
    hand_passive = hand.parameters.raw.get("tendons", {}).get("passive_mcp", {})
    coef = chain_passive_coefficients(hand, range(hand.n_chains))
    lay = hand.layout
    joints = {lay.chains[i]: [lay.joints[i][k] for k in range(len(c)) if np.any(c[k] != 0)]
              for i, c in coef.items()}
    record = {"stage1": True, "model": "[tendons.passive_mcp]: the cubic Stage II subtracts (source eq. 4.3)",
              "citation": hand_passive.get("citation"),
              "coefficients_abcd": {k: hand_passive.get(k) for k in "abcd"},
              "joints": joints, "chains_without": [d for i, d in enumerate(lay.chains) if i not in coef],
              "torques": "tau = actuator + passive moment at the simulated angles; tau_star = the measured "
                         "movement's inverse-dynamics torque (the actuator tracked tau_star less the passive "
                         "moment at the measured angles)"}
    gain_max = stage1_config(hand.parameters).complete_moments.gain_max
    return FitPassive(dict(record, stage1_gain_max=gain_max), coef, gain_max)


def _passive_torques(coefficients: dict, theta):
    """The passive moments (n, C, J) N m at angles ``theta`` (n, C, J) rad on the model's layout (0 where a
    chain or joint has none)."""
    import numpy as np

    from ..core.chain import cubic_moment

    theta = np.asarray(theta, float)
    out = np.zeros_like(theta)
    for i, c in coefficients.items():
        J = c.shape[0]
        out[:, i, :J] = cubic_moment(theta[:, i, :J], c, np)
    return out


def _check_strokes(strokes):
    from ..errors import InputError

    s = str(strokes)
    if s != "auto" and not (s.isdigit() and int(s) >= 1):
        raise InputError(f"--strokes must be 'auto' or a whole number >= 1, not {strokes!r}")
    return s


def run_fit(trial_path: Path, out: Path, *, method="lm", model_path=None, hand_length=None, hand_breadth=None,
            fill_gaps=False, cut="auto", lowpass=None, select=None, force=False, quiet=True, controller="full",
            inputs=None, map_path=None, glob="*", limit=None, strokes="1", figure=True, gravity=None,
            gravity_control=None, passive=False, contact=None) -> Path:
    """Library entry point of ``handdyn fit`` (a file or a folder of trial files); returns ``out``.

    ``controller="central"`` with ``inputs`` = k: the centralized k-input controller
    (:mod:`handdyn.stage1.central`).  A folder is first fitted with the full controller (every complete
    digit), then maps are learned from those fits without each trial's subject (or, without subject
    labels, without the trial) unless ``map_path`` (a controller.json) is given; a single file needs
    ``map_path``.  ``controller="learned"``: the same, with maps learned through the simulation by the
    tracking error of the training trials (:class:`~handdyn.stage1.population.PopulationMap`, started at
    the PCA map of their full fits) instead of PCA of the fits.  ``strokes``: "1" (the source's actuator), an N, or "auto" (N per digit by the
    information criterion; :mod:`handdyn.stage1.strokes`).  ``figure``: draw a single trial's three figures
    (a folder's fits have none).  ``gravity``: None or a setting of :func:`handdyn.core.gravity.as_gravity`,
    held as ``gravity_control`` says (:data:`GRAVITY_CONTROLS`; None: "compensated", with every controller
    that has torques, i.e. all but minjerk; "actuator" with the same ones: the chains simulated under
    gravity and the complete-moments ceiling, the maps of a folder learned from full fits under it; given without gravity
    it is an error, not ignored).  ``passive``: simulate the chains
    with the passive joint moments Stage II subtracts (:func:`_passive_setting`; every controller with
    torques: not the kinematic baseline).
    ``contact``: a contact-force CSV (:func:`handdyn.core.io.read_contact_forces`; one trial file, the full
    controller): compensated, the fingertip forces' torques are added to the fit's torques."""
    from ..core.inverse import no_complete_chain
    from ..core.results import OutputDir
    from ..errors import InputError
    from ..stage1.selection import fit_window

    if cut not in ("auto", "none"):
        raise InputError(f"--cut must be 'auto' or 'none', not {cut!r}")
    from ..stage1.config import METHODS     # without JAX: options and the trial are checked before it loads
    if method not in METHODS:
        raise InputError(f"--method must be one of {', '.join(METHODS)}, not {method!r}")
    if controller not in CONTROLLERS:
        raise InputError(f"--controller must be one of {', '.join(CONTROLLERS)}, not {controller!r}")
    central = None
    if controller == "minjerk":
        if inputs is None or int(inputs) < 2:
            raise InputError("--controller minjerk needs --inputs K (K >= 2: K - 2 postural synergies, the shared "
                             "onset and duration)")
        if map_path is not None or select or _check_strokes(strokes) != "1":
            raise InputError("--controller minjerk learns its synergies from the folder: do not combine it with "
                             "--map, --select or --strokes")
        if not Path(trial_path).is_dir():
            raise InputError("--controller minjerk needs a folder of trials (its synergies are learned from the "
                             "other subjects' trials)", file=trial_path)
    elif controller == "shared-timing":
        if inputs is not None or map_path is not None or select or _check_strokes(strokes) == "auto":
            raise InputError("--controller shared-timing fits each hand on its own (its inputs are fixed by the "
                             "model: alpha, beta per joint, 4 gains per joint and chain, and with --strokes N "
                             "the extra strokes' shared onsets and durations and each chain's shifts): do not "
                             "combine it with --inputs, --map, --select or --strokes auto")
    elif controller != "full":
        if inputs is None or int(inputs) < 0:
            raise InputError(f"--controller {controller} needs --inputs K (K >= 0 inputs)")
        if select:
            raise InputError("the central controller drives all the hand's chains: do not combine it with --select")
        # learned-strokes: N strokes per chain (N - 1 generated sub-movements); None: the default (2 for a
        # folder's new map; a single trial's from its map)
        n_str = None
        if controller in STROKE_CONTROLLERS and _check_strokes(strokes) != "1":
            if _check_strokes(strokes) == "auto" or int(strokes) < 2:
                raise InputError(f"--controller {controller} generates N >= 2 strokes per chain (--strokes N, "
                                 f"default 2), not --strokes {strokes}")
            n_str = int(strokes)
        central = (int(inputs), _load_map(map_path) if map_path is not None else None, controller, n_str)
    elif inputs is not None or map_path is not None:
        raise InputError("--inputs and --map apply to --controller central or learned only")
    from ..core.gravity import as_gravity

    gravity = as_gravity(gravity)
    if gravity.vector is not None and controller == "minjerk":
        raise InputError("--gravity needs torques: the kinematic baseline (--controller minjerk) has none")
    if contact is not None and (controller != "full" or Path(trial_path).is_dir()):
        raise InputError("--contact applies to one trial file with the full controller (the file holds one "
                         "trial's fingertip forces)", file=trial_path)
    if passive and controller == "minjerk":
        raise InputError("--passive needs torques: the kinematic baseline (--controller minjerk) has none")
    if gravity_control is not None and gravity.vector is None:
        raise InputError("--gravity-control says how the weight is held: it needs --gravity (an orientation or "
                         "gx,gy,gz)")
    strokes = _check_strokes(strokes)
    if central is not None and strokes != "1" and controller not in STROKE_CONTROLLERS:
        raise InputError(f"--strokes applies to the full, shared-timing and learned-strokes controllers, not "
                         f"with --controller {controller}")
    from ..core.results import check_output

    check_output(out, force)
    hand = O.load_hand(model_path)
    model, lay = hand.parameters, hand.layout
    fg = _gravity_setting(gravity, model, gravity_control or "compensated")
    fp = _passive_setting(passive, hand)
    # shared timing pairs the chains' joints by role, so chains of one size stack (the whole hand's thumb
    # beside its fingers); a map generates one stacked problem of chains that share their joints
    by_size = controller == "shared-timing"
    if (central is not None or controller in ("shared-timing", "minjerk")) and len(hand.group_index(
            by_size=by_size)) != 1:
        raise InputError(("shared timing couples chains of one size and kind" if by_size else
                          "the central controller (Ch. V) maps chains that share their joints (one chain group)") +
                         "; the model's chains form the groups " + "; ".join(
                             ", ".join(lay.chains[i] for i in g) for g in hand.group_index(by_size=by_size)),
                         file=model_path,
                         hint="fit with --controller full")
    if controller == "minjerk":
        return _run_minjerk(Path(trial_path), out, hand, int(inputs), hand_length=hand_length,
                            hand_breadth=hand_breadth, fill_gaps=fill_gaps, cut=cut, lowpass=lowpass, force=force,
                            glob=glob, limit=limit)
    if controller == "shared-timing":
        return _run_shared_timing(trial_path, out, hand, hand_length=hand_length, hand_breadth=hand_breadth,
                                  fill_gaps=fill_gaps, cut=cut, lowpass=lowpass, force=force, glob=glob, limit=limit,
                                  fg=fg, fp=fp, n_strokes=int(strokes))
    if Path(trial_path).is_dir():
        return _run_dir(Path(trial_path), out, hand=hand, method=method, hand_length=hand_length,
                        hand_breadth=hand_breadth, fill_gaps=fill_gaps, cut=cut, lowpass=lowpass,
                        select=(True if select is None else select) if central is None else False, force=force,
                        quiet=quiet, central=central, glob=glob, limit=limit,
                        # a map starts from single-actuator full fits (learned-strokes adds null strokes)
                        strokes=strokes if central is None else "1",
                        fg=fg, fp=fp)
    trial = O.read(trial_path, hand_length, hand_breadth, fill_gaps, lay)
    if central is not None:
        if central[1] is None:
            raise InputError(f"--controller {controller} on one trial needs --map controller.json (written by a "
                             f"folder run with --controller {controller})")
        return _run_central_file(trial, Path(trial_path), out, hand, cut, lowpass, central, force, fg, fp)
    kin, sel, info = fit_window(trial, model, cut, lowpass)
    if not kin.complete_digits():
        raise no_complete_chain(lay, kin.present, trial_path, "the fit needs them")
    digits = [i for i in kin.complete_digits() if (not select or sel[lay.chains[i]].ok)]
    if not digits:
        raise InputError("no digit to fit passes the selection", file=trial_path)
    forces = None
    if contact is not None:
        forces, _ = O.read_extra_terms(contact, None, lay)
        forces.at(kin.time + kin.t_offset, lay.n_chains)     # the file must cover the window: checked before fitting
    groups = hand.chain_groups(trial.hand_length_m, trial.hand_breadth_m, gravity=fg.chains,
                               passive=fp.coefficients)
    from ..stage1.hand import fit_model_hand    # JAX: loaded once the inputs are known to be good

    fits = fit_model_hand(kin, groups, digits, lambda: _identifier(method, model, strokes, fg.gain_max_with(fp)))
    with OutputDir(out, force=force) as od:
        _write_trial(od, "", trial, trial_path, hand, kin, sel, info, fits, method, groups, fg, fp, figures=figure,
                     contact=forces)
    return out


def _folder_trials(folder: Path, glob: str = "*", limit=None) -> list[Path]:
    """The trial files of a folder run: those whose name matches ``glob``, the first ``limit`` of them."""
    from ..core.io import find_trials

    files = [p for p in find_trials(folder) if glob == "*" or p.match(glob)]
    return files[: int(limit)] if limit else files


def _run_dir(folder: Path, out: Path, *, hand, method, hand_length, hand_breadth, fill_gaps, cut, lowpass, select,
             force, quiet, fg: FitGravity, fp: FitPassive, chunk: int = 8, central=None, glob="*", limit=None,
             strokes="1") -> Path:
    import numpy as np
    import pandas as pd

    from ..core.io import file_sha256
    from ..core.results import OutputDir, blank_missing, provenance
    from ..errors import HanddynError, InputError
    from ..progress import Progress, progress_mode
    from ..stage1.hand import fit_model_hands
    from ..stage1.identify import fit_group
    from ..stage1.selection import fit_window
    from ..stage1.strokes import fit_strokes_group

    model, lay = hand.parameters, hand.layout
    files = _folder_trials(folder, glob, limit)
    if not files:
        raise InputError("no trial files in the folder", file=folder)
    skipped, prepared, selection = {}, [], {}
    t0 = time.perf_counter()
    with OutputDir(out, force=force) as od, Progress(len(files), "fitting trials", progress_mode(quiet)) as pb:
        for f in files:
            try:
                trial = O.read(f, hand_length, hand_breadth, fill_gaps, lay)
                kin, sel, info = fit_window(trial, model, cut, lowpass)
            except HanddynError as e:
                skipped[f.name] = str(e); pb.advance(1, f.name, "skipped"); continue
            selection[trial.name] = {d: {"qualifies": s.ok, "reasons": s.reasons} for d, s in sel.items()}
            digits = [i for i in kin.complete_digits() if (not select or sel[lay.chains[i]].ok)]
            if not digits:
                skipped[f.name] = "no digit passes the selection" if select else "no complete digit"
                pb.advance(1, f.name, "skipped"); continue
            prepared.append((f, trial, kin, sel, info, digits))
        rows, full_params = [], {}
        group = fit_group if strokes == "1" else fit_strokes_group
        for c in range(0, len(prepared), chunk):
            part = prepared[c:c + chunk]
            groups = [hand.chain_groups(p[1].hand_length_m, p[1].hand_breadth_m, gravity=fg.chains,
                                        passive=fp.coefficients) for p in part]
            fits = fit_model_hands([p[2] for p in part], groups, [p[5] for p in part],
                                   lambda: _identifier(method, model, strokes, fg.gain_max_with(fp)), group)
            for (f, trial, kin, sel, info, digits), fit_list, gs in zip(part, fits, groups):
                hf = _write_trial(od, f"{trial.name}/", trial, f, hand, kin, sel, info, fit_list, method, gs, fg,
                                  fp, figures=False)
                full_params[trial.name] = (hf.params_, hf.onset_index_)
                by = _by_chain(fit_list)
                for d, fit in hf.result_.digits.items():
                    idf = by[d]
                    rows.append({"trial": trial.name, "subject": trial.subject, "digit": d,
                                 **{f"rmse_{j}": float(v) for j, v in zip(fit.joints, fit.rmse_deg)},
                                 **{f"nmse_{j}": float(v) for j, v in zip(fit.joints, fit.torque_nmse)},
                                 "n_strokes": int(getattr(idf, "n_strokes_", np.ones(lay.n_chains, int))[
                                     lay.chains.index(d)]),
                                 "n_inputs": int(getattr(idf, "n_inputs_", {}).get(d, 6 * len(fit.joints))),
                                 "success": fit.success, "status": fit.status})
                pb.advance(1, f.name)
        df = pd.DataFrame(rows)
        table = table_2_2(df, lay)
        if len(df):
            od.write_csv("fits.csv", blank_missing(df))  # a diverged fit: empty cells
            od.write_csv("table_rmse.csv", table["frame"])
        n_dt = lay.n_chains * (len(selection))
        od.write_json("summary.json", {
            "command": "fit", **provenance(), "input": {"folder": str(folder), "n_files": len(files),
                                                        "sha256": {f.name: file_sha256(f) for f in files}},
            "settings": {"method": method, "cut": cut, "lowpass_hz": lowpass, "select": select, "strokes": strokes,
                         "gravity": fg.record_with(fp), "passive": fp.record},
            "method": method, "strokes": strokes, "wall_time_s": time.perf_counter() - t0,
            "selection_counts": {"digit_trials": n_dt,
                                 "qualifying": int(sum(v["qualifies"] for s in selection.values() for v in s.values())),
                                 "per_digit": {d: int(sum(s[d]["qualifies"] for s in selection.values()))
                                               for d in lay.chains}},
            "selection": selection, "skipped": skipped, "n_digit_fits": len(df),
            "table_rmse_deg": table["json"], "grand_mean_rmse_deg": table["grand_mean"],
            "source_table_2_2_grand_mean_deg": 2.32,
            **({"controller": central[2], "central": _central_dir(od, prepared, full_params, hand, central, chunk,
                                                                   fp, fg)}
               if central is not None else {"controller": "full"}),
        })
    return out


def _load_map(path):
    import json

    from ..errors import InputError
    from ..stage1.central import CentralMap

    try:
        d = json.loads(Path(path).read_text())
    except (OSError, ValueError) as e:
        raise InputError(f"cannot read the controller map: {e}", file=path) from None
    return CentralMap.from_dict(d.get("map", d))


def _hand_chain(hand, trial, fp: "FitPassive | None" = None, fg: "FitGravity | None" = None,
                by_size: bool = False):
    """The dynamics of all the chains of a one-group model (the central controller's hand) for ``trial``,
    carrying the passive joint moments of ``fp`` when it is on, and the weight of ``fg`` when the actuator
    holds it (``--gravity-control actuator``: simulated, and in the reference torque).  ``by_size``: the
    chains need only one size and kind (:meth:`handdyn.model.Model.group_index`)."""
    (group,) = hand.chain_groups(trial.hand_length_m, trial.hand_breadth_m,
                                 passive=None if fp is None else fp.coefficients,
                                 gravity=None if fg is None else fg.chains, by_size=by_size)
    return group.chain


def _central_dir(od, prepared, full_params, hand, central, chunk, fp: "FitPassive", fg: FitGravity) -> dict:
    """The central pass of a folder run: maps (given, or learned leave-one-subject-out from the folder's
    full fits), k-input fits of every trial with all the model's chains fitted, OUT/central/fits.csv and
    OUT/controller.json (the map learned from every trial, for later single-trial fits)."""
    import numpy as np
    import pandas as pd

    from ..core.results import blank_missing
    from ..errors import InputError
    from ..stage1.central import CentralIdentifier, CentralMap

    model, lay = hand.parameters, hand.layout
    k, given, kind, n_str = central
    hands = [p for p in prepared if p[1].name in full_params and np.isfinite(full_params[p[1].name][0]).all()]
    if len(hands) < (1 if given is not None else 3):
        raise InputError(f"the central controller needs trials with all {lay.n_chains} chains "
                         f"({', '.join(lay.chains)}) fitted; {len(hands)} found")
    names = [p[1].name for p in hands]
    subj = [str(p[1].subject) if p[1].subject is not None else None for p in hands]
    P = np.stack([full_params[n][0] for n in names])
    digit, X, layout = _digit_vectors(hands, hand, full_params, names, P, kind, fp, fg, n_str or 2)
    if given is not None:
        maps, scheme = [given] * len(hands), "given map"
    else:
        by_subject = None not in subj and len(set(subj)) >= 2
        group = subj if by_subject else names
        if kind.startswith("learned"):
            learn = _learner(hands, hand, full_params, names, X, k, digit, fp, fg)
            by_group = {g: learn(np.array([h != g for h in group])) for g in dict.fromkeys(group)}
            maps = [by_group[g] for g in group]
        else:
            maps = [CentralMap().fit(X[[g != group[i] for g in group]], log=True, layout=layout)
                    for i in range(len(hands))]
        scheme = "leave-one-subject-out" if by_subject else "leave-one-trial-out"
    joints = lay.joints[0]
    rows, zs = [], {}
    for c in range(0, len(hands), chunk):
        sl = slice(c, c + chunk)
        part = hands[sl]
        # each hand starts at its full fit's projection on its map (least squares in the map's units)
        starts = (np.stack([(x - m.mean_) @ m.weights(k) for m, x in zip(maps[sl], X[sl])])[:, None, :]
                  if k else None)
        fits = CentralIdentifier(k, model=model, digit=digit, gain_max=fg.gain_max_with(fp)).fit_many(
                                                          [p[2] for p in part], [_hand_chain(hand, p[1], fp, fg) for p in part],
                                                          maps=maps[sl], starts=starts,
                                                          onsets=[full_params[p[1].name][1] for p in part])
        for p, ci in zip(part, fits):
            zs[p[1].name] = ci.z_.tolist()
            for i, d in enumerate(lay.chains):
                rows.append({"trial": p[1].name, "subject": p[1].subject, "digit": d,
                             **{f"rmse_{j}": float(ci.rmse_deg_[i, m]) for m, j in enumerate(joints)},
                             **{f"nmse_{j}": float(ci.torque_nmse_[i, m]) for m, j in enumerate(joints)}})
    df = pd.DataFrame(rows)
    od.write_csv("central/fits.csv", blank_missing(df))      # a diverged k-input fit: empty cells
    if given is not None:
        full_map = given
    else:
        full_map = (learn(np.ones(len(hands), bool)) if kind.startswith("learned")
                    else CentralMap(k).fit(X, log=True, layout=layout))
    od.write_json("controller.json", {"inputs": k, "controller": kind, "map": full_map.to_dict(), "trials": names,
                                      "chains": list(lay.chains), "joints": list(joints),
                                      **({"n_strokes": int(digit.inner.n_extra) + 1} if kind in STROKE_CONTROLLERS
                                         else {}),
                                      "digit_vector": (
                                          f"6 log-parameter rows per joint (row-major), then {digit.inner.n_extra} "
                                          "stroke(s) (each: onset and duration as fractions of the window, one "
                                          "target shift per joint, rad), then theta0 and theta_end (rad) per joint"
                                          if kind in STROKE_CONTROLLERS
                                          else "6 log-parameter rows, theta0 and theta_end (rad) per joint"
                                          if kind in BOUNDARY_CONTROLLERS else "6 log-parameter rows per joint")})
    rm = df[[f"rmse_{j}" for j in joints]].to_numpy(float)
    nm = df[[f"nmse_{j}" for j in joints]].to_numpy(float)
    fin = np.isfinite(rm).all(axis=1) & np.isfinite(nm).all(axis=1)
    # over the digit-trials whose k-input fit is finite: one diverged fit does not void the others' numbers
    return {"inputs": k, "map": "given" if given is not None else
            ("learned through the simulation (PopulationMap)" if kind.startswith("learned") else "PCA of the full fits")
            + (", start and end postures generated" if kind in BOUNDARY_CONTROLLERS else "")
            + (f", {digit.inner.n_extra} sub-movement(s) per chain generated" if kind in STROKE_CONTROLLERS else ""),
            "cross_validation": scheme, "n_trials": len(hands),
            "grand_mean_rmse_deg": float(rm[fin].mean()) if fin.any() else None,
            "torque_nmse_median": float(np.median(nm[fin])) if fin.any() else None,
            "digit_trials_not_finite": int((~fin).sum()),
            "inputs_per_trial": zs, "files": ["central/fits.csv", "controller.json"]}


def _digit_vectors(hands, hand, full_params, names, P, kind, fp: "FitPassive", fg: FitGravity, n_strokes: int = 2):
    """What the controller's map generates per hand: (digit parameterisation, X (R, D p) the hands' full
    fits as map vectors, the map's layout (D, rows, J)).  The boundary controllers' vectors add each digit's
    recorded start and end posture (rad, from the windows at the full fits' onsets) to its log-parameters;
    the strokes controller's ``n_strokes`` - 1 null strokes between them."""
    import numpy as np

    from ..stage1.central import prepare_hands
    from ..stage1.parameterisation import SINGLE

    R, D, _, J = P.shape
    if kind not in BOUNDARY_CONTROLLERS:
        return SINGLE, np.log(P).reshape(R, -1), (D, 6, J)
    data, _, _, _ = prepare_hands([p[2] for p in hands], [_hand_chain(hand, p[1], fp, fg) for p in hands], hand.parameters,
                                  [full_params[n][1] for n in names], fg.gain_max_with(fp))
    bd = data.boundary
    digit = controller_digit(kind, n_strokes)
    # a strokes map starts from the single-actuator fits with a null stroke (it learns the stroke itself)
    strokes = ([np.broadcast_to(digit.inner.null_strokes(J), (R, D, digit.inner.size(J) - 6 * J))]
               if kind in STROKE_CONTROLLERS else [])
    X = np.concatenate([np.log(P).reshape(R, D, 6 * J)] + strokes + [np.asarray(bd.theta0), np.asarray(bd.theta_end)],
                       axis=2)
    return digit, X.reshape(R, -1), _map_layout(digit, D, J)


def _map_layout(digit, n_chains: int, n_joints: int) -> tuple:
    """The layout a map of ``digit`` vectors is stored with: (chains, rows, joints) where the vector is a rows
    x joints grid, else (chains, numbers per chain) (the stroke maps)."""
    p = digit.size(n_joints)
    return (n_chains, p // n_joints, n_joints) if p % n_joints == 0 else (n_chains, p)


def controller_digit(kind: str, n_strokes: int = 2):
    """The per-chain parameterisation a controller's map generates (:mod:`handdyn.stage1.parameterisation`):
    the single actuator's log-parameters; with the boundary controllers also the start and end postures;
    with ``learned-strokes`` ``n_strokes`` - 1 sub-movements too (each: onset and duration as fractions of
    the window, J shifts)."""
    from ..stage1.parameterisation import SINGLE, BoundaryInMap, RelativeStrokeActuator

    if kind in STROKE_CONTROLLERS:
        return BoundaryInMap(RelativeStrokeActuator(int(n_strokes) - 1))
    return BoundaryInMap() if kind in BOUNDARY_CONTROLLERS else SINGLE


def _learner(hands, hand, full_params, names, X, k, digit, fp: "FitPassive", fg: FitGravity):
    """A function of a training mask (over ``hands``) that learns a :class:`PopulationMap` of k inputs over
    ``digit`` vectors from those hands' prepared windows (the full fits' onsets), started at the PCA map of
    their full fits' vectors ``X`` (R, D p)."""
    import jax
    import numpy as np

    from ..stage1.central import prepare_hands
    from ..stage1.identify import stage1_config
    from ..stage1.population import PopulationMap

    model = hand.parameters
    data, dt, _, _ = prepare_hands([p[2] for p in hands], [_hand_chain(hand, p[1], fp, fg) for p in hands], model,
                                   [full_params[n][1] for n in names], fg.gain_max_with(fp))
    cfg = stage1_config(model, fg.gain_max_with(fp))

    def learn(train):
        idx = np.flatnonzero(train)
        return PopulationMap(k, digit=digit).fit(jax.tree_util.tree_map(lambda a: a[idx], data), dt, cfg, X[idx])
    return learn


def _hand_columns(kin, lay, flat, params, onsets, dt, cfg, gravity=None, passive=None, strokes=None) -> dict:
    """The simulated.csv columns of one hand fitted as a whole (central, learned or shared-timing controller):
    time, then per joint the simulated angle (deg, held at its start before the digit's onset), its torque
    (N m, 0 before the onset) and the measured angle (deg).  ``flat`` the hand's FitData (leading axis D),
    ``params`` (D, 6, J), ``onsets`` (D,) frame indices.  ``gravity``: None or (model, trial, vector (3,)
    m/s^2 in the hand frame, compensated): the segments' weight at the simulated angles (:data:`GRAVITY_CONTROLS`),
    written as ``tau_gravity_*`` and, compensated, added to the torque (from the start: before its onset the
    controller holds the posture; under actuator control the torque is the actuator's alone, 0 before the
    onset as the full controller's).  ``passive``: None or the {chain: (J, 4)} passive moments the
    chains were simulated with: added to the torque at the simulated angles (net torques, as the full
    controller's) and written as ``tau_passive_*``.  ``strokes``: None or (D, K, 2 + J) sub-movements (onset
    and duration in s from the chain's onset, shifts rad) the chains are simulated with."""
    import jax.numpy as jnp
    import numpy as np

    from ..stage1.identify import simulate_digits

    n = int(flat.theta.shape[1])
    D, J = np.shape(params)[0], np.shape(params)[-1]
    st = jnp.zeros((D, 0, 2 + J)) if strokes is None else jnp.asarray(strokes, dtype=float)
    sim = simulate_digits(jnp.asarray(params), st, flat, dt, n=n, family=cfg.get("family", "gamma"),
                          n_sub=int(cfg["substeps"]), n_grade=int(cfg["grade_steps"]))
    cols = {"time": kin.time + kin.t_offset}
    N = kin.time.size
    theta = np.zeros((N,) + tuple(np.shape(kin.theta)[1:]))
    tau = np.zeros_like(theta)
    for i, d in enumerate(lay.chains):
        on = int(onsets[i]); L = N - on
        for m, j in enumerate(lay.joints[i]):
            theta[:, i, m] = np.asarray(sim.theta)[i, 0, m]; theta[on:, i, m] = np.asarray(sim.theta)[i, :L, m]
            tau[on:, i, m] = np.asarray(sim.tau)[i, :L, m]
    g = None
    if gravity is not None:
        from ..core.gravity import gravity_torques

        model, trial, vector, compensated = gravity
        g = gravity_torques(model, theta, range(lay.n_chains), vector, trial.hand_length_m, trial.hand_breadth_m)
        if compensated:     # else the actuator's own torque already holds the weight
            tau = tau + g
    tp = None if passive is None else _passive_torques(passive, theta)
    if tp is not None:
        tau = tau + tp
    for i, d in enumerate(lay.chains):
        for m, j in enumerate(lay.joints[i]):
            cols[lay.label(i, m)] = np.degrees(theta[:, i, m]); cols[f"tau_{lay.label(i, m)}"] = tau[:, i, m]
            cols[f"measured_{lay.label(i, m)}"] = np.degrees(kin.theta[:, i, m])
            if g is not None:
                cols[f"tau_gravity_{lay.label(i, m)}"] = g[:, i, m]
            if tp is not None:
                cols[f"tau_passive_{lay.label(i, m)}"] = tp[:, i, m]
    return cols


def _hand_gravity(fg: FitGravity, hand, trial):
    """:func:`_hand_columns`' ``gravity`` of a hand fitted as a whole: (hand, trial, vector, whether the
    controller adds the weight to the actuator's torque), None without gravity."""
    return None if fg.setting.vector is None else (hand, trial, fg.setting.vector, fg.compensated)


def _hand_summary(trial, trial_path, lay, controller, fitted, dt, extra: dict) -> dict:
    """summary.json of one hand fitted as a whole: ``fitted`` has ``z_``, ``params_``, ``rmse_deg_``,
    ``torque_nmse_``, ``onset_index_`` and ``result_`` (a CentralResult)."""
    from ..core.results import provenance
    from ..stage1.actuator import params_table

    # each chain's own joints (a shared-timing hand may hold chains of different joints)
    per = lambda a: {d: {j: float(a[i, m]) for m, j in enumerate(lay.joints[i])} for i, d in enumerate(lay.chains)}
    return {"command": "fit", **provenance(), "controller": controller, **extra,
            "input": {"file": str(trial_path), "sha256": trial.extra.get("sha256"), **trial.metadata()},
            "z": fitted.z_.tolist(),
            "params": {d: params_table(fitted.params_[i], joint_names=lay.joints[i]) for i, d in enumerate(lay.chains)},
            "rmse_deg": per(fitted.rmse_deg_), "torque_nmse": per(fitted.torque_nmse_),
            "onset_s": {d: float(fitted.onset_index_[i] * dt) for i, d in enumerate(lay.chains)},
            "success": bool(fitted.result_.success), "message": fitted.result_.message,
            "units": {"angles": "deg", "torque": "N m", "time": "s", "z": "1 (log-parameter units)"}}


def _run_central_file(trial, trial_path, out, hand, cut, lowpass, central, force, fg: FitGravity,
                      fp: "FitPassive") -> Path:
    import jax
    import jax.numpy as jnp
    import numpy as np
    import pandas as pd

    from ..core.results import OutputDir
    from ..errors import InputError
    from ..stage1.central import CentralIdentifier, prepare_hands
    from ..stage1.identify import stage1_config
    from ..stage1.selection import fit_window

    model, lay = hand.parameters, hand.layout
    k, cmap, controller, n_str = central
    boundary = controller in BOUNDARY_CONTROLLERS
    J = len(lay.joints[0])
    if controller in STROKE_CONTROLLERS and n_str is None and len(cmap.layout_) == 2:
        # the strokes a stored map generates: the N whose vector has the map's numbers per chain, from the
        # parameterisation's sizes at two and three strokes (none: the layout check below names the mismatch)
        two = controller_digit(controller, 2).size(J)
        extra, rest = divmod(int(cmap.layout_[1]) - two, controller_digit(controller, 3).size(J) - two)
        n_str = 2 + extra if extra >= 0 and rest == 0 else None
    digit = controller_digit(controller, n_str or 2)
    p = digit.size(J)
    want = _map_layout(digit, lay.n_chains, J)
    if tuple(cmap.layout_) != want:
        if cmap.layout_[0] == want[0] and (len(cmap.layout_) == 2 or cmap.layout_[-1] == J):
            raise InputError(f"the controller map generates {int(np.prod(cmap.layout_[1:]))} numbers per chain; "
                             f"a --controller {controller} map generates {p}: it is another controller's map",
                             hint="use the controller its folder run was made with")
        raise InputError(f"the controller map is for hands of {cmap.layout_[0]} chains x {cmap.layout_[-1]} joints; "
                         f"the model has {want[0]} chains x {J} joints", hint="learn a map for this model "
                         "with a folder run of --controller central")
    kin, sel, info = fit_window(trial, model, cut, lowpass)
    chain = _hand_chain(hand, trial, fp, fg)
    ci = CentralIdentifier(k, cmap, model=model, digit=digit, gain_max=fg.gain_max_with(fp)).fit(kin, chain)
    cfg = stage1_config(model, fg.gain_max_with(fp))
    data, dt, ons, _ = prepare_hands([kin], [chain], model, [ci.onset_index_], fg.gain_max_with(fp))
    flat = jax.tree_util.tree_map(lambda a: a[0], data)
    strokes = None
    if boundary:
        # the simulation starts and ends at the generated postures (at rest), not the recorded ones
        x = np.asarray(ci.result_.x).reshape(lay.n_chains, p)
        rest = np.zeros((lay.n_chains, J))
        flat = flat._replace(boundary=flat.boundary._replace(
            theta0=jnp.asarray(x[:, p - 2 * J:p - J]), dtheta0=jnp.asarray(rest), theta_end=jnp.asarray(x[:, p - J:]),
            dtheta_end=jnp.asarray(rest)))
        if controller in STROKE_CONTROLLERS:
            # the generated strokes, their timing from fractions of each chain's window to seconds
            T = np.asarray(flat.boundary.T)
            inner = digit.inner
            strokes = np.stack([inner.absolute(x[i, :inner.size(J)], T[i], J)[6 * J:]
                                for i in range(lay.n_chains)]).reshape(lay.n_chains, int(inner.n_extra), 2 + J)
    cols = _hand_columns(kin, lay, flat, ci.params_, ons[0], dt, cfg, _hand_gravity(fg, hand, trial),
                         fp.coefficients, strokes)
    with OutputDir(out, force=force) as od:
        od.write_csv("simulated.csv", pd.DataFrame(cols))
        extra = {"gravity": fg.record_with(fp), "passive": fp.hand_record(), "inputs": k,
                 "map": {"n_samples": int(cmap.n_samples_), "max_inputs": cmap.max_inputs,
                         "explained_variance_ratio": cmap.explained_variance_ratio_[:max(k, 1)].tolist()}}
        if strokes is not None:
            extra["strokes"] = _strokes_record(strokes, lay)
        od.write_json("summary.json", _hand_summary(trial, trial_path, lay, controller, ci, dt, extra))
    return out


def _strokes_record(strokes, lay) -> dict:
    """summary.json's ``strokes`` of a hand fitted as a whole: per chain its extra strokes (D, K, 2 + J),
    onset after the chain's onset and duration (s), target shifts (deg)."""
    import numpy as np

    return {d: [{"onset_s": float(st[0]), "duration_s": float(st[1]),
                 "shift_deg": {j: float(np.degrees(v)) for j, v in zip(lay.joints[i], st[2:])}}
                for st in np.asarray(strokes)[i]] for i, d in enumerate(lay.chains)}


def _run_shared_timing(trial_path, out, hand, *, hand_length, hand_breadth, fill_gaps, cut, lowpass, force,
                       glob, limit, fg: FitGravity, fp: "FitPassive", n_strokes: int = 1) -> Path:
    """``--controller shared-timing`` on one trial (OUT/simulated.csv, OUT/summary.json) or a folder (the same
    per trial in OUT/<stem>/, and OUT/shared_timing.csv: RMSE and torque NMSE per trial, chain and joint).
    No population is learned: every hand is fitted on its own (:mod:`handdyn.stage1.shared_timing`)."""
    import jax
    import pandas as pd

    from ..core.results import OutputDir
    from ..errors import InputError
    from ..stage1.central import prepare_hands
    from ..stage1.identify import stage1_config
    from ..stage1.selection import fit_window
    from ..stage1.shared_timing import SharedTimingIdentifier, inputs_per_hand, joint_roles

    model, lay = hand.parameters, hand.layout
    cfg = stage1_config(model, fg.gain_max_with(fp))
    folder = Path(trial_path).is_dir()
    paths = _folder_trials(Path(trial_path), glob, limit) if folder else [Path(trial_path)]
    if not paths:
        raise InputError(f"no trial files matching {glob!r}", file=trial_path)
    D, J = lay.n_chains, len(lay.joints[0])
    K = n_strokes - 1
    roles, role_names = joint_roles(hand)
    n_in = inputs_per_hand(D, J, n_strokes=n_strokes, roles=roles)
    extra = {"inputs": n_in, "n_strokes": n_strokes, "timing_roles": list(role_names), "inputs_counted": (
        f"{n_in - 1 - D - 4 * D * J} fitted (alpha, beta per joint role shared by the chains: "
        f"{', '.join(role_names)}; 4 gains per joint and chain" + (
            f"; {K} extra stroke(s): onset and duration shared by the chains, a target shift per joint and "
            "chain" if K else "") +
        f"), the shared onset, {D} window ends and {4 * D * J} recorded start and end angles and velocities")}
    rows = []
    with OutputDir(out, force=force) as od:
        for p in paths:
            trial = O.read(p, hand_length, hand_breadth, fill_gaps, lay)
            kin, _, _ = fit_window(trial, model, cut, lowpass)
            chain = _hand_chain(hand, trial, fp, fg, by_size=True)
            try:
                f = SharedTimingIdentifier(n_strokes=n_strokes, roles=roles, model=model,
                                           gain_max=fg.gain_max_with(fp)).fit(kin, chain)
            except InputError as e:
                raise InputError(e.reason, file=p, column=e.column, hint=e.hint) from None
            data, dt, ons, _ = prepare_hands([kin], [chain], model, [f.onset_index_], fg.gain_max_with(fp),
                                             same_joints=False)
            flat = jax.tree_util.tree_map(lambda a: a[0], data)
            prefix = f"{p.stem}/" if folder else ""
            od.write_csv(f"{prefix}simulated.csv",
                         pd.DataFrame(_hand_columns(kin, lay, flat, f.params_, ons[0], dt, cfg,
                                                    _hand_gravity(fg, hand, trial), fp.coefficients,
                                                    f.strokes_ if K else None)))
            rec = {"gravity": fg.record_with(fp), "passive": fp.hand_record(), **extra}
            if K:
                rec["strokes"] = _strokes_record(f.strokes_, lay)
            od.write_json(f"{prefix}summary.json", _hand_summary(trial, p, lay, "shared-timing", f, dt, rec))
            for i, d in enumerate(lay.chains):
                for m, j in enumerate(lay.joints[i]):
                    rows.append({"trial": p.stem, "chain": d, "joint": j, "rmse_deg": float(f.rmse_deg_[i, m]),
                                 "torque_nmse": float(f.torque_nmse_[i, m])})
        if folder:
            od.write_csv("shared_timing.csv", pd.DataFrame(rows))
    return out


def _run_minjerk(folder: Path, out: Path, hand, k: int, *, hand_length, hand_breadth, fill_gaps, cut, lowpass,
                 force, glob, limit) -> Path:
    """``--controller minjerk --inputs K`` on a folder: the kinematic baseline of issue 23
    (:class:`~handdyn.analysis.kinematic_baseline.MinimumJerkSynergies`), K numbers per hand and nothing
    taken from the recording.  Each trial's synergies are learned from the other subjects' trials (without
    subject labels: the other trials); its windows are Stage I's (the detected onsets' analysis windows).
    Writes OUT/minjerk/fits.csv (RMSE per trial, chain and joint), OUT/minjerk/simulated/<stem>.csv (the
    paths, deg) and OUT/summary.json."""
    import numpy as np
    import pandas as pd

    from ..analysis.kinematic_baseline import MinimumJerkSynergies
    from ..core.results import OutputDir, provenance
    from ..errors import InputError
    from ..stage1.central import prepare_each
    from ..stage1.selection import fit_window

    model, lay = hand.parameters, hand.layout
    paths = _folder_trials(folder, glob, limit)
    trials, kins, chains = [], [], []
    for p in paths:
        trial = O.read(p, hand_length, hand_breadth, fill_gaps, lay)
        kin, _, _ = fit_window(trial, model, cut, lowpass)
        trials.append(trial); kins.append(kin); chains.append(_hand_chain(hand, trial))
    if len(paths) < 3:
        raise InputError(f"--controller minjerk needs at least 3 trials (synergies from the others); {len(paths)} "
                         "found", file=folder)
    preps = []
    for p, kin, chain in zip(paths, kins, chains):
        try:
            preps += prepare_each([kin], [chain], model)[0]
        except InputError as e:
            raise InputError(e.reason, file=p, column=e.column, hint=e.hint) from None
    windows = [[np.asarray(pr.theta[d])[:int(pr.end[d]) + 1] for d in range(pr.n_digits)] for pr in preps]
    subj = [str(t.subject) if t.subject is not None else None for t in trials]
    by_subject = None not in subj and len(set(subj)) >= 2
    group = subj if by_subject else [p.stem for p in paths]
    rows, inputs = [], {}
    with OutputDir(out, force=force) as od:
        for g in dict.fromkeys(group):
            train = [w for w, h in zip(windows, group) if h != g]
            if len(train) < 2:
                raise InputError("--controller minjerk needs at least two training trials per held-out group",
                                 file=folder)
            mj = MinimumJerkSynergies(k).fit(train)
            for i in (i for i, h in enumerate(group) if h == g):
                dt = preps[i].dt
                f = mj.fit_hand(windows[i], dt)
                inputs[paths[i].stem] = f.inputs.tolist()
                cols = {"time": np.arange(max(len(w) for w in windows[i])) * dt}
                for d, name in enumerate(lay.chains):
                    for m, j in enumerate(lay.joints[d]):
                        rows.append({"trial": paths[i].stem, "subject": subj[i], "digit": name, "joint": j,
                                     "rmse_deg": float(f.rmse_deg[d][m])})
                        col = np.full(len(cols["time"]), np.nan)
                        col[:len(f.theta[d])] = np.degrees(f.theta[d][:, m])
                        cols[lay.label(d, m)] = col
                od.write_csv(f"minjerk/simulated/{paths[i].stem}.csv",
                             pd.DataFrame(cols).ffill())
        df = pd.DataFrame(rows)
        od.write_csv("minjerk/fits.csv", df)
        od.write_json("summary.json", {
            "command": "fit", **provenance(), "controller": "minjerk", "inputs": k,
            "inputs_counted": f"{k}: {k - 2} postural-synergy coefficients, the shared onset and duration; "
                              "nothing from the recording",
            "cross_validation": "leave-one-subject-out" if by_subject else "leave-one-trial-out",
            "n_trials": len(paths), "grand_mean_rmse_deg": float(df["rmse_deg"].mean()),
            "inputs_per_trial": inputs, "files": ["minjerk/fits.csv", "minjerk/simulated/"],
            "units": {"angles": "deg", "time": "s from the window start", "inputs": "synergy coefficients (deg), "
                      "onset and duration s"}})
    return out


def table_2_2(df, layout=None) -> dict:
    """Mean and SD of RMSE (deg) per digit and joint over the fitted digit-trials whose RMSE is finite, and
    the grand mean over them; a diverged fit (non-finite RMSE) is counted (``n_not_finite``), never averaged
    in, so it cannot take the other trials' cell with it.  Cells without a value are left empty.  Columns:
    the chains of ``layout`` (default the seed's digits), rows: their joint names, distal first (the
    source's Table 2.2: DIP, PIP, MCP); a chain without a row's joint has n = 0 there."""
    import numpy as np
    import pandas as pd

    from ..core.layout import SEED_LAYOUT
    from ..core.results import blank_missing

    lay = SEED_LAYOUT if layout is None else layout
    joints = list(dict.fromkeys(j for js in lay.joints for j in js))
    rows, js = [], {}
    for j in joints[::-1]:
        row = {"joint": j.upper()}
        col = f"rmse_{j}"
        for d in lay.chains:
            v = df.loc[df["digit"] == d, col].to_numpy(float) if len(df) and col in df else np.zeros(0)
            bad = int(np.sum(~np.isfinite(v))) if j in lay.joints[lay.chains.index(d)] else 0
            v = v[np.isfinite(v)]
            m, s = (float(np.mean(v)), float(np.std(v, ddof=1)) if v.size > 1 else float("nan")) if v.size else (float("nan"),) * 2
            row[f"{d}_mean"], row[f"{d}_sd"], row[f"{d}_n"] = m, s, int(v.size)
            js.setdefault(d, {})[j] = {"mean": m if np.isfinite(m) else None, "sd": s if np.isfinite(s) else None,
                                       "n": int(v.size), "n_not_finite": bad}
        rows.append(row)
    cols = [f"rmse_{j}" for j in joints if len(df) and f"rmse_{j}" in df]
    allv = df[cols].to_numpy(float).ravel() if cols else np.zeros(0)
    allv = allv[np.isfinite(allv)]
    frame = blank_missing(pd.DataFrame(rows))
    return {"frame": frame, "json": js, "grand_mean": float(np.mean(allv)) if allv.size else None}


def run_demo_step(trial: Path, folder: Path) -> None:
    """``handdyn demo``: Stage I fit of the demo trial into ``folder/fit``."""
    run_fit(trial, Path(folder) / "fit", force=True)


def register(app: typer.Typer) -> None:
    @app.command("fit")
    def fit(
        trial: Path = typer.Argument(..., help="Trial file (CSV/.mot/.sto) or a folder of trial files."),
        out: Path = O.OutOpt,
        method: str = typer.Option("lm", "--method", help="'lm' (equation-error starts + Levenberg-Marquardt), 'trf' (the same starts + scipy's bounded trust-region least squares) or 'gps' (the source's pattern search)."),
        model: Optional[Path] = O.ModelOpt,
        hand_length: Optional[float] = O.HandLengthOpt,
        hand_breadth: Optional[float] = O.HandBreadthOpt,
        fill_gaps: bool = O.FillGapsOpt,
        cut: str = O.CutOpt,
        lowpass: Optional[float] = O.CutoffOpt,
        select: Optional[bool] = typer.Option(None, "--select/--all-digits",
                                              help="Fit only digits passing the 'well-coordinated' selection (default for a folder) or every complete digit (default for one file)."),
        controller: str = typer.Option("full", "--controller", help="'full' (72 parameters, digits independent), 'central' (all 72 generated from --inputs K inputs through the PCA map of fitted trials), 'learned' (the same through a map learned by the tracking error of the trials), 'central-boundary' / 'learned-boundary' (the map generates the start and end postures too), 'learned-strokes' (as learned-boundary, with N - 1 sub-movements per chain generated too: --strokes N, default 2), 'minjerk' (the kinematic baseline: minimum jerk in K - 2 postural synergies, a folder) or 'shared-timing' (the chains share onset and time functions, each keeps its gains; no map), docs/controller.md."),
        inputs: Optional[int] = typer.Option(None, "--inputs", help="Number K of inputs of the central controller."),
        map_path: Optional[Path] = typer.Option(None, "--map", help="controller.json of a previous folder run with --controller central (required for one trial)."),
        strokes: str = typer.Option("1", "--strokes", help="Sub-movements per digit: 1 (the source's actuator), N, or 'auto' (N = 1..3 chosen per digit by BIC; see docs/strokes.md); with --controller shared-timing, N strokes whose extra onsets and durations the chains share; with --controller learned-strokes, N >= 2 strokes per chain generated by the map (default 2; a single trial with --map takes its map's)."),
        gravity: Optional[str] = O.GravityOpt,
        gravity_control: Optional[str] = typer.Option(None, "--gravity-control", help="With --gravity: 'compensated' (default; the controller adds the segments' weight to the identified actuator, an internal model of gravity) or 'actuator' (the actuator alone holds it, simulated under gravity with the gain ceiling of \\[stage1.complete_moments])."),
        contact: Optional[Path] = typer.Option(None, "--contact", help="CSV of fingertip forces on an object (as for `inverse --contact`): compensated, the controller adds their joint torques J(q)^T F at the simulated posture to the fitted actuator; simulated.csv gains tau_contact_*. One trial file, the full controller."),
        passive: bool = typer.Option(False, "--passive/--no-passive", help="Simulate the chains with the model's passive joint moments (the MCP cubic of \\[tendons.passive_mcp] that `forces` subtracts); the actuator then tracks the torque besides them, with the gain ceiling of \\[stage1.complete_moments]. Default off: the source's Stage I."),
        glob: str = O.GlobOpt,
        force: bool = O.ForceOpt,
        quiet: bool = O.QuietOpt,
        figure: bool = O.FigureOpt,
    ):
        """Identify the Stage I actuator (18 parameters per digit) so that forward dynamics track the trial.

        With --model, the model's chains (6 parameters per joint), read from the columns it names; outputs
        are labelled <chain>_<joint>.

        With --strokes N or auto the actuator's target moves through N strokes (5 more inputs per stroke);
        summary.json then reports per digit the N used, the criterion values and RMSE per N, and n_inputs.

        With --gravity the torques are complete (free motion plus the segments' weight in that orientation
        of the hand): compensated (default), the weight is added to the fitted actuator's torque; with
        --gravity-control actuator the actuator alone holds it in a simulation under gravity.  summary.json
        records the setting; simulated.csv gains tau_gravity_* (docs/complete-moments.md).

        With --passive the chains carry the passive MCP moment Stage II subtracts: tau and tau_star in
        simulated.csv are then net joint torques (actuator plus passive moment), with tau_passive_* beside
        them, and `forces --from-fit` subtracts the same moment again. Every controller with torques takes it
        (full, central, learned, the boundary maps, shared timing; not minjerk).

        Writes OUT/summary.json (per digit and joint rmse_deg and torque_nmse, parameters with units, method,
        simulations, wall time, status, selection, smoothing, inverse-simulation drift), OUT/simulated.csv
        (time s; simulated angles deg; tau, tau_flex, tau_ext, tau_star N m) and figures.  For a folder:
        OUT/<trial>/..., OUT/fits.csv, OUT/table_rmse.csv (Table 2.2 layout, deg) and OUT/summary.json.
        With --controller central or learned a folder also gets OUT/central/fits.csv (k-input fits, maps
        learned without each trial's subject) and OUT/controller.json (the map); one trial needs --map.
        """
        if figure and controller == "full" and trial.is_file():
            from ..figure_process import start
            start()     # the figures' processes fork now, before JAX: matplotlib loads beside it
        run_fit(trial, out, method=method, model_path=model, hand_length=hand_length, hand_breadth=hand_breadth,
                fill_gaps=fill_gaps, cut=cut, lowpass=lowpass, select=select, force=force, quiet=quiet,
                controller=controller, inputs=inputs, map_path=map_path, strokes=strokes, glob=glob, figure=figure,
                gravity=gravity, gravity_control=gravity_control, passive=passive, contact=contact)
        if not quiet:
            typer.echo(f"wrote {out}")
