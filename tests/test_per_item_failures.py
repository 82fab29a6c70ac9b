"""Issue 24.4: in the commands that aggregate many items (folder fits, the time-function comparison, the
study's opt-in analyses), one item's numerical failure is recorded and never discards the other items'
results."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest


def _digit_fits(rmse_middle_a: float) -> pd.DataFrame:
    """fits.csv rows of two trials: trial a's middle digit fit diverged (``rmse_middle_a``, NaN or inf)."""
    rows = []
    for trial, base in (("a", 1.0), ("b", 2.0)):
        for k, d in enumerate(("index", "middle", "ring", "little")):
            v = rmse_middle_a if (trial == "a" and d == "middle") else base + 0.1 * k
            rows.append({"trial": trial, "digit": d, "rmse_mcp": v, "rmse_pip": base + 0.1 * k,
                         "rmse_dip": base + 0.1 * k})
    return pd.DataFrame(rows)


@pytest.mark.parametrize("bad", [math.nan, math.inf])
def test_table_2_2_leaves_a_diverged_fit_out_and_counts_it(bad):
    from handdyn.commands.fit import table_2_2

    tab = table_2_2(_digit_fits(bad))
    frame = tab["frame"].set_index("joint")
    # the diverged MCP of trial a leaves trial b's value, with n = 1 and no SD (an empty cell, not -1)
    assert frame.loc["MCP", "middle_mean"] == pytest.approx(2.1) and frame.loc["MCP", "middle_n"] == 1
    assert frame.loc["MCP", "middle_sd"] == ""
    assert tab["json"]["middle"]["mcp"] == {"mean": pytest.approx(2.1), "sd": None, "n": 1, "n_not_finite": 1}
    # the other cells keep both trials
    assert frame.loc["PIP", "middle_mean"] == pytest.approx(1.6) and frame.loc["PIP", "middle_n"] == 2
    finite = _digit_fits(bad)[["rmse_mcp", "rmse_pip", "rmse_dip"]].to_numpy().ravel()
    assert tab["grand_mean"] == pytest.approx(finite[np.isfinite(finite)].mean())
    assert "-1" not in tab["frame"].astype(str).to_numpy()


def test_family_table_compares_only_digit_trials_finite_in_every_family():
    from handdyn.commands.compare_time_functions import family_table

    rows = []
    for fam, off in (("gamma", 0.0), ("lognormal", 0.5)):
        for trial in ("a", "b", "c"):
            rows.append({"family": fam, "trial": trial, "digit": "index", "rmse_mcp": 1.0 + off,
                         "nmse_mcp": 0.01, "rmse_mean": 1.0 + off, "nmse_max": 0.01,
                         "aic": 10.0 + off, "bic": 12.0 + off})
    df = pd.DataFrame(rows)
    df.loc[(df.family == "lognormal") & (df.trial == "b"), ["rmse_mcp", "rmse_mean", "aic", "bic"]] = np.nan
    tab = family_table(df, tol=0.1).set_index("family")
    # b diverged under lognormal: it leaves both families' sums (sums over different sets would not compare)
    assert list(tab["n_digit_trials"]) == [2, 2]
    assert tab.loc["gamma", "aic_sum"] == 20.0 and tab.loc["lognormal", "aic_sum"] == 21.0
    assert tab.loc["lognormal", "delta_bic"] == 1.0 and tab.loc["gamma", "best_bic_count"] == 2
    assert list(tab["n_not_finite"]) == [0, 1]
    assert np.isfinite(tab.select_dtypes("number").to_numpy(float)).all()


def test_study_keeps_its_tables_when_an_opt_in_analysis_cannot_be_made(tmp_path, monkeypatch):
    """Too few trials with four fitted digits for the central maps: recorded as a failed analysis beside
    the time-function comparison, which is kept; a bad --central-inputs is still bad input."""
    import handdyn.commands.compare_time_functions as ctf
    import handdyn.commands.fit as fit
    from handdyn.commands.study import _extra_analyses, run_study
    from handdyn.errors import InputError
    from handdyn.report import _status_rows

    def too_few(folder, out, **kw):
        raise InputError("the central controller needs trials with all four digits fitted; 1 found")

    monkeypatch.setattr(ctf, "run_compare", lambda folder, out, **kw: {"table": [{"family": "gamma"}]})
    monkeypatch.setattr(fit, "run_fit", too_few)
    ex = _extra_analyses(tmp_path, tmp_path, model_path=None, cut="auto", hand_length=None, glob="*", limit=None,
                         time_functions=True, central_inputs=2)
    assert ex["time_functions"]["status"] == "ok" and ex["time_functions"]["table"] == [{"family": "gamma"}]
    assert ex["central"]["status"] == "failed" and "1 found" in ex["central"]["message"]
    assert ex["extra_failed"] == {"central": ex["central"]["message"]}
    assert ("analysis central", "failed", ex["central"]["message"], False) in _status_rows(ex)
    (tmp_path / "t.csv").write_text("time,index_mcp,index_pip,index_dip\n0,1,2,3\n")
    with pytest.raises(InputError, match="--central-inputs"):
        run_study(tmp_path, tmp_path / "out", central_inputs=-1, mode="quiet")
    assert not (tmp_path / "out").exists()          # refused before any trial is run
