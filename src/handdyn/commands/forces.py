"""``handdyn forces``: tendon forces of digits 2-5 from joint torques (Stage II, source eq. 2.10-2.16).

With ``--model``: the model's chains that have the ``finger`` tendon network (the seed's fingers) are
solved; every other chain is reported as not computed, with the reason (``summary.json`` ``not_computed``),
never solved as a zero-torque movement."""

from __future__ import annotations

import time as _time
from pathlib import Path
from typing import Optional

import typer

from . import _options as O


def read_torque_table(path: Path, layout=None):
    """Read a Stage I ``simulated.csv`` (``time`` s, ``<chain>_<joint>`` deg, ``tau_<chain>_<joint>`` N m, the
    chains and joints of ``layout``: the model's, default the seed's digits).

    Returns (time (n,), theta (n, C, J) rad, tau (n, C, J) N m, chains with all their columns).  Raises
    :class:`~handdyn.errors.InputError` naming the file and the column for a missing or non-numeric column.
    """
    import numpy as np
    import pandas as pd

    from ..core.io import ANGLE_RANGE_DEG, validate_angles
    from ..core.layout import SEED_LAYOUT
    from ..errors import InputError

    lay = SEED_LAYOUT if layout is None else layout
    labels = [[lay.label(i, k) for k in range(len(js))] for i, js in enumerate(lay.joints)]
    path = Path(path)
    if not path.is_file():
        raise InputError("torque file not found", file=path)
    try:
        df = pd.read_csv(path)
    except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError) as e:
        raise InputError(f"not a readable CSV table ({type(e).__name__})", file=path) from None
    cols = [str(c).strip() for c in df.columns]
    df.columns = cols
    hint = "expected time, <chain>_<joint> (deg) and tau_<chain>_<joint> (N m)"
    if "time" not in cols:
        raise InputError("missing column", file=path, column="time", hint=hint)
    flat = [c for ls in labels for c in ls]
    known = {"time"} | {f"{p}{c}" for p in ("", "tau_") for c in flat}
    # the other columns ``handdyn fit`` writes into simulated.csv (not used here, but not an error either)
    written = ("tau_flex_", "tau_ext_", "tau_star_", "tau_gravity_", "tau_passive_", "tau_contact_", "measured_")
    known |= {f"active_{d}" for d in lay.chains} | {f"{p}{c}" for p in written for c in flat}
    for c in cols:
        if c not in known and not c.startswith("status"):
            raise InputError("unexpected column", file=path, column=c, hint=hint)
    digits = []
    for i, ls in enumerate(labels):
        need = list(ls) + [f"tau_{c}" for c in ls]
        have = [c in cols for c in need]
        if all(have):
            digits.append(i)
        elif any(have):
            missing = need[have.index(False)]
            raise InputError("missing column (a chain needs all its angles and all its torques)",
                             file=path, column=missing)
    if not digits:
        raise InputError("no chain has its angle and torque columns", file=path, column=f"tau_{labels[0][0]}")
    n = len(df)
    if n == 0:
        raise InputError("no rows", file=path)

    def numeric(c):
        v = pd.to_numeric(df[c], errors="coerce").to_numpy(float)
        bad = np.where(~np.isfinite(v))[0]
        if bad.size:
            raise InputError("not a finite number", file=path, column=c, row=int(bad[0]) + 2)
        return v

    for c in cols:  # every numeric column, used or not: an empty cell anywhere means a truncated file
        if not c.startswith("status"):
            numeric(c)
    t = numeric("time")
    if np.any(np.diff(t) <= 0):
        raise InputError("time must be strictly increasing", file=path, column="time",
                         row=int(np.where(np.diff(t) <= 0)[0][0]) + 3)
    theta = np.full((n,) + lay.shape, np.nan)
    tau = np.full((n,) + lay.shape, np.nan)
    angles = {}
    for i in digits:
        for k, c in enumerate(labels[i]):
            angles[c] = numeric(c)
            theta[:, i, k] = np.radians(angles[c])
            tau[:, i, k] = numeric(f"tau_{c}")
    # the same plausibility rules as a trial file: degrees, physiological range (catches radians, 1e300);
    # these angles are in the model's convention, so a model's ranges apply as declared (no sign undone)
    ranges = ANGLE_RANGE_DEG if lay.ranges_deg is None else {
        labels[i][k]: lay.ranges_deg[i][k] for i in digits for k in range(len(labels[i]))}
    validate_angles(t, angles, path, ranges)
    return t, theta, tau, digits


