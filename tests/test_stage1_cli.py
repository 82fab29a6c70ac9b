"""``handdyn fit`` on a synthetic trial file and, when ../shared/data is present, on real reach-to-grasp
recordings (fitting a few qualifying digits)."""

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

import handdyn  # noqa: F401
from handdyn.commands.fit import run_fit
from handdyn.core.io import write_trial_csv
from handdyn.errors import OutputError
from handdyn.stage1.synthetic import make_synthetic_trials

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"


def test_fit_cli_outputs(tmp_path):
    s = make_synthetic_trials(1, seed=3, T_range=(1.0, 1.0))[0]
    write_trial_csv(s.trial, tmp_path / "syn.csv")
    out = tmp_path / "out"
    run_fit(tmp_path / "syn.csv", out, cut="none")
    summ = json.loads((out / "summary.json").read_text())
    for d in ("index", "middle", "ring", "little"):
        assert set(summ["rmse_deg"][d]) == {"mcp", "pip", "dip"}
        assert summ["digits"][d]["params"]["kp_flex"]["unit"] == "N m/rad"
        assert summ["digits"][d]["status"]
    assert summ["input"]["sha256"] and summ["smoothing"]["lowpass_hz"] == 5.0 and summ["handdyn_version"]
    assert "rk4_1step" in summ["inverse_simulation"]["index"]
    df = pd.read_csv(out / "simulated.csv")
    for c in ("time", "index_mcp", "tau_index_mcp", "tau_flex_index_mcp", "tau_ext_index_mcp", "tau_star_little_dip"):
        assert c in df.columns
    np.testing.assert_allclose(df["tau_index_pip"], df["tau_flex_index_pip"] + df["tau_ext_index_pip"], atol=1e-15)
    # issue 18: the reported RMSE is the RMSE of every row of simulated.csv (before a digit's onset the
    # model holds its posture), to the CSV's precision; nothing of the window is left out of it
    for d, rec in summ["rmse_deg"].items():
        for j, v in rec.items():
            err = df[f"{d}_{j}"].to_numpy() - df[f"measured_{d}_{j}"].to_numpy()
            assert v == pytest.approx(np.sqrt(np.mean(err**2)), abs=1e-6)
        dig = summ["digits"][d]
        assert dig["window_frames"] == len(df) and dig["pre_onset_frames"] == int(df[f"active_{d}"].eq(0).sum())
        assert dig["pre_onset_motion_deg"] <= 2.0
    for fig in ("trajectories.png", "angles.png", "torque_components.png"):
        assert (out / fig).stat().st_size > 1000
    with pytest.raises(OutputError):
        run_fit(tmp_path / "syn.csv", out, cut="none")


@pytest.mark.skipif(not (DATA / "reach-to-grasp").is_dir(), reason="../shared/data/reach-to-grasp not present")
def test_fit_real_reach_to_grasp_folder(tmp_path):
    src = DATA / "reach-to-grasp"
    # a few recordings with qualifying digits (found by the selection rule; the test re-checks it)
    names = ["s1_o4-harness-tied_r4.csv", "s3_o3-screwdriver_r3.csv", "s4_o3-screwdriver_r2.csv"]
    folder = tmp_path / "in"
    folder.mkdir()
    for n in names:
        (folder / n).symlink_to(src / n)
    out = tmp_path / "out"
    run_fit(folder, out, hand_length=190.0, quiet=True)
    summ = json.loads((out / "summary.json").read_text())
    assert summ["selection_counts"]["digit_trials"] == 12
    assert summ["n_digit_fits"] == summ["selection_counts"]["qualifying"] >= 1
    fits = pd.read_csv(out / "fits.csv")
    rm = fits[["rmse_mcp", "rmse_pip", "rmse_dip"]].to_numpy()
    assert np.isfinite(rm).all() and rm.mean() < 5.0          # the source's worst joint mean was 3.73 deg
    assert summ["grand_mean_rmse_deg"] == pytest.approx(rm.mean())
    assert (out / "table_rmse.csv").exists()
