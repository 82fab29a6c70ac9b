"""``handdyn montecarlo``: the probabilistic model (source Ch. IV) on one measured movement."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from . import _options as O

_SOURCE_TABLE41 = {"FDP_DIP": (3.04, 0.29), "TE_DIP": (1.88, 0.19), "FDP_PIP": (7.05, 1.12),
                   "FDS_PIP": (5.27, 0.95), "ES_PIP": (2.92, 0.29), "FDP_MCP": (10.56, 1.32),
                   "FDS_MCP": (11.78, 1.38)}   # source Table 4.1, mm, mean (SD), N = 2000


def _passive_settings(mode: str) -> tuple[str, ...]:
    from ..errors import InputError

    table = {"both": ("with_passive", "without_passive"), "with": ("with_passive",),
             "without": ("without_passive",)}
    if mode not in table:
        raise InputError(f"--passive must be 'both', 'with' or 'without', not {mode!r}")
    return table[mode]


def run_montecarlo_command(trial_path: Path, out: Path, *, samples: int | None = None, seed: int = 0,
                           passive: str = "both", digit: str = "index", chunk: int | None = None,
                           model_path=None, hand_length=None, hand_breadth=None, fill_gaps=False,
                           cut: str = "auto", lowpass=None, force: bool = False, quiet: bool = True,
                           form: str = "printed", workers: int | None = None, scheduler: str | None = None) -> Path:
    """Library entry point of the command: sample, solve, write OUT; returns OUT.  ``digit``: a chain of the
    model with the finger tendon network (the seed's fingers)."""
    import numpy as np

    from ..analysis.probabilistic import MonteCarloTendonForces
    from ..core.signal import prepare_kinematics
    from ..errors import InputError
    from ..stage2.tendons import network_chains

    hand = O.load_hand(model_path)
    model, lay = hand.parameters, hand.layout
    if digit not in lay.chains:
        raise InputError(f"--digit must be one of the model's chains {', '.join(lay.chains)}, not {digit!r}")
    di = lay.chains.index(digit)
    _, why = network_chains(hand, [di])
    if di in why:
        # the probabilistic model samples the seed finger's anthropometry and tendon parameters
        raise InputError(f"chain {digit!r} is not computed by Stage II: {why[di]}", file=model_path)
    if hand.chains[di].tendon_network != "finger":
        # its priors are the planar finger's (three flexion joints, no ab/adduction torque)
        raise InputError(f"the probabilistic model samples the planar finger (tendon_network 'finger'); chain "
                         f"{digit!r} has the {hand.chains[di].tendon_network!r} network", file=model_path)
    if cut not in ("auto", "none"):
        raise InputError(f"--cut must be 'auto' or 'none', not {cut!r}")
    if samples is not None and samples < 2:
        raise InputError("--samples must be at least 2")
    if chunk is not None and chunk < 1:
        raise InputError("--chunk must be at least 1")
    settings = _passive_settings(passive)
    from ..core.results import check_output

    check_output(out, force)      # fail before minutes of sampling, not after
    trial = O.read(trial_path, hand_length, hand_breadth, fill_gaps, lay)
    if not trial.present[di, :3].all():
        k = int(np.flatnonzero(~trial.present[di, :3])[0])
        raise InputError(f"the {digit} finger needs all three joints (MCP, PIP, DIP)", file=trial_path,
                         column=lay.columns[di][k])
    kin = prepare_kinematics(trial, model, cut=cut, cutoff_hz=lowpass)
    # finished chunks are kept beside OUT until the results are written: an interrupted run (Ctrl-C, a
    # killed job) resumes from them with identical numbers
    ckpt = out.parent / f".{out.name}.montecarlo-checkpoint"
    est = MonteCarloTendonForces(model, n_samples=samples, seed=seed, passive=settings, digit=digit, chunk=chunk,
                                 form=form, workers=workers, scheduler=scheduler, checkpoint=ckpt)
    hb = None if trial.hand_breadth_m is None else trial.hand_breadth_m * 1e3
    if quiet:
        est.fit(kin.time, kin.theta[:, di, :3], kin.dtheta[:, di, :3], kin.ddtheta[:, di, :3],
                hand_length_mm=trial.hand_length_m * 1e3, hand_breadth_mm=hb)
    else:
        from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

        with Progress(TextColumn("montecarlo"), BarColumn(), TextColumn("{task.completed}/{task.total} chunks"),
                      TimeElapsedColumn(), TimeRemainingColumn(), transient=True) as bar:
            task = bar.add_task("solve", total=None)
            est.fit(kin.time, kin.theta[:, di, :3], kin.dtheta[:, di, :3], kin.ddtheta[:, di, :3],
                    hand_length_mm=trial.hand_length_m * 1e3, hand_breadth_mm=hb,
                    progress=lambda d, t: bar.update(task, completed=d, total=t))
    from ..errors import InternalError

    try:
        with O_dir(out, force) as od:
            write_results(od, est, kin, trial, trial_path=trial_path, model=model, seed=seed, cut=cut)
    except InternalError as e:
        # the solved chunks are not lost to a bug in the writing: the checkpoint stays for the re-run
        raise InternalError(f"{e.reason}; the solved chunks are kept in {ckpt} and a re-run resumes from "
                            "them") from e
    import shutil

    shutil.rmtree(ckpt, ignore_errors=True)
    if not quiet and not est.success_:
        typer.echo(est.message_)     # failed frames: how many, when, and the samples the statistics use
    return out


def O_dir(out, force):
    from ..core.results import OutputDir

    return OutputDir(out, force=force)


def write_results(od, est, kin, trial, *, trial_path, model, seed, cut) -> dict:
    """Write every output of a fitted :class:`MonteCarloTendonForces` into the open OutputDir ``od``;
    returns the summary dict.

    Failed sample-frames are results: NaN forces stored as the netCDF fill value with their status; every
    statistic is over each setting's complete samples (``est.failures_[k].complete``), the per-frame
    variant (columns ``*_per_frame_*``) over the samples solved at each frame."""
    import numpy as np
    import pandas as pd
    from ..analysis import mc_figures as F
    from ..analysis.probabilistic import PARAMETER_UNITS, fit_gamma, flexor_moment_arms
    from ..core.netcdf import LabelledData, Variable
    from ..core.results import NETCDF_FILL_VALUE, blank_missing, provenance
    from ..stage2.forces import STATUS_NAMES
    from ..stage2.tendons import TENDONS

    res = est.result_
    dist = est.distribution_
    pr = model.raw.get("probabilistic", {})
    time = res.time
    T = time.size
    thr = est.threshold
    settings = list(res.forces)
    fail = est.failures_
    used = {k: fail[k].complete for k in settings}
    codes = ", ".join(f"{c} {n}" for c, n in STATUS_NAMES.items())

    # ---- netCDF: every sample's forces, torques and parameters; failed frames hold the fill value
    data = {f"forces_{k}": (("sample", "time", "tendon"), res.forces[k],
                            {"units": "N", "long_name": f"tendon forces, {k} (absent where status != 0)"})
            for k in settings}
    data.update({f"status_{k}": (("sample", "time"), res.status[k].astype(np.int8),
                                 {"long_name": f"Stage II status per sample and frame, {k}",
                                  "flag_values": np.array(list(STATUS_NAMES), np.int8),
                                  "flag_meanings": " ".join(STATUS_NAMES.values())}) for k in settings})
    data.update({f"complete_{k}": (("sample",), used[k].astype(np.int8),
                                   {"long_name": f"1: solved at every frame, {k} (the samples the statistics "
                                                 "use)"}) for k in settings})
    data.update({f"deterministic_forces_{k}": (("time", "tendon"), res.deterministic[k]) for k in settings})
    data.update({f"deterministic_status_{k}": (("time",), np.asarray(res.deterministic_status[k]).astype(np.int8))
                 for k in settings})
    data["tau"] = (("sample", "time", "joint"), res.tau)
    data["deterministic_tau"] = (("time", "joint"), res.deterministic_tau)
    data["theta"] = (("time", "joint"), res.theta)
    data["parameters"] = (("sample", "parameter"), res.samples.values)
    ds = LabelledData(data, coords={"sample": np.arange(res.samples.values.shape[0]), "time": time,
                                  "tendon": list(TENDONS), "joint": ["mcp", "pip", "dip"],
                                  "parameter": list(res.samples.names)},
                    attrs={"units_forces": "N", "units_tau": "N m", "units_theta": "rad", "units_time": "s",
                           "parameter_units": ", ".join(f"{n}: {u}" for n, u in PARAMETER_UNITS.items()),
                           "status_codes": f"{codes} (forces absent unless optimal)",
                           "missing_values": f"failed frames: netCDF _FillValue {NETCDF_FILL_VALUE:g}",
                           "digit": res.digit, "seed": int(seed), "source": "handdyn montecarlo (source Ch. IV)"})
    for k, v in ds.variables.items():      # zlib: silent tendons (exact zeros) and int8 status compress well
        if v.values.ndim >= 2:
            ds[k] = Variable(*v[:3], compress=True)
    od.write_netcdf("forces.nc", ds, fill_value=NETCDF_FILL_VALUE)

    # ---- force statistics over time: over the complete samples, and the per-frame variant beside them
    cols = {"time": time}
    for k in settings:
        st, sf = est.statistics_[k], est.statistics_per_frame_[k]
        for c, nm in enumerate(("fdp", "fds")):
            cols[f"{nm}_mean_{k}"] = st.mean[:, c]
            cols[f"{nm}_sd_{k}"] = st.sd[:, c]
            cols[f"{nm}_deterministic_{k}"] = res.deterministic[k][:, c]
        cols[f"p_fds_active_{k}"] = st.p_fds_active
        cols[f"n_valid_{k}"] = st.n_valid
        cols[f"n_failed_{k}"] = fail[k].failed_per_frame
        for c, nm in enumerate(("fdp", "fds")):
            cols[f"{nm}_mean_per_frame_{k}"] = sf.mean[:, c]
            cols[f"{nm}_sd_per_frame_{k}"] = sf.sd[:, c]
        cols[f"p_fds_active_per_frame_{k}"] = sf.p_fds_active
        cols[f"n_valid_per_frame_{k}"] = sf.n_valid
    od.write_csv("force_statistics.csv", blank_missing(pd.DataFrame(cols)))

    # ---- Table 4.1, per setting over its complete samples
    rows = []
    for k in settings:
        for key, (m, s) in est.table41_[k].items():
            tendon, joint = key.split("_")
            src = _SOURCE_TABLE41.get(key, (None, None))
            rows.append({"setting": k, "n_samples": fail[k].n_complete, "joint": joint, "tendon": tendon,
                         "mean_mm": m, "sd_mm": s, "source_mean_mm": src[0], "source_sd_mm": src[1]})
    od.write_csv("table41_moment_arms.csv", blank_missing(pd.DataFrame(rows)))

    # ---- postures: moment arms at one posture, force distributions with gamma fits (complete samples)
    frac = [float(f) for f in pr.get("posture_fractions", [0.25, 0.5, 0.75])]
    frames = sorted({min(T - 1, max(0, int(round(f * (T - 1))))) for f in frac})
    hist_frame = min(T - 1, max(0, int(round(float(pr.get("histogram_posture_fraction", 0.5)) * (T - 1)))))
    arms = flexor_moment_arms(res.theta, res.samples.values, res.samples.names)
    forces_used = {k: res.forces[k][used[k]] for k in settings}
    gam = []
    for k in settings:
        for fi in frames:
            for c, nm in enumerate(("FDP", "FDS")):
                v = forces_used[k][:, fi, c]
                g = fit_gamma(v)
                gam.append({"setting": k, "time_s": float(time[fi]), "frame": int(fi), "tendon": nm,
                            "n_samples": int(v.size),
                            "mean_N": float(np.mean(v)) if v.size else None,
                            "sd_N": float(np.std(v, ddof=1)) if v.size > 1 else None,
                            "p_above_threshold": float(np.mean(v > thr)) if v.size else None,
                            "gamma_shape": None if g is None else g.shape,
                            "gamma_scale_N": None if g is None else g.scale,
                            "zero_fraction": None if g is None else g.zero_fraction,
                            "ks_statistic": None if g is None else g.ks_statistic,
                            "ks_pvalue": None if g is None else g.ks_pvalue})
    od.write_csv("force_distributions.csv", blank_missing(pd.DataFrame(gam)))

    # ---- figures
    groups = {f"{k} (N = {fail[k].n_complete})": used[k] for k in settings}
    od.savefig("forces_mean_sd.png", F.force_profiles(time, est.statistics_, res.deterministic))
    od.savefig("moment_arms_posture.png", F.moment_arm_histograms(
        {g: {a: v[u, hist_frame] for a, v in arms.items()} for g, u in groups.items()},
        f"moment arms at t = {time[hist_frame]:.2f} s, samples solved at every frame"))
    od.savefig("moment_arms_movement.png", F.moment_arm_histograms(
        {g: {a: v[u].ravel() for a, v in arms.items()} for g, u in groups.items()},
        "moment arms over the whole movement, samples solved at every frame"))
    od.savefig("force_distributions.png", F.force_distributions(forces_used, time, frames))
    od.savefig("p_fds_active.png", F.fds_active_probability(time, est.statistics_, thr))

    # ---- summary.json
    def st_json(k):
        st, sf = est.statistics_[k], est.statistics_per_frame_[k]
        det = res.deterministic[k]
        peak = {n: float(np.nanmax(st.mean[:, c])) if np.isfinite(st.mean[:, c]).any() else None
                for c, n in enumerate(("FDP", "FDS"))}
        return {"statistics_over": f"the {fail[k].n_complete} of {fail[k].n_samples} samples solved at every frame",
                "n_samples_used": fail[k].n_complete,
                "force_range_N": {n: list(v) for n, v in st.force_range.items()},
                "p_fds_active_range": list(st.p_fds_active_range),
                "switch_time_s": st.switch_time_s,
                "fds_dominant_at_start": st.fds_dominant_start,
                "max_before_switch_mean_sd_N": {n: list(v) for n, v in st.max_before_switch.items()},
                "max_after_switch_mean_sd_N": {n: list(v) for n, v in st.max_after_switch.items()},
                "fraction_samples_fdp_dominant_throughout": st.fdp_dominant_throughout,
                "peak_mean_N": peak,
                "per_frame_variant": {
                    "note": "each frame over the samples solved at that frame (subsets differ between frames)",
                    "p_fds_active_range": list(sf.p_fds_active_range), "switch_time_s": sf.switch_time_s,
                    "n_valid_range": [int(sf.n_valid.min()), int(sf.n_valid.max())]},
                "deterministic": {"peak_N": {"FDP": float(np.nanmax(det[:, 0])) if np.isfinite(det[:, 0]).any() else None,
                                             "FDS": float(np.nanmax(det[:, 1])) if np.isfinite(det[:, 1]).any() else None},
                                  "fds_silent_frames": int(np.sum(det[:, 1] <= thr)),
                                  "switch_time_s": _switch(time, det),
                                  "status_counts": {n: int(np.sum(res.deterministic_status[k] == c))
                                                    for c, n in STATUS_NAMES.items()}},
                "status_counts": fail[k].status_counts,
                "failures": fail[k].as_dict(time)}

    summary = {
        "command": "montecarlo", **provenance(),
        "input": {"file": str(trial_path), "sha256": trial.extra.get("sha256"), **trial.metadata()},
        "model": {"sources": list(model.sources)}, "smoothing": kin.info,
        "settings": {"samples": int(res.samples.values.shape[0]), "seed": int(seed), "digit": res.digit,
                     "chunk_samples": res.chunk, "passive": settings, "cut": cut,
                     "form": est.form, "fds_active_threshold_N": thr, "nonphysical": dist.nonphysical,
                     "posture_frames": frames, "histogram_frame": hist_frame},
        "movement": {"n_frames": int(T), "duration_s": float(time[-1] - time[0]), "t_offset_s": kin.t_offset,
                     "range_deg": {j: float(np.degrees(np.ptp(res.theta[:, i]))) for i, j in
                                   enumerate(("mcp", "pip", "dip"))}},
        "distribution": {n: {"kind": dist.kind[i], "mean": float(dist.mean[i]), "sd": float(dist.sd[i]),
                             "unit": PARAMETER_UNITS[n],
                             "sample_mean": float(res.samples.values[:, i].mean()),
                             "sample_sd": float(res.samples.values[:, i].std(ddof=1))}
                         for i, n in enumerate(dist.names)},
        "nonphysical_draws": res.samples.counts(),
        "table41_moment_arms_mm": {k: {"n_samples": fail[k].n_complete,
                                       **{a: {"mean": m, "sd": s, "source": _SOURCE_TABLE41.get(a)}
                                          for a, (m, s) in est.table41_[k].items()}} for k in settings},
        "torque_peak_abs_mean_Nm": {j: float(np.mean(np.max(np.abs(res.tau[..., i]), axis=1)))
                                    for i, j in enumerate(("mcp", "pip", "dip"))},
        "results": {k: st_json(k) for k in settings},
        "success": bool(res.success), "message": res.message,
        "units": {"time": "s", "force": "N", "torque": "N m", "moment_arm": "mm"},
    }
    od.write_json("summary.json", summary)
    return summary


def _switch(time, det):
    from ..analysis.probabilistic import switch_time

    return switch_time(time, det[:, 0], det[:, 1])


def run_demo_step(trial_csv_path, demo_tmp_folder) -> Path:
    """The demo's Monte-Carlo step: 100 samples (both passive settings, one chunk each) into
    ``<folder>/montecarlo``; small because the printed-form search without passive torque costs about
    20 convex QPs per frame."""
    out = Path(demo_tmp_folder) / "montecarlo"
    return run_montecarlo_command(Path(trial_csv_path), out, samples=100, seed=0, chunk=100, force=True, quiet=True)


def register(app: typer.Typer) -> None:
    @app.command("montecarlo")
    def montecarlo(
        trial: Path = typer.Argument(..., help="Trial file: CSV (time in s, <digit>_<joint> in deg) or .mot/.sto."),
        out: Path = O.OutOpt,
        samples: Optional[int] = typer.Option(None, "--samples", "-n", help="Monte-Carlo samples (default 2000)."),
        seed: int = typer.Option(0, "--seed", help="Random seed; the same seed gives the same results bit for bit."),
        with_passive: Optional[bool] = typer.Option(
            None, "--with-passive/--without-passive", help="Only with / only without the passive MCP torque."),
        both: bool = typer.Option(False, "--both", help="Both with and without passive torque (the default)."),
        digit: str = typer.Option("index", "--digit", help="Digit to model (index, middle, ring, little)."),
        chunk: Optional[int] = typer.Option(None, "--chunk", help="Samples solved together (memory; default 500)."),
        model: Optional[Path] = O.ModelOpt,
        hand_length: Optional[float] = O.HandLengthOpt,
        hand_breadth: Optional[float] = O.HandBreadthOpt,
        fill_gaps: bool = O.FillGapsOpt,
        cut: str = O.CutOpt,
        lowpass: Optional[float] = O.CutoffOpt,
        force: bool = O.ForceOpt,
        quiet: bool = O.QuietOpt,
        workers: Optional[int] = typer.Option(None, "--workers", help="Solve the chunks on a local Dask cluster."),
        scheduler: Optional[str] = typer.Option(None, "--scheduler", help="Solve the chunks on an existing Dask "
                                                                          "scheduler (address)."),
    ):
        """Tendon-force distributions of one measured movement by Monte-Carlo sampling of the model parameters.

        Writes OUT/forces.nc (every sample's forces N, sample x time x tendon; torques; parameters),
        force_statistics.csv (mean, SD, deterministic FDP/FDS N, P(FDS > 0.01 N) over time),
        table41_moment_arms.csv (mm), force_distributions.csv (gamma fits), figures and summary.json.
        Frames a sample cannot be solved at are kept as results (netCDF fill value, status per sample and
        frame); the statistics use the samples solved at every frame, and summary.json counts the others:
        when in the movement they fail and how their parameters differ.
        """
        mode = "both" if (both or with_passive is None) else ("with" if with_passive else "without")
        run_montecarlo_command(trial, out, samples=samples, seed=seed, passive=mode, digit=digit, chunk=chunk,
                               model_path=model, hand_length=hand_length, hand_breadth=hand_breadth,
                               fill_gaps=fill_gaps, cut=cut, lowpass=lowpass, force=force, quiet=quiet,
                               workers=workers, scheduler=scheduler)
        if not quiet:
            typer.echo(f"wrote {out}/forces.nc, force_statistics.csv, table41_moment_arms.csv, "
                       "force_distributions.csv, summary.json and figures")
