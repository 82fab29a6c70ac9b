"""Issue 9.2: numerical faults are detected, recorded per digit / frame in summary.json, shown in the report's
'numerical status' table, and never reach an output file as NaN.

Faults injected: an identification whose parameters are pinned at its bounds (gain bounds far above any
finger's, via a model override) and a simulation that diverges (the simulator made to return non-finite
values for one digit); a frame whose torque the tendons cannot produce (infeasible Stage II frame).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from handdyn.core.io import write_trial_csv
from handdyn.examples import make_example_trial


def _assert_no_nan_outputs(folder: Path):
    """No NaN/inf in any CSV, JSON, .mot/.sto or netCDF file of a results folder."""
    n = 0
    for p in sorted(folder.rglob("*")):
        if p.suffix == ".json":
            json.loads(p.read_text(), parse_constant=lambda c: pytest.fail(f"{p.name}: {c} in JSON"))
        elif p.suffix == ".csv":
            df = pd.read_csv(p, keep_default_na=False)
            for c in df.columns:
                v = pd.to_numeric(df[c], errors="coerce").to_numpy(float)
                text = df[c].astype(str).str.lower()
                assert not text.isin(["nan", "inf", "-inf", "infinity"]).any(), (p.name, c)
                assert not np.isinf(v).any(), (p.name, c)
        elif p.suffix in (".mot", ".sto"):
            assert "nan" not in p.read_text().lower() and "inf\t" not in p.read_text().lower(), p.name
        elif p.suffix == ".nc":
            import xarray as xr

            with xr.open_dataset(p, engine="h5netcdf", mask_and_scale=False) as ds:
                for v in ds.data_vars:
                    if np.issubdtype(ds[v].dtype, np.floating):
                        assert np.isfinite(ds[v].values).all(), (p.name, v)
        else:
            continue
        n += 1
    assert n > 0


# --------------------------------------------------------------------------------------- Stage I faults
@pytest.fixture(scope="module")
def faulty_fit(tmp_path_factory):
    """One real fit of a 1 s synthetic four-digit trial, with both Stage I faults injected."""
    from handdyn.commands.fit import run_fit
    from handdyn.stage1 import identify

    from handdyn.stage1.synthetic import make_synthetic_trials

    d = tmp_path_factory.mktemp("faulty")
    # the trial of tests/test_stage1_cli.py (same shapes, so the compiled simulator is shared)
    trial = d / "syn.csv"
    write_trial_csv(make_synthetic_trials(1, seed=3, T_range=(1.0, 1.0))[0].trial, trial)
    model = d / "stiff.toml"
    # gains of 10-100 N m/rad: a hundred to a thousand times a finger's; the identification is pinned at its
    # lower bounds and cannot reach the torque tolerance
    model.write_text("[stage1]\ngain_min = 10.0\ngain_max = 100.0\n")
    real = identify.simulate_fit

    def diverging(params, data, dt, **kw):
        sim = real(params, data, dt, **kw)
        if np.asarray(sim.theta).shape[0] < 2:
            return sim
        return sim._replace(**{f: _poison(np.asarray(getattr(sim, f)))
                               for f in ("theta", "dtheta", "tau", "tau_flex", "tau_ext")})

    mp = pytest.MonkeyPatch()
    mp.setattr(identify, "simulate_fit", diverging)
    try:
        out = d / "fit"
        run_fit(trial, out, model_path=model, cut="none", force=False)
    finally:
        mp.undo()
    return trial, out


def _poison(a):
    """The second digit of the batch (middle) 'diverges' from frame 12 on: inf, then NaN (as an overflow would)."""
    a = a.copy()
    a[1, 12:14] = np.inf
    a[1, 14:] = np.nan
    return a


@pytest.mark.slow
def test_fit_faults_in_summary(faulty_fit):
    trial, out = faulty_fit
    s = json.loads((out / "summary.json").read_text())
    from handdyn.core.io import file_sha256

    # provenance (issue 9.4): version, settings, input checksum
    assert s["handdyn_version"] and s["settings"]["method"] == "lm" and s["input"]["sha256"] == file_sha256(trial)
    assert s["success"] is False
    idx, mid = s["digits"]["index"], s["digits"]["middle"]
    # at its bounds: every parameter flagged, the torque tolerance missed, and said so
    assert idx["success"] is False and "torque-nmse-above-tol" in idx["status"]
    gains = {f"{g}_{j}" for g in ("kp_flex", "kp_ext", "kd_flex", "kd_ext") for j in ("mcp", "pip", "dip")}
    assert gains <= set(idx["weakly_identified"])
    assert all(10.0 * (1 - 1e-9) <= idx["params"][g][j] <= 100.0 * (1 + 1e-9) for g in ("kp_flex", "kd_flex")
               for j in ("mcp", "pip", "dip"))
    # diverged: reported, never written
    assert mid["success"] is False and "simulation-not-finite" in mid["status"]
    assert s["diverged_digits"] == ["middle"]
    assert all(v is None for v in s["rmse_deg"]["middle"].values())
    sim = pd.read_csv(out / "simulated.csv")
    assert "index_mcp" in sim and "little_dip" in sim
    assert not any(c.startswith("middle") or "_middle_" in c for c in sim.columns)
    assert "middle" not in (out / "simulated.mot").read_text()


@pytest.mark.slow
def test_fit_faults_never_write_nan(faulty_fit):
    _assert_no_nan_outputs(faulty_fit[1])


@pytest.mark.slow
def test_fit_faults_shown_in_report(faulty_fit, cli):
    _, out = faulty_fit
    res = cli("-q", "report", out, "-o", out.parent / "fit.html")
    assert res.code == 0, res
    text = (out.parent / "fit.html").read_text()
    rows = _status_rows_of(text)
    n_bad = sum(cls == "bad" for cls, _ in rows.values())
    assert f"numerical status — <span class='bad'>{n_bad} not ok</span>" in text and n_bad == 5  # overall + 4
    assert rows["digit index"][0] == "bad" and "torque-nmse-above-tol" in rows["digit index"][1]
    assert rows["digit middle"][0] == "bad" and "simulation-not-finite" in rows["digit middle"][1]


@pytest.mark.slow
def test_forces_from_the_faulty_fit_use_the_finite_digit(faulty_fit, cli):
    """A real Stage I folder (every column fit writes) feeds Stage II; the diverged digit is simply absent."""
    trial, fit = faulty_fit
    out = fit.parent / "forces"
    res = cli("-q", "forces", trial, "--from-fit", fit, "-o", out)
    assert res.code == 0, res
    s = json.loads((out / "summary.json").read_text())
    assert s["settings"]["digits_modelled"] == ["index", "ring", "little"]
    assert s["torque_source"]["fit_summary_sha256"]
    _assert_no_nan_outputs(out)


def _status_rows_of(text):
    import re

    table = text.split("<table class='numstatus'>", 1)[1].split("</table>", 1)[0]
    rows = {}
    for cls, what, status in re.findall(r"<tr class='(\w+)'><td>([^<]*)</td><td>([^<]*)</td>", table):
        rows[what] = (cls, status)
    return rows


# --------------------------------------------------------------------------------------- Stage II faults
def _fit_table(folder: Path, n=14):
    folder.mkdir(parents=True)
    t = np.linspace(0, 0.3, n)
    u = t / t[-1]
    cols = {"time": t}
    for k, j in enumerate(("mcp", "pip", "dip")):
        cols[f"index_{j}"] = 10 + 40 * u * (1 + 0.1 * k)
        cols[f"tau_index_{j}"] = 1e-3 * np.cos(np.pi * u) * (1 - 0.3 * k)
    df = pd.DataFrame(cols)
    df.loc[4, "tau_index_mcp"] = 800.0     # no tendon forces within their maxima balance 800 N m
    df.loc[9, "tau_index_pip"] = -1e6
    df.to_csv(folder / "simulated.csv", index=False)
    return folder


def test_infeasible_frames_in_summary_report_and_no_nan(cli, tmp_path):
    trial = tmp_path / "t.csv"
    write_trial_csv(make_example_trial(duration_s=0.5), trial)
    fit = _fit_table(tmp_path / "fit")
    out = tmp_path / "forces"
    res = cli("-q", "forces", trial, "--from-fit", fit, "-o", out)
    assert res.code == 0, res
    s = json.loads((out / "summary.json").read_text())
    assert s["status_counts_per_digit"]["index"]["infeasible"] == 2 and s["success"] is False
    assert sorted(round(f["time"], 4) for f in s["failed_frames"]) == sorted(
        round(float(x), 4) for x in np.linspace(0, 0.3, 14)[[4, 9]])
    f = pd.read_csv(out / "forces.csv")
    assert list(f.loc[[4, 9], "status"]) == ["index:infeasible"] * 2
    _assert_no_nan_outputs(out)
    res = cli("-q", "report", out)
    assert res.code == 0, res
    rows = _status_rows_of((out / "report.html").read_text())
    assert rows["digit index frames"] == ("bad", "infeasible: 2")
    assert rows["overall"][0] == "bad"


def test_status_rows_for_every_summary_kind():
    """The report's status table reads what each command records (montecarlo, study, folder fit)."""
    from handdyn.report import _status_rows

    mc = {"success": True, "results": {"with_passive": {"status_counts": {"optimal": 10, "infeasible": 0}},
                                       "without_passive": {"status_counts": {"optimal": 7, "max_iter": 3}}}}
    rows = {w: (st, ok) for w, st, _, ok in _status_rows(mc)}
    assert rows["with_passive sample-frames"] == ("optimal", True)
    assert rows["without_passive sample-frames"] == ("max_iter: 3", False)
    mc["results"]["without_passive"]["failures"] = {"n_samples": 5, "samples_used_by_statistics": 4,
                                                    "samples_with_failed_frames": 1,
                                                    "failure_time_s": {"first": 0.1, "last": 0.2}}
    detail = {w: (st, det, ok) for w, st, det, ok in _status_rows(mc)}["without_passive samples"]
    assert detail == ("1 with failed frames", "statistics over 4 of 5 samples; failures at t = 0.1-0.2 s", False)
    study = {"failed": {"t3": "only 4 frames with feasible tendon forces"}}
    assert _status_rows(study) == [("trial t3", "failed", "only 4 frames with feasible tendon forces", False)]
    folder_fit = {"skipped": {"bad.csv": "bad.csv: not UTF-8"}}
    assert _status_rows(folder_fit)[0][3] is False
    assert _status_rows({"command": "inverse"}) == []