def _fit_folder_table(folder: Path, trial_sha256: str) -> tuple[Path, dict]:
    """``FOLDER/simulated.csv`` of a Stage I results folder, checked: a regular file inside the folder (no
    symbolic link out of it), and, where the folder has its summary.json, one written by ``handdyn fit`` for
    the same trial file (same sha256), so forces are never labelled with another trial."""
    from ..core.io import read_text, file_sha256, loads_strict_json
    from ..errors import InputError

    folder = Path(folder)
    if not folder.is_dir():
        raise InputError("not a Stage I results folder", file=folder)
    table = folder / "simulated.csv"
    if table.is_symlink() or (table.exists() and folder.resolve() not in table.resolve().parents):
        raise InputError("is a symbolic link; results-folder files must lie inside the folder", file=table)
    info = {}
    sj = folder / "summary.json"
    if sj.is_symlink():
        raise InputError("is a symbolic link; results-folder files must lie inside the folder", file=sj)
    if sj.exists():
        summary = loads_strict_json(read_text(sj), sj)
        if not isinstance(summary, dict) or summary.get("command") != "fit":
            raise InputError("not the summary of a 'handdyn fit' results folder", file=sj, hint="key 'command'")
        want = (summary.get("input") or {}).get("sha256") if isinstance(summary.get("input"), dict) else None
        if want != trial_sha256:
            raise InputError("the fit was made from another trial file (input.sha256 differs)", file=sj,
                             hint="give the trial file that was fitted")
        info = {"fit_summary": str(sj), "fit_summary_sha256": file_sha256(sj)}
        # the terms the fit's torques carry, which Stage II records (and checks: the passive moment)
        info.update({k: summary[k] for k in ("gravity", "passive", "contact") if isinstance(summary.get(k), dict)})
    return table, info


def _check_fit_passive(fit_passive, passive: bool, model, fit_summary) -> None:
    """A fit simulated with the passive joint moments (``fit --passive``) wrote net torques (actuator plus
    passive moment): Stage II must subtract the same moment, so ``--no-passive`` or another model's passive
    coefficients would silently count the passive tissue as tendon force (or twice)."""
    from ..errors import InputError

    if not isinstance(fit_passive, dict) or not fit_passive.get("stage1"):
        return
    if not passive:
        raise InputError("the fit simulated the passive MCP moment (handdyn fit --passive), so its torques include "
                         "it: Stage II must subtract the same moment; leave out --no-passive", file=fit_summary)
    mine = {k: model.raw["tendons"]["passive_mcp"][k] for k in "abcd"}
    theirs = fit_passive.get("coefficients_abcd") or {}
    if any(theirs.get(k) != mine[k] for k in "abcd"):
        raise InputError(f"the fit's passive MCP moment ({theirs}) is not this model's [tendons.passive_mcp] "
                         f"({mine}): give the model the fit used (--model)", file=fit_summary)


