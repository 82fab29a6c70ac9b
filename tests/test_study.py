"""Issue 5: the study pipeline (Stage I fit, Stage II forces, invariants) on generated and real data,
resumable, grouped by any label."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from conftest import shared_data


@pytest.fixture(scope="module")
def generated_folder(tmp_path_factory):
    from handdyn.core.io import write_trial_csv
    from handdyn.stage1.synthetic import make_synthetic_trials

    folder = tmp_path_factory.mktemp("gen")
    for i, st in enumerate(make_synthetic_trials(4, seed=11)):
        tr = st.trial.with_(subject=f"p{i // 2}", movement="grasp" if i % 2 == 0 else "pinch", name=f"g{i}")
        write_trial_csv(tr, folder / f"g{i}.csv")
    return folder


def test_study_on_generated_data_is_complete_and_resumable(generated_folder, tmp_path):
    from handdyn.commands.study import run_study

    out = tmp_path / "study"
    s = run_study(generated_folder, out, mode="quiet")
    assert s["n_trials"] == 4 and s["n_ok"] == 4, s.get("failed")
    for name in ("table_3_1_rmse.csv", "table_3_2_invariants.csv", "per_trial.csv", "summary.json",
                 "fig_3_6_pvaf.png"):
        assert (out / name).exists(), name
    recs = {p.stem: json.loads(p.read_text()) for p in (out / "trials").glob("*.json")}
    assert len(recs) == 4
    for r in recs.values():
        rm = [v for v in r["rmse_deg"].values() if v is not None]
        assert len(rm) == 12 and max(rm) < 1.5, r["rmse_deg"]  # synthetic: the model can track it
        assert r["invariants"]["angles"]["pvaf_leading"] >= 94.0
        # issue 18: Stage II and the invariants cover the whole analysis window (held posture before an onset)
        assert r["force_frames"] == r["n_frames"], (r["force_frames"], r["n_frames"])
    import pandas as pd

    t31 = pd.read_csv(out / "table_3_1_rmse.csv")
    assert set(t31["movement"]) == {"grasp", "pinch"}
    # a re-run finds every trial done and changes nothing
    before = {k: (out / "trials" / f"{k}.json").read_bytes() for k in recs}
    s2 = run_study(generated_folder, out, mode="quiet")
    assert s2["n_ok"] == 4
    assert all((out / "trials" / f"{k}.json").read_bytes() == v for k, v in before.items())


@pytest.mark.shared_data
def test_study_on_real_subset_grouped_by_object(tmp_path):
    from handdyn.commands.study import run_study

    src = shared_data("reach-to-grasp")
    folder = tmp_path / "real"
    folder.mkdir()
    for name in ("s4_o3-screwdriver_r1", "s4_o1-scissors_r1"):
        shutil.copyfile(src / f"{name}.csv", folder / f"{name}.csv")
    out = tmp_path / "study"
    s = run_study(folder, out, group="object", hand_length=181.4, mode="quiet",
                  name_pattern=r"s(?P<subject>\d+)_o\d-(?P<object>[a-z-]+)_r")
    assert s["n_ok"] == 2, s.get("failed")
    recs = [json.loads(p.read_text()) for p in (out / "trials").glob("*.json")]
    assert {r["labels"]["object"] for r in recs} == {"screwdriver", "scissors"}
    for r in recs:
        assert all(np.isfinite(v) for v in r["rmse_deg"].values() if v is not None)
        assert 1 <= r["invariants"]["angles"]["n_invariants"] <= 12
