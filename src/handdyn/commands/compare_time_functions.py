"""``handdyn compare-time-functions``: Stage I fits of every trial of a folder with several families of rising
time functions (source Ch. V: the gamma/beta pair was chosen "somewhat arbitrarily"), compared by RMSE,
torque NMSE and information criteria (:mod:`handdyn.stage1.model_selection`)."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from . import _options as O

DEFAULT_FAMILIES = ("gamma", "lognormal", "minjerk")


def prepare_folder(folder: Path, hand, *, hand_length=None, hand_breadth=None, fill_gaps=False, cut="auto",
                   select=True, glob="*", limit=None):
    """Read, smooth and cut every trial of a folder for the model ``hand`` (a :class:`handdyn.model.Model`):
    list of (file, trial, kin, selection, digits (layout indices), chain groups) and {file name: reason} of
    the skipped ones."""
    from ..core.io import find_trials
    from ..errors import HanddynError, InputError
    from ..stage1.selection import fit_window

    lay = hand.layout
    files = find_trials(folder)
    if glob != "*":
        files = [p for p in files if p.match(glob)]
    if limit:
        files = files[: int(limit)]
    if not files:
        raise InputError("no trial files" + (f" match --glob {glob!r}" if glob != "*" else "") + " in the folder",
                         file=folder)
    prepared, skipped = [], {}
    for f in files:
        try:
            trial = O.read(f, hand_length, hand_breadth, fill_gaps, lay)
            kin, sel, _ = fit_window(trial, hand.parameters, cut, None)
        except HanddynError as e:
            skipped[f.name] = str(e)
            continue
        digits = [i for i in kin.complete_digits() if (not select or sel[lay.chains[i]].ok)]
        if not digits:
            skipped[f.name] = "no digit passes the selection" if select else "no complete digit"
            continue
        prepared.append((f, trial, kin, sel, digits, hand.chain_groups(trial.hand_length_m, trial.hand_breadth_m)))
    return prepared, skipped


def compare_families(prepared, model, families, *, chunk: int = 4, progress=None) -> "pd.DataFrame":
    """Fit every prepared trial (:func:`prepare_folder`) with every family; one row per (family, trial, digit)
    with rmse_<joint> (deg), nmse_<joint> (the chain's own joints), duration_s (the whole analysis window),
    aic, bic (6 parameters per joint: 18 for a finger) and success."""
    import numpy as np
    import pandas as pd

    from ..stage1.hand import fit_model_hands
    from ..stage1.identify import ActuatorIdentifier, fit_group
    from ..stage1.model_selection import criteria_from_rmse

    rows = []
    for fam in families:
        for c in range(0, len(prepared), chunk):
            part = prepared[c:c + chunk]
            fits = fit_model_hands([p[2] for p in part], [p[5] for p in part], [p[4] for p in part],
                                   lambda: ActuatorIdentifier("lm", model=model, family=fam), fit_group)
            for (f, trial, kin, sel, digits, _), fit_list in zip(part, fits):
                for _, idf in fit_list:
                    dt = idf.problem_.dt
                    cut = float(kin.info["lowpass_hz"])
                    for di in idf.digits_:
                        fit = idf.result_.digits[idf.digit_names_[di]]
                        # the RMSE covers the whole analysis window (pre-onset frames included), so does n_eff
                        frames = int(idf.problem_.frames[idf.digits_.index(di)])
                        dur = (frames - 1) * dt
                        ic = criteria_from_rmse(fit.rmse_deg[None], [frames], dt, cut, 6 * len(fit.joints))
                        rows.append({"family": fam, "trial": trial.name, "subject": trial.subject,
                                     "digit": fit.digit,
                                     **{f"rmse_{j}": float(v) for j, v in zip(fit.joints, fit.rmse_deg)},
                                     **{f"nmse_{j}": float(v) for j, v in zip(fit.joints, fit.torque_nmse)},
                                     "rmse_mean": float(np.mean(fit.rmse_deg)),
                                     "nmse_max": float(np.max(fit.torque_nmse)),
                                     "duration_s": dur, "n_eff": float(ic["n_eff"]), "aic": float(ic["aic"]),
                                     "bic": float(ic["bic"]),
                                     "success": bool(fit.success)})
            if progress is not None:
                progress(fam, min(c + chunk, len(prepared)), len(prepared))
    return pd.DataFrame(rows)


def family_table(df, tol: float) -> "pd.DataFrame":
    """Per family: digit-trials, mean (SD) RMSE (deg), median torque NMSE, share within the torque tolerance,
    summed AIC and BIC and their differences from the first family, and how often each family has the
    lowest BIC of a digit-trial.  Only digit-trials fitted, with finite errors, by every family are compared
    (sums over different sets would not compare); ``n_not_finite`` counts the family's digit-trials left
    out because its own fit diverged (non-finite RMSE, NMSE or criterion)."""
    import numpy as np
    import pandas as pd

    fams = list(dict.fromkeys(df["family"]))
    key = ["trial", "digit"]
    # rmse_mean and nmse_max are NaN when any of the chain's own joints diverged; per-joint columns of joints
    # other chains have are empty in this row and say nothing about its fit
    num = ["rmse_mean", "nmse_max", "aic", "bic"]
    finite = pd.Series(np.isfinite(df[num].to_numpy(float)).all(axis=1), index=df.index)
    common = df[finite].groupby(key)["family"].nunique()
    common = common[common == len(fams)].index
    d = df.set_index(key).loc[common].reset_index()
    best = d.loc[d.groupby(key)["bic"].idxmin(), "family"].value_counts()
    nm_cols = [c for c in d.columns if c.startswith("nmse_") and c != "nmse_max"]
    rows = []
    ref = None
    for f in fams:
        g = d[d["family"] == f]
        aic, bic = float(g["aic"].sum()), float(g["bic"].sum())
        if ref is None:
            ref = (aic, bic)
        nm = g[nm_cols].to_numpy(float)
        nm = nm[np.isfinite(nm)]     # the chains' own joints (a compared fit has them all finite)
        rows.append({"family": f, "n_digit_trials": int(len(g)), "rmse_mean_deg": float(g["rmse_mean"].mean()),
                     "rmse_sd_deg": float(g["rmse_mean"].std(ddof=1)) if len(g) > 1 else 0.0,
                     "rmse_median_deg": float(g["rmse_mean"].median()),
                     "torque_nmse_median": float(np.median(nm)), "torque_nmse_mean": float(np.mean(nm)),
                     "within_torque_tol": float(np.mean(g["nmse_max"] < tol)),
                     "aic_sum": aic, "bic_sum": bic, "delta_aic": aic - ref[0], "delta_bic": bic - ref[1],
                     "best_bic_count": int(best.get(f, 0)),
                     "n_not_finite": int((~finite[df["family"] == f]).sum())})
    return pd.DataFrame(rows)


def family_figure(df, families):
    """RMSE per family (box plots over digit-trials), per-digit-trial BIC difference from the first family,
    and the rising functions themselves at alpha = 10 1/s, beta = 5 (T = 1 s)."""
    import jax.numpy as jnp
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from ..stage1.actuator import get_family

    fig, ax = plt.subplots(1, 3, figsize=(13, 3.8))
    # diverged fits (non-finite errors) are counted in the table, not drawn
    data = [v[np.isfinite(v)] for v in (df.loc[df["family"] == f, "rmse_mean"].to_numpy(float) for f in families)]
    ax[0].boxplot(data, showfliers=False)
    ax[0].set_xticks(range(1, len(families) + 1), families)
    ax[0].set_ylabel("RMSE per digit-trial (deg, mean of joints)")
    ax[0].set_title("kinematic error")
    piv = df.pivot_table(index=["trial", "digit"], columns="family", values="bic").dropna()
    for i, f in enumerate(families[1:], start=1):
        if f in piv:
            v = (piv[f] - piv[families[0]]).to_numpy(float)
            v = v[np.isfinite(v)]
            ax[1].hist(v, bins=30, alpha=0.5, label=f"{f} - {families[0]}")
    ax[1].axvline(0, color="k", lw=0.8)
    ax[1].set_xlabel("BIC difference per digit-trial (< 0: better than " + families[0] + ")")
    ax[1].legend(fontsize=8)
    ax[1].set_title("information criterion")
    t = np.linspace(0, 1.0, 201)
    for f in families:
        fam = get_family(f)
        l, = ax[2].plot(t, np.asarray(fam.flexor(jnp.asarray(t), 1.0, 10.0)), label=f"{f} q")
        ax[2].plot(t, np.asarray(fam.extensor(jnp.asarray(t), 1.0, 5.0)) / 5.0, "--", color=l.get_color(),
                   label=f"{f} s/beta")
    ax[2].set_xlabel("t (s), T = 1 s, alpha = 10 1/s, beta = 5")
    ax[2].set_ylabel("activation")
    ax[2].legend(fontsize=7, ncol=2)
    ax[2].set_title("rising functions")
    fig.tight_layout()
    return fig


def run_compare(folder: Path, out: Path, *, families=DEFAULT_FAMILIES, model_path=None, hand_length=None,
                hand_breadth=None, fill_gaps=False, cut="auto", select=True, glob="*", limit=None, force=False,
                quiet=True) -> dict:
    """Library entry point of ``handdyn compare-time-functions``; returns the summary."""
    import time

    from ..core.results import OutputDir, blank_missing, provenance
    from ..errors import InputError
    from ..stage1.actuator import get_family

    families = [f.strip() for f in families if f.strip()]
    if len(families) < 2:
        raise InputError("--families needs at least two time-function families to compare")
    for f in families:
        get_family(f)
    if cut not in ("auto", "none"):
        raise InputError(f"--cut must be 'auto' or 'none', not {cut!r}")
    hand = O.load_hand(model_path)
    model = hand.parameters
    t0 = time.perf_counter()
    with OutputDir(out, force=force) as od:
        prepared, skipped = prepare_folder(Path(folder), hand, hand_length=hand_length, hand_breadth=hand_breadth,
                                           fill_gaps=fill_gaps, cut=cut, select=select, glob=glob, limit=limit)
        if not prepared:
            raise InputError("no trial has a digit to fit", file=folder)
        say = None if quiet else (lambda f, i, n: typer.echo(f"  {f}: {i}/{n} trials", err=True))
        df = compare_families(prepared, model, families, progress=say)
        tol = float(model.section("stage1")["torque_nmse_tol"])
        tab = family_table(df, tol)
        od.write_csv("fits.csv", blank_missing(df))          # a diverged fit: empty cells
        od.write_csv("table_time_functions.csv", blank_missing(tab))
        od.savefig("time_functions.png", family_figure(df, families))
        summary = {"command": "compare-time-functions", **provenance(),
                   "input": {"folder": str(folder), "n_trials": len(prepared), "glob": glob, "limit": limit,
                             "selection": "qualifying digits" if select else "every complete digit"},
                   "families": {f: get_family(f).description for f in families},
                   "information_criterion": "AIC/BIC on kinematic residuals over the whole analysis window, n_eff "
                                            "= 2 x low-pass cut-off x window per digit, its joints one "
                                            "series (handdyn.stage1.model_selection); 6 parameters per joint "
                                            "(18 per finger); "
                                            "sums over digit-trials fitted by every family",
                   "table": tab.to_dict("records"), "skipped": skipped, "wall_time_s": time.perf_counter() - t0,
                   "units": {"rmse": "deg", "torque_nmse": "1", "duration": "s"}}
        od.write_json("summary.json", summary)
    return summary


def register(app: typer.Typer) -> None:
    @app.command("compare-time-functions")
    def compare_time_functions(
        folder: Path = typer.Argument(..., help="Folder of trial files (CSV + JSON sidecars, .mot/.sto)."),
        out: Path = O.OutOpt,
        families: str = typer.Option(",".join(DEFAULT_FAMILIES), "--families",
                                     help="Comma-separated time-function families (the first is the reference)."),
        model: Optional[Path] = O.ModelOpt,
        hand_length: Optional[float] = O.HandLengthOpt,
        hand_breadth: Optional[float] = O.HandBreadthOpt,
        fill_gaps: bool = O.FillGapsOpt,
        cut: str = O.CutOpt,
        select: bool = typer.Option(True, "--select/--all-digits", help="Fit only the 'well-coordinated' digits (default) or every complete digit."),
        glob: str = O.GlobOpt,
        limit: Optional[int] = typer.Option(None, "--limit", help="Only the first N trials."),
        force: bool = O.ForceOpt,
        quiet: bool = O.QuietOpt,
    ):
        """Fit every trial with each family of rising time functions and compare them.

        Writes OUT/fits.csv (per family, trial and digit: rmse_<joint> deg, nmse_<joint>, AIC, BIC),
        OUT/table_time_functions.csv (per family: mean RMSE, median torque NMSE, summed AIC/BIC and their
        differences from the first family), OUT/time_functions.png and OUT/summary.json.
        """
        s = run_compare(folder, out, families=families.split(","), model_path=model, hand_length=hand_length,
                        hand_breadth=hand_breadth, fill_gaps=fill_gaps, cut=cut, select=select, glob=glob,
                        limit=limit, force=force, quiet=quiet)
        if not quiet:
            typer.echo(f"compared {len(s['families'])} families on {s['input']['n_trials']} trials; wrote {out}")