def run_forces(trial_path: Path, out: Path, *, from_fit: Optional[Path] = None, passive: bool = True,
               model_path=None, form: str = "printed", hand_length=None, hand_breadth=None, fill_gaps=False,
               force: bool = False, cut: str = "none", lowpass=None, gravity=None, contact=None,
               palm_motion=None, quiet: bool = True, figure: bool = True) -> Path:
    """Library entry point of the command; returns the results folder.  ``gravity``: a
    :class:`~handdyn.core.gravity.Gravity` or its command-line text (None: none); ``contact``: a contact-force
    CSV (:func:`handdyn.core.io.read_contact_forces`) or None; ``palm_motion``: a palm-motion CSV
    (:func:`handdyn.core.io.read_palm_motion`) or None; all with the inverse-dynamics torques only (a Stage I
    fit's torques carry the fit's own gravity and contact, ``handdyn fit --gravity/--contact``, and no palm motion)."""
    import numpy as np
    import pandas as pd

    from ..core.contact import contact_summary
    from ..core.palm_motion import palm_motion_summary
    from ..core.gravity import as_gravity
    from ..core.io import file_sha256
    from ..core.parameters import DIGITS
    from ..core.results import OutputDir, provenance
    from ..errors import InputError
    from ..stage2.forces import NOT_COMPUTED, NOT_COMPUTED_NAME, OPTIMAL, STATUS_NAMES, TendonForceSolver
    from ..stage2.tendons import (MOMENT_MASK, N_TENDONS, ROWS, chain_tendon_params, network_chains,
                                  network_inputs, objective_mask, tendon_names, tendon_params)

    if form not in ("printed", "variant"):
        raise InputError(f"--form must be 'printed' or 'variant', not {form!r}")
    if cut not in ("auto", "none"):
        raise InputError(f"--cut must be 'auto' or 'none', not {cut!r}")
    from ..core.results import check_output

    grav = as_gravity(gravity)
    if grav.vector is not None and from_fit is not None:
        raise InputError("--gravity applies to the inverse-dynamics torques: the torques of a Stage I fit "
                         "carry the fit's own gravity (handdyn fit --gravity), so leave out --gravity here")
    if palm_motion is not None and from_fit is not None:
        raise InputError("--palm-motion applies to the inverse-dynamics torques: a Stage I fit does not model "
                         "the moving palm yet, so leave out --from-fit (or --palm-motion)")
    if contact is not None and from_fit is not None:
        raise InputError("--contact applies to the inverse-dynamics torques: a Stage I fit's torques carry the "
                         "fit's own contact (handdyn fit --contact), so leave out --contact here")
    check_output(out, force)
    hand = O.load_hand(model_path)
    model, lay = hand.parameters, hand.layout
    params = tendon_params(model)
    contact_forces, motion = O.read_extra_terms(contact, palm_motion, lay)
    mask = objective_mask(model)
    trial_path = Path(trial_path)
    if not trial_path.is_file():
        raise InputError("trial file not found", file=trial_path)
    source = {}
    if from_fit is not None:
        table, fit_info = _fit_folder_table(Path(from_fit), file_sha256(trial_path))
        _check_fit_passive(fit_info.get("passive"), passive, model, fit_info.get("fit_summary"))
        t, theta, tau, complete = read_torque_table(table, lay)
        source = {"torques": "stage I fit", "file": str(table), "sha256": file_sha256(table), **fit_info}
        meta = {"file": str(trial_path), "sha256": file_sha256(trial_path)}
        smoothing = None
    else:
        from ..core.inverse import no_complete_chain, trial_inverse_dynamics

        trial = O.read(trial_path, hand_length, hand_breadth, fill_gaps, lay)
        res = trial_inverse_dynamics(trial, hand, cut=cut, cutoff_hz=lowpass, gravity=grav,
                                     contact=contact_forces, palm_motion=motion)
        complete = list(res.digits)
        if not complete:
            raise no_complete_chain(lay, trial.present, trial_path, "tendon forces need them")
        t = res.kin.time + res.kin.t_offset
        theta, tau = res.kin.theta, res.tau
        source = {"torques": "inverse dynamics of the smoothed measurement"}
        meta = {"file": str(trial_path), "sha256": trial.extra.get("sha256") or file_sha256(trial_path),
                **trial.metadata()}
        smoothing = res.kin.info
    # Stage II solves the chains with a tendon network; every other chain is reported, never solved as zeros
    digits, why = network_chains(hand, complete)
    not_computed = {lay.chains[i]: {"status": NOT_COMPUTED_NAME, "message": w} for i, w in why.items()}
    names = [lay.chains[i] for i in digits]
    sel = np.asarray(digits, int)
    n = t.size
    C = lay.n_chains
    F = np.full((n, C, N_TENDONS), np.nan)
    status = np.full((n, C), NOT_COMPUTED)
    solver = r = None
    wall = 0.0
    if digits:
        sub = chain_tendon_params(params, names)
        t0 = _time.perf_counter()
        th_n, tau_n, abd = network_inputs(hand, digits, theta, tau)
        solver = TendonForceSolver(sub, form=form, passive=passive, cost_mask=mask, abduction_torque=abd,
                                   compare_variant=(form == "printed")).fit(th_n, tau_n)
        wall = _time.perf_counter() - t0
        r = solver.result_
        F[:, sel] = r.forces
        status[:, sel] = r.status

    # ---- tables ---------------------------------------------------------------------------------
    fcols = {"time": t}
    for i in digits:
        tn = tendon_names(lay.chains[i])
        for k in range(N_TENDONS):
            v = F[:, i, k]
            # a failed frame has no forces: its cells stay empty and the status column says why
            fcols[f"{lay.chains[i]}_{tn[k]}"] = v if np.isfinite(v).all() else \
                pd.Series(v).astype(object).where(np.isfinite(v), "")
    frame_status = []
    for row in status[:, sel]:
        bad = [f"{names[j]}:{STATUS_NAMES[int(s)]}" for j, s in enumerate(row) if s != OPTIMAL]
        frame_status.append(NOT_COMPUTED_NAME if not digits else "optimal" if not bad else ";".join(bad))
    df = pd.DataFrame(fcols)
    df.insert(1, "status", frame_status)
    mcols = {"time": t}
    for j, i in enumerate(digits):
        tn = tendon_names(lay.chains[i])
        for k in range(N_TENDONS):
            for rr, row in enumerate(ROWS):
                if MOMENT_MASK[rr, k]:
                    mcols[f"{lay.chains[i]}_{tn[k]}_{row}"] = r.moment_arms[:, j, rr, k]
    dma = pd.DataFrame(mcols)

    # ---- summary ----------------------------------------------------------------------------------
    per_digit = {}
    peak = {}
    for j, i in enumerate(digits):
        d = lay.chains[i]
        tn = tendon_names(d)
        st = r.status[:, j]
        per_digit[d] = {STATUS_NAMES[c]: int(np.sum(st == c)) for c in STATUS_NAMES}
        for k in range(N_TENDONS):
            v = r.forces[:, j, k]
            peak[f"{d}_{tn[k]}"] = float(np.nanmax(v)) if np.isfinite(v).any() else None
    gap = getattr(solver, "form_gap_", None)

    def stats(v):
        v = np.asarray(v, float)[np.isfinite(v)]
        return None if v.size == 0 else {"min": float(v.min()), "median": float(np.median(v)),
                                         "max": float(v.max())}

    tens = model.raw["tendons"]
    summary = {
        "command": "forces", **provenance(),
        "input": meta, "torque_source": source, "model": {"sources": list(model.sources)},
        "smoothing": smoothing,
        "settings": {"form": form, "passive_mcp_torque": passive,
                     "passive_in_stage1": bool((source.get("passive") or {}).get("stage1", False)),
                     "gravity": source.get("gravity") or grav.as_dict(),   # a fit's own, else this command's
                     "contact": (source.get("contact") or {"file": None}) if from_fit is not None
                                else contact_summary(res, lay),
                     "palm_motion": {"file": None} if from_fit is not None else palm_motion_summary(res, lay),
                     "objective_set": [n_ for n_, m_ in zip(tendon_names("index"), mask) if m_],
                     "specific_tension_N_cm2": tens["pcsa"]["specific_tension_n_cm2"],
                     "alpha_le_grid": None if solver is None else solver.grid, "digits_modelled": names},
        "not_computed": not_computed,
    }
    if r is not None:
        ok = r.status == OPTIMAL
        infeasible = [{"time": float(t[a]), "digit": names[b], "status": STATUS_NAMES[int(r.status[a, b])],
                       "residual": float(r.residual[a, b])} for a, b in zip(*np.where(~ok))][:50]
        summary.update({
            "status_counts": r.status_counts(), "status_counts_per_digit": per_digit,
            "success": r.success, "message": r.message,
            "failed_frames": infeasible,
            "peak_force_N": peak,
            "objective_Pa2": {"sum": float(np.nansum(r.objective)), "per_frame": stats(r.objective)},
            "max_equation_residual": float(np.nanmax(np.where(ok, r.residual, np.nan))) if ok.any() else None,
            "max_network_residual": float(np.nanmax(np.where(ok, r.network_residual, np.nan))) if ok.any() else None,
            "certified_gap": stats(r.certified_gap),
            "printed_vs_variant_relative_gap": stats(gap) if gap is not None else None,
            "frames_where_forms_differ": int(np.sum(np.asarray(gap) > 1e-6)) if gap is not None else None,
            "alpha_where_active": {nm: stats(r.alpha[..., q]) for q, nm in enumerate(("ui", "lum", "le"))},
            "convex_qps_solved": r.n_qp, "solve_wall_s": wall,
        })
    else:
        summary.update({
            "status_counts": {NOT_COMPUTED_NAME: int(n * C)}, "status_counts_per_digit": {},
            "success": False,
            "message": "no chain was solved: Stage II solves the chains with a tendon network (" + "; ".join(
                f"{d}: {w['message']}" for d, w in not_computed.items()) + ")",
            "failed_frames": [], "peak_force_N": {}, "convex_qps_solved": 0, "solve_wall_s": wall,
        })
    summary["units"] = {"time": "s", "force": "N", "moment_arm": "m",
                        "objective": "Pa^2 (sum of squared stress)", "residual": "N m (moment rows)",
                        "network_residual": "N (eq. 2.12-2.15 rows)"}
    with OutputDir(out, force=force) as od:
        od.write_csv("forces.csv", df)
        od.write_csv("moment_arms.csv", dma)
        od.write_json("summary.json", summary)
        if digits and figure:
            # the figures are drawn on the seed's four digits (the chains Stage II solves carry their names)
            F4 = np.full((n, len(DIGITS), N_TENDONS), np.nan)
            for i in digits:
                F4[:, DIGITS.index(lay.chains[i])] = F[:, i]
            seed_digits = [DIGITS.index(d) for d in names]
            title = f"{trial_path.stem}: tendon forces ({form} eq. 2.13, passive {'on' if passive else 'off'})"
            # by name: matplotlib only where they are drawn, the command's drawing processes when they run
            if 0 in seed_digits:
                od.figure("forces_index.png", "handdyn.stage2.figures:digit_forces", t, F4[:, 0], 0, title=title)
            od.figure("forces_digits.png", "handdyn.stage2.figures:all_digit_forces", t, F4, seed_digits,
                      title=title)
    return out


