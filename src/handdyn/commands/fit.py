"""``handdyn fit``: Stage I identification of a trial (or of every trial in a folder)."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Optional

import typer

from . import _options as O


def _prepare(trial, model, cut: str, lowpass):
    """Smoothed kinematics of the fit window, the selection per digit and the window info."""
    from ..core.signal import prepare_kinematics
    from ..stage1.selection import flexion_window, select_trial, slice_kinematics

    kin = prepare_kinematics(trial, model, cut="none", cutoff_hz=lowpass)
    if cut == "auto":
        i_fit, i0, i1, info = flexion_window(kin, model)
        if info.get("status") != "ok":
            i_fit, i0, i1 = 0, 0, kin.time.size - 1
    else:
        i_fit, i0, i1, info = 0, 0, kin.time.size - 1, {"status": "none"}
    sel = select_trial(slice_kinematics(kin, i0, i1), model)
    return slice_kinematics(kin, i_fit, i1), sel, info


def _chain(model, trial):
    from ..core.anthropometry import hand_segments
    from ..core.dynamics import ChainParams

    seg = hand_segments(model, trial.hand_length_m, trial.hand_breadth_m)
    return seg, ChainParams.from_segments(seg)


def _summary(trial, trial_path, model, kin, sel, info, ident, method, drift=None) -> dict:
    from ..core.parameters import DIGITS
    from ..core.results import provenance

    r = ident.result_
    return {
        "command": "fit", **provenance(),
        "input": {"file": str(trial_path), "sha256": trial.extra.get("sha256"), **trial.metadata()},
        "model": {"sources": list(model.sources), "stage1": {k: v for k, v in model.section("stage1").items()
                                                             if not isinstance(v, dict)}},
        "smoothing": kin.info, "window": {**info, "t_offset_s": kin.t_offset, "duration_s": float(kin.time[-1])},
        "selection": {d: {"qualifies": s.ok, "reasons": s.reasons} for d, s in sel.items()},
        "method": method, "wall_time_s": r.wall_time_s, "success": r.success, "message": r.message,
        "n_simulations": r.n_simulations,
        "digits": {d: f.as_dict() for d, f in r.digits.items()},
        "rmse_deg": {d: {j: float(v) for j, v in zip(("mcp", "pip", "dip"), f.rmse_deg)} for d, f in r.digits.items()},
        "torque_nmse": {d: {j: float(v) for j, v in zip(("mcp", "pip", "dip"), f.torque_nmse)}
                        for d, f in r.digits.items()},
        "inverse_simulation": drift,
        # free parameters (inputs) each digit's fit used: 18 for the source's actuator, 5 more per stroke
        "n_inputs": {d: int(getattr(ident, "n_inputs_", {}).get(d, 18)) for d in r.digits},
        "strokes": ident.strokes_summary() if hasattr(ident, "strokes_summary") else None,
        "units": {"angles": "deg", "torque": "N m", "time": "s", "kp": "N m/rad", "kd": "N m s/rad",
                  "alpha": "1/s", "beta": "1"},
        "not_fitted": [d for i, d in enumerate(DIGITS) if i not in ident.digits_],
    }


def _simulated_frame(hf, kin, digits):
    """simulated.csv: time (s, trial clock), simulated angles (deg) and torques (N m); before a digit's onset
    the model is not running: angles hold the onset state, torques are 0 and ``active_<digit>`` is 0."""
    import numpy as np
    import pandas as pd

    from ..core.parameters import DIGITS, JOINTS

    cols = {"time": hf.time + kin.t_offset}
    for i in digits:
        d = DIGITS[i]
        on = int(hf.onset_index_[i])
        act = np.zeros(hf.time.size); act[on:] = 1
        cols[f"active_{d}"] = act
        for k, j in enumerate(JOINTS):
            th = hf.theta_sim_[:, i, k].copy(); th[:on] = th[on]
            cols[f"{d}_{j}"] = np.degrees(th)
        for pre, arr in (("tau", hf.tau_), ("tau_flex", hf.tau_flex_), ("tau_ext", hf.tau_ext_)):
            for k, j in enumerate(JOINTS):
                v = arr[:, i, k].copy(); v[:on] = 0.0
                cols[f"{pre}_{d}_{j}"] = v
        for k, j in enumerate(JOINTS):
            cols[f"tau_star_{d}_{j}"] = hf.tau_star_[:, i, k]
    return pd.DataFrame(cols)


def _write_trial(od, prefix, trial, trial_path, model, kin, sel, info, ident, method, seg, figures=True):
    from ..stage1.diagnostics import inverse_simulation_drift
    from ..stage1.identify import hand_fit_from

    import numpy as np

    from ..core.anthropometry import segments_table
    from ..core.io import write_mot
    from ..core.parameters import DIGITS, JOINTS

    hf = hand_fit_from(ident, kin)
    drift = inverse_simulation_drift(ident)
    summary = _summary(trial, trial_path, model, kin, sel, info, ident, method, drift)
    summary.setdefault("segments", segments_table(seg))
    od.write_json(f"{prefix}summary.json", summary)
    frame = _simulated_frame(hf, kin, ident.digits_)
    # the smoothed measurement beside the simulation (report animation, users' own plots)
    for i in ident.digits_:
        for k, j in enumerate(JOINTS):
            frame[f"measured_{DIGITS[i]}_{j}"] = np.degrees(kin.theta[:, i, k])
    od.write_csv(f"{prefix}simulated.csv", frame)
    # OpenSim: simulated coordinates (deg) and net joint torques (N m)
    angle_cols = {f"{DIGITS[i]}_{j}": frame[f"{DIGITS[i]}_{j}"].to_numpy() for i in ident.digits_ for j in JOINTS}
    write_mot(od.path(f"{prefix}simulated.mot"), frame["time"].to_numpy(), angle_cols, in_degrees=True,
              name="handdyn simulated kinematics", force=True)
    tau_cols = {f"{DIGITS[i]}_{j}_moment": frame[f"tau_{DIGITS[i]}_{j}"].to_numpy() for i in ident.digits_
                for j in JOINTS}
    write_mot(od.path(f"{prefix}torques.sto"), frame["time"].to_numpy(), tau_cols, in_degrees=False,
              name="handdyn actuator torques", kind="sto", force=True, metadata={"units": "N*m"})
    if figures:
        from ..stage1 import figures as F

        od.savefig(f"{prefix}trajectories.png", F.trajectories_figure(hf, seg.length, title=f"{trial.name}: flexion plane"))
        od.savefig(f"{prefix}angles.png", F.angles_figure(hf, title=f"{trial.name}: measured vs simulated"))
        od.savefig(f"{prefix}torque_components.png", F.torque_components_figure(hf, title=f"{trial.name}: torques"))
    return hf


def _identifier(method, model, strokes):
    """The source's single-actuator identifier for ``strokes`` "1", else the sub-movement one."""
    from ..stage1.identify import ActuatorIdentifier
    from ..stage1.strokes import StrokeIdentifier

    if str(strokes) == "1":
        return ActuatorIdentifier(method, model=model)
    return StrokeIdentifier(strokes, method, model=model)


