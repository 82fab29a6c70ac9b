"""``handdyn fit --controller central --inputs K`` on a folder of synthetic trials (maps learned without the
trial), then on one trial with the folder's controller.json; bad input exits 2 with one line."""

import json

import numpy as np
import pandas as pd

import handdyn  # noqa: F401
from handdyn.commands.fit import run_fit
from handdyn.core.io import write_trial_csv
from handdyn.stage1.synthetic import make_synthetic_trials


# Few LM iterations and starts: this test checks the plumbing (maps, outputs, the single-trial path), the
# identification itself is tested in test_stage1_central.py.
FAST = """[stage1.lm]
n_starts = 1
iterations = 3
equation_error_candidates = 1
closed_loop_start = false
"""


def test_fit_central_folder_then_file(tmp_path):
    (tmp_path / "fast.toml").write_text(FAST)
    src = tmp_path / "trials"
    src.mkdir()
    for s in make_synthetic_trials(3, seed=11, T_range=(1.0, 1.0)):
        write_trial_csv(s.trial, src / f"{s.trial.name}.csv")
    out = tmp_path / "out"
    run_fit(src, out, cut="none", controller="central", inputs=1, model_path=tmp_path / "fast.toml")
    summ = json.loads((out / "summary.json").read_text())
    c = summ["central"]
    assert summ["controller"] == "central" and c["inputs"] == 1 and c["n_trials"] == 3
    assert c["cross_validation"] == "leave-one-trial-out"      # synthetic trials share one subject label
    df = pd.read_csv(out / "central" / "fits.csv")
    assert len(df) == 12 and np.isfinite(df.filter(like="rmse_").to_numpy()).all()
    ctl = json.loads((out / "controller.json").read_text())
    assert ctl["inputs"] == 1 and len(ctl["map"]["mean"]) == 72 and len(ctl["trials"]) == 3
    one = tmp_path / "one"
    f = sorted(src.glob("*.csv"))[0]
    run_fit(f, one, cut="none", controller="central", inputs=2, map_path=out / "controller.json",
            model_path=tmp_path / "fast.toml")
    s1 = json.loads((one / "summary.json").read_text())
    assert s1["controller"] == "central" and len(s1["z"]) == 2
    assert set(s1["rmse_deg"]) == {"index", "middle", "ring", "little"}
    assert all(np.isfinite(v) for d in s1["rmse_deg"].values() for v in d.values())
    sim = pd.read_csv(one / "simulated.csv")
    assert {"time", "index_mcp", "tau_little_dip", "measured_ring_pip"} <= set(sim.columns)


def test_fit_central_bad_input(cli, tmp_path):
    s = make_synthetic_trials(1, seed=3, T_range=(1.0, 1.0))[0]
    write_trial_csv(s.trial, tmp_path / "syn.csv")
    for args, msg in ((["--controller", "central"], "--inputs"),
                      (["--controller", "central", "--inputs", "2"], "--map"),
                      (["--inputs", "2"], "central only"),
                      (["--controller", "middle"], "--controller"),
                      (["--controller", "central", "--inputs", "2", "--map", str(tmp_path / "nope.json")], "map")):
        r = cli("fit", str(tmp_path / "syn.csv"), "-o", str(tmp_path / "o"), *args)
        assert r.code == 2 and msg in r.err and "Traceback" not in r.err, (args, r)