def run_demo_step(trial: Path, folder: Path) -> None:
    """``handdyn demo``: tendon forces of the demo trial by inverse dynamics, into ``folder/forces``."""
    run_forces(trial, Path(folder) / "forces", force=True)


def register(app: typer.Typer) -> None:
    @app.command("forces")
    def forces(
        trial: Path = typer.Argument(..., help="Trial file: CSV (time in s, <digit>_<joint> in deg) or .mot/.sto."),
        out: Path = O.OutOpt,
        from_fit: Optional[Path] = typer.Option(None, "--from-fit",
                                                help="Stage I results folder: use its simulated.csv angles and torques."),
        passive: bool = typer.Option(True, "--passive/--no-passive", help="Include the MCP passive torque (eq. 4.3)."),
        form: str = typer.Option("printed", "--form",
                                 help="'printed' eq. 2.13 (default, exact 1-D a_LE search) or 'variant' (1-2a_LE)(F10+F11)."),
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
        """Forces (N) of the 11 tendons of each digit from joint torques (Stage II).

        With --model, the model's chains with the finger tendon network are solved; every other chain is
        listed in summary.json not_computed (status "not computed" and why), never solved as zeros.

        Writes OUT/forces.csv (time s, status, <digit>_<tendon> N), OUT/moment_arms.csv
        (<digit>_<tendon>_<joint> m), OUT/summary.json and figures forces_index.png, forces_digits.png (not with
        --no-figure).
        Frames without a non-negative solution are reported as infeasible (empty force cells).
        """
        if figure and trial.is_file():
            from ..figure_process import start
            start(2)    # the figures' processes fork now, before JAX: matplotlib loads beside it
        run_forces(trial, out, from_fit=from_fit, passive=passive, model_path=model, form=form,
                   hand_length=hand_length, hand_breadth=hand_breadth, fill_gaps=fill_gaps, force=force,
                   cut=cut, lowpass=lowpass, gravity=gravity, contact=contact, palm_motion=palm_motion,
                   quiet=quiet, figure=figure)
        if not quiet:
            typer.echo(f"wrote {out}/forces.csv, moment_arms.csv, summary.json" + (", forces_*.png" if figure else ""))