def _check_strokes(strokes):
    from ..errors import InputError

    s = str(strokes)
    if s != "auto" and not (s.isdigit() and int(s) >= 1):
        raise InputError(f"--strokes must be 'auto' or a whole number >= 1, not {strokes!r}")
    return s


def run_fit(trial_path: Path, out: Path, *, method="lm", model_path=None, hand_length=None, hand_breadth=None,
            fill_gaps=False, cut="auto", lowpass=None, select=None, force=False, quiet=True, strokes="1") -> Path:
    """Library entry point of ``handdyn fit`` (a file or a folder of trial files); returns ``out``.
    ``strokes``: "1" (the source's actuator), an N, or "auto" (N per digit by the information criterion)."""
    from ..core.results import OutputDir
    from ..errors import InputError

    if cut not in ("auto", "none"):
        raise InputError(f"--cut must be 'auto' or 'none', not {cut!r}")
    if method not in ("lm", "gps"):
        raise InputError(f"--method must be 'lm' or 'gps', not {method!r}")
    strokes = _check_strokes(strokes)
    model = O.load(model_path)
    if Path(trial_path).is_dir():
        return _run_dir(Path(trial_path), out, model=model, method=method, hand_length=hand_length,
                        hand_breadth=hand_breadth, fill_gaps=fill_gaps, cut=cut, lowpass=lowpass,
                        select=True if select is None else select, force=force, quiet=quiet, strokes=strokes)
    trial = O.read(trial_path, hand_length, hand_breadth, fill_gaps)
    kin, sel, info = _prepare(trial, model, cut, lowpass)
    digits = [i for i in kin.complete_digits() if (not select or sel[_dn(i)].ok)]
    if not digits:
        raise InputError("no digit to fit" + (" passes the selection" if select else " has all three joints"),
                         file=trial_path)
    seg, chain = _chain(model, trial)
    ident = _identifier(method, model, strokes).fit(kin, chain, digits=digits)
    with OutputDir(out, force=force) as od:
        _write_trial(od, "", trial, trial_path, model, kin, sel, info, ident, method, seg)
    return out


