"""``handdyn forces``: outputs, --from-fit, bad torque files, infeasible frames in the results folder."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from handdyn.core.io import write_trial_csv
from handdyn.examples import make_example_trial
from handdyn.core.parameters import DIGITS, JOINTS
from handdyn.stage2.tendons import moment_arm_columns, tendon_names


# In-process through the real entry point (conftest ``cli``): the solver's JIT traces are then made once per
# test process, not once per command (a fresh process spends most of a short run tracing).


@pytest.fixture(scope="module")
def trial_file(tmp_path_factory):
    d = tmp_path_factory.mktemp("trial")
    tr = make_example_trial(duration_s=0.7)
    p = d / "short_grasp.csv"
    write_trial_csv(tr, p)
    return p


def _fit_table(path: Path, n=40, digits=("index", "middle"), drop=None, rename=None):
    t = np.linspace(0, 0.5, n)
    cols = {"time": t}
    u = t / t[-1]
    for i, d in enumerate(digits):
        for k, j in enumerate(JOINTS):
            cols[f"{d}_{j}"] = 10 + 50 * u ** 2 * (1 + 0.1 * k)
            cols[f"tau_{d}_{j}"] = 1e-3 * np.cos(np.pi * u) * (1 - 0.3 * k)
    df = pd.DataFrame(cols)
    if drop:
        df = df.drop(columns=[drop])
    if rename:
        df = df.rename(columns=rename)
    path.mkdir(parents=True, exist_ok=True)
    df.to_csv(path / "simulated.csv", index=False)
    return path


def test_forces_from_inverse_dynamics(cli, trial_file, tmp_path):
    out = tmp_path / "f"
    r = cli("forces", trial_file, "-o", out, "-q")
    assert r.code == 0, r.err
    df = pd.read_csv(out / "forces.csv")
    names = [f"{d}_{t}" for d in DIGITS for t in tendon_names(d)]
    assert list(df.columns) == ["time", "status"] + names
    assert (df["status"] == "optimal").all()
    F = df[names].to_numpy()
    assert np.isfinite(F).all() and (F >= 0).all()
    ma = pd.read_csv(out / "moment_arms.csv")
    assert list(ma.columns) == ["time"] + moment_arm_columns()
    assert (ma["index_fdp_mcp"] > 0).all() and (ma["index_edc_mcp"] < 0).all()
    s = json.loads((out / "summary.json").read_text())
    assert s["status_counts"]["optimal"] == 4 * len(df) and s["success"]
    assert set(s["peak_force_N"]) == set(names)
    assert s["input"]["sha256"] and s["handdyn_version"]
    assert s["settings"]["form"] == "printed" and s["settings"]["passive_mcp_torque"] is True
    assert s["settings"]["specific_tension_N_cm2"] == 30.0
    assert s["max_equation_residual"] < 1e-9
    assert "printed_vs_variant_relative_gap" in s and s["objective_Pa2"]["per_frame"]["max"] > 0
    assert (out / "forces_index.png").stat().st_size > 0 and (out / "forces_digits.png").stat().st_size > 0
    # an existing folder is refused without --force
    r2 = cli("forces", trial_file, "-o", out, "-q")
    assert r2.code == 2 and "force" in r2.err


def test_forces_from_fit_and_no_passive(cli, trial_file, tmp_path):
    fit = _fit_table(tmp_path / "fit")
    out = tmp_path / "g"
    r = cli("forces", trial_file, "-o", out, "--from-fit", fit, "--no-passive", "-q")
    assert r.code == 0, r.err
    df = pd.read_csv(out / "forces.csv")
    assert len(df) == 40 and "index_fdp" in df and "ring_fdp" not in df
    s = json.loads((out / "summary.json").read_text())
    assert s["torque_source"]["torques"] == "stage I fit"
    assert s["settings"]["passive_mcp_torque"] is False
    assert s["settings"]["digits_modelled"] == ["index", "middle"]


@pytest.mark.parametrize("kind", ["drop", "rename"])
def test_torque_file_with_wrong_columns(cli, trial_file, tmp_path, kind):
    kw = {"drop": "tau_middle_pip"} if kind == "drop" else {"rename": {"tau_index_dip": "torque_index_dip"}}
    fit = _fit_table(tmp_path / "fit", **kw)
    r = cli("forces", trial_file, "-o", tmp_path / "h", "--from-fit", fit, "-q")
    assert r.code == 2
    line = r.err.strip()
    assert "simulated.csv" in line and "Traceback" not in r.err
    if kind == "drop":
        assert "tau_middle_pip" in line
    else:
        assert "torque_index_dip" in line
    assert not (tmp_path / "h").exists()


def test_infeasible_frame_is_reported_in_the_results(cli, trial_file, tmp_path):
    fit = _fit_table(tmp_path / "fit", n=12, digits=("index",))
    df = pd.read_csv(fit / "simulated.csv")
    df.loc[5, "tau_index_mcp"] = 800.0          # no force within F_max can balance this
    df.to_csv(fit / "simulated.csv", index=False)
    out = tmp_path / "i"
    r = cli("forces", trial_file, "-o", out, "--from-fit", fit, "-q")
    assert r.code == 0, r.err
    f = pd.read_csv(out / "forces.csv")
    assert f.loc[5, "status"] == "index:infeasible"
    assert f.loc[5, ["index_fdp", "index_edc"]].isna().all()     # empty cells, never a fake solution
    assert (f.drop(index=5)["status"] == "optimal").all()
    s = json.loads((out / "summary.json").read_text())
    assert s["status_counts"]["infeasible"] == 1 and not s["success"]
    assert s["failed_frames"][0]["status"] == "infeasible" and s["failed_frames"][0]["residual"] > 0