# --------------------------------------------------------------------------------------- invariants
def test_energy_is_conserved_with_zero_torque():
    """No gravity, no torque: the kinetic energy of a free chain is constant (property over random states).
    A case no scipy integrator solves is checked by the energy theorem at its start state instead, and
    counted: at most 2 of them."""
    from conftest import energy_rate_residual, integrate
    from hypothesis import given, settings
    from hypothesis import strategies as st

    import handdyn
    from handdyn.core.anthropometry import hand_segments
    from handdyn.core.dynamics import ChainParams, forward_dynamics, kinetic_energy

    chain = ChainParams.from_segments(hand_segments(handdyn.load_model(), 0.19))
    unsolved = []

    @settings(max_examples=8, deadline=None)
    @given(digit=st.integers(0, 3), th=st.lists(st.floats(-0.3, 1.5), min_size=3, max_size=3),
           w=st.lists(st.floats(-6, 6), min_size=3, max_size=3))
    def check(digit, th, w):
        p = ChainParams(*(f[digit] for f in chain))
        rhs = lambda t, y: np.r_[y[3:], np.asarray(forward_dynamics(y[:3], y[3:], np.zeros(3), p))]  # noqa: E731
        sol = integrate(rhs, (0, 0.5), np.r_[th, w], rtol=1e-11, atol=1e-12)
        if sol is None:
            unsolved.append((digit, th, w))
            assert np.max(energy_rate_residual(th, w, p)) < 1e-10
            return
        e = np.asarray(kinetic_energy(sol.y[:3].T, sol.y[3:].T, p))
        assert np.abs(e - e[0]).max() <= 1e-7 * max(e[0], 1e-12)

    check()
    assert len(unsolved) <= 2, unsolved