def _dn(i):
    from ..core.parameters import DIGITS

    return DIGITS[i]


def _run_dir(folder: Path, out: Path, *, model, method, hand_length, hand_breadth, fill_gaps, cut, lowpass, select,
             force, quiet, chunk: int = 8, strokes="1") -> Path:
    import numpy as np
    import pandas as pd

    from ..core.io import find_trials
    from ..core.parameters import DIGITS, JOINTS
    from ..core.results import OutputDir, provenance
    from ..errors import HanddynError, InputError
    from ..progress import Progress, progress_mode
    from ..stage1.identify import _fit_group
    from ..stage1.strokes import fit_strokes_group

    files = find_trials(folder)
    if not files:
        raise InputError("no trial files in the folder", file=folder)
    skipped, prepared, selection = {}, [], {}
    t0 = time.perf_counter()
    with OutputDir(out, force=force) as od, Progress(len(files), "fitting trials", progress_mode(quiet)) as pb:
        for f in files:
            try:
                trial = O.read(f, hand_length, hand_breadth, fill_gaps)
                kin, sel, info = _prepare(trial, model, cut, lowpass)
            except HanddynError as e:
                skipped[f.name] = str(e); pb.advance(1, f.name, "skipped"); continue
            selection[trial.name] = {d: {"qualifies": s.ok, "reasons": s.reasons} for d, s in sel.items()}
            digits = [i for i in kin.complete_digits() if (not select or sel[DIGITS[i]].ok)]
            if not digits:
                skipped[f.name] = "no digit passes the selection" if select else "no complete digit"
                pb.advance(1, f.name, "skipped"); continue
            prepared.append((f, trial, kin, sel, info, digits))
        rows = []
        for c in range(0, len(prepared), chunk):
            part = prepared[c:c + chunk]
            idents = [_identifier(method, model, strokes) for _ in part]
            chains = [_chain(model, p[1]) for p in part]
            group = _fit_group if strokes == "1" else fit_strokes_group
            group(idents, [p[2] for p in part], [ch for _, ch in chains], [p[5] for p in part])
            for (f, trial, kin, sel, info, digits), idf, (seg, _) in zip(part, idents, chains):
                _write_trial(od, f"{trial.name}/", trial, f, model, kin, sel, info, idf, method, seg, figures=False)
                for d, fit in idf.result_.digits.items():
                    rows.append({"trial": trial.name, "subject": trial.subject, "digit": d,
                                 **{f"rmse_{j}": float(v) for j, v in zip(JOINTS, fit.rmse_deg)},
                                 **{f"nmse_{j}": float(v) for j, v in zip(JOINTS, fit.torque_nmse)},
                                 "n_strokes": int(getattr(idf, "n_strokes_", np.ones(4, int))[DIGITS.index(d)]),
                                 "n_inputs": int(getattr(idf, "n_inputs_", {}).get(d, 18)),
                                 "success": fit.success, "status": fit.status})
                pb.advance(1, f.name)
        df = pd.DataFrame(rows)
        table = table_2_2(df)
        if len(df):
            od.write_csv("fits.csv", df)
            od.write_csv("table_rmse.csv", table["frame"])
        n_dt = 4 * (len(selection))
        od.write_json("summary.json", {
            "command": "fit", **provenance(), "input": {"folder": str(folder), "n_files": len(files)},
            "method": method, "strokes": strokes, "wall_time_s": time.perf_counter() - t0,
            "selection_counts": {"digit_trials": n_dt,
                                 "qualifying": int(sum(v["qualifies"] for s in selection.values() for v in s.values())),
                                 "per_digit": {d: int(sum(s[d]["qualifies"] for s in selection.values())) for d in DIGITS}},
            "selection": selection, "skipped": skipped, "n_digit_fits": len(df),
            "table_rmse_deg": table["json"], "grand_mean_rmse_deg": table["grand_mean"],
            "source_table_2_2_grand_mean_deg": 2.32,
        })
    return out


def table_2_2(df) -> dict:
    """Mean and SD of RMSE (deg) per digit and joint over fitted digit-trials, and the grand mean."""
    import numpy as np
    import pandas as pd

    from ..core.parameters import DIGITS, JOINTS

    rows, js = [], {}
    for j in JOINTS[::-1]:
        row = {"joint": j.upper()}
        for d in DIGITS:
            v = df.loc[df["digit"] == d, f"rmse_{j}"].to_numpy() if len(df) else np.zeros(0)
            m, s = (float(np.mean(v)), float(np.std(v, ddof=1)) if v.size > 1 else float("nan")) if v.size else (float("nan"),) * 2
            row[f"{d}_mean"], row[f"{d}_sd"], row[f"{d}_n"] = m, s, int(v.size)
            js.setdefault(d, {})[j] = {"mean": m if np.isfinite(m) else None, "sd": s if np.isfinite(s) else None,
                                       "n": int(v.size)}
        rows.append(row)
    allv = df[[f"rmse_{j}" for j in JOINTS]].to_numpy().ravel() if len(df) else np.zeros(0)
    frame = pd.DataFrame(rows).fillna(-1.0)
    return {"frame": frame, "json": js, "grand_mean": float(np.mean(allv)) if allv.size else None}


def run_demo_step(trial: Path, folder: Path) -> None:
    """``handdyn demo``: Stage I fit of the demo trial into ``folder/fit``."""
    run_fit(trial, Path(folder) / "fit", force=True)


def register(app: typer.Typer) -> None:
    @app.command("fit")
    def fit(
        trial: Path = typer.Argument(..., help="Trial file (CSV/.mot/.sto) or a folder of trial files."),
        out: Path = O.OutOpt,
        method: str = typer.Option("lm", "--method", help="'lm' (equation-error start + Levenberg-Marquardt) or 'gps' (the source's pattern search)."),
        model: Optional[Path] = O.ModelOpt,
        hand_length: Optional[float] = O.HandLengthOpt,
        hand_breadth: Optional[float] = O.HandBreadthOpt,
        fill_gaps: bool = O.FillGapsOpt,
        cut: str = O.CutOpt,
        lowpass: Optional[float] = O.CutoffOpt,
        select: Optional[bool] = typer.Option(None, "--select/--all-digits",
                                              help="Fit only digits passing the 'well-coordinated' selection (default for a folder) or every complete digit (default for one file)."),
        strokes: str = typer.Option("1", "--strokes", help="Sub-movements per digit: 1 (the source's actuator), N, or 'auto' (N = 1..3 chosen per digit by BIC; see docs/strokes.md)."),
        force: bool = O.ForceOpt,
        quiet: bool = O.QuietOpt,
    ):
        """Identify the Stage I actuator (18 parameters per digit) so that forward dynamics track the trial.

        With --strokes N or auto the actuator's target moves through N strokes (5 more inputs per stroke);
        summary.json then reports per digit the N used, the criterion values and RMSE per N, and n_inputs.

        Writes OUT/summary.json (per digit and joint rmse_deg and torque_nmse, parameters with units, method,
        simulations, wall time, status, selection, smoothing, inverse-simulation drift), OUT/simulated.csv
        (time s; simulated angles deg; tau, tau_flex, tau_ext, tau_star N m) and figures.  For a folder:
        OUT/<trial>/..., OUT/fits.csv, OUT/table_rmse.csv (Table 2.2 layout, deg) and OUT/summary.json.
        """
        run_fit(trial, out, method=method, model_path=model, hand_length=hand_length, hand_breadth=hand_breadth,
                fill_gaps=fill_gaps, cut=cut, lowpass=lowpass, select=select, force=force, quiet=quiet,
                strokes=strokes)
        if not quiet:
            typer.echo(f"wrote {out}")
