"""Issue 9.4: identical inputs and seeds give identical outputs (CSV byte for byte; JSON equal once the fields
that are legitimately run-specific, time stamps and wall times, are removed); every summary.json records the
version, the settings and the sha256 of its inputs.

Local vs Dask: tests/test_parallel.py already compares the Monte-Carlo engine and the task map in-process and
on a 2-worker LocalCluster bit for bit; it is not repeated here.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from handdyn.core.io import file_sha256, write_trial_csv
from handdyn.examples import make_example_trial

#: keys whose values differ between two identical runs, and why: the clock
RUN_SPECIFIC = ("created_utc",)


def _strip(obj):
    if isinstance(obj, dict):
        return {k: _strip(v) for k, v in obj.items() if k not in RUN_SPECIFIC and "wall" not in k}
    if isinstance(obj, list):
        return [_strip(v) for v in obj]
    return obj


def _compare(a: Path, b: Path) -> int:
    """Every CSV, JSON, .mot/.sto of two results folders identical (JSON up to run-specific keys); netCDF
    variables identical.  Returns the number of files compared."""
    fa = sorted(p.relative_to(a) for p in a.rglob("*") if p.is_file())
    fb = sorted(p.relative_to(b) for p in b.rglob("*") if p.is_file())
    assert fa == fb
    n = 0
    for rel in fa:
        pa, pb = a / rel, b / rel
        if rel.suffix in (".csv", ".mot", ".sto"):
            assert pa.read_bytes() == pb.read_bytes(), rel
        elif rel.suffix == ".json":
            ja, jb = json.loads(pa.read_text()), json.loads(pb.read_text())
            assert _strip(ja) == _strip(jb), rel
        elif rel.suffix == ".nc":
            import xarray as xr

            with xr.open_dataset(pa, engine="h5netcdf") as x, xr.open_dataset(pb, engine="h5netcdf") as y:
                xr.testing.assert_identical(x.load(), y.load())
        else:
            continue
        n += 1
    return n


def assert_provenance(summary: dict, inputs: dict[str, Path] | None = None):
    """version, settings and the sha256 of every input file are recorded."""
    assert summary.get("handdyn_version"), "no version"
    assert isinstance(summary.get("settings"), dict) and summary["settings"], "no settings"
    text = json.dumps(summary)
    for name, p in (inputs or {}).items():
        assert file_sha256(p) in text, f"sha256 of {name} not recorded"


@pytest.fixture(scope="module")
def trial(tmp_path_factory):
    p = tmp_path_factory.mktemp("det") / "short.csv"
    write_trial_csv(make_example_trial(duration_s=0.6), p)
    return p


def test_inverse_twice_identical(cli, tmp_path, trial):
    for k in ("a", "b"):
        assert cli("-q", "inverse", trial, "-o", tmp_path / k).code == 0
    assert _compare(tmp_path / "a", tmp_path / "b") == 5        # torques, angles, kinematics.nc, summary and hand3d.json
    assert_provenance(json.loads((tmp_path / "a" / "summary.json").read_text()), {"trial": trial})


def _fit_table(folder: Path, n=14):
    # one digit, 14 frames: the shapes of test_numerical_faults' Stage II case (compiled once for both)
    folder.mkdir()
    t = np.linspace(0, 0.3, n)
    u = t / t[-1]
    cols = {"time": t}
    for d in ("index",):
        for k, j in enumerate(("mcp", "pip", "dip")):
            cols[f"{d}_{j}"] = 10 + 45 * u ** 2 * (1 + 0.1 * k)
            cols[f"tau_{d}_{j}"] = 1e-3 * np.cos(np.pi * u) * (1 - 0.3 * k)
    pd.DataFrame(cols).to_csv(folder / "simulated.csv", index=False)
    return folder


def test_forces_twice_identical_and_provenance(cli, tmp_path, trial):
    fit = _fit_table(tmp_path / "fit")
    for k in ("a", "b"):
        res = cli("-q", "forces", trial, "--from-fit", fit, "-o", tmp_path / k)
        assert res.code == 0, res
    assert _compare(tmp_path / "a", tmp_path / "b") == 3
    assert_provenance(json.loads((tmp_path / "a" / "summary.json").read_text()),
                      {"trial": trial, "torque table": fit / "simulated.csv"})


@pytest.mark.slow
def test_montecarlo_twice_identical_and_provenance(cli, tmp_path, trial):
    for k in ("a", "b"):
        res = cli("-q", "montecarlo", trial, "-o", tmp_path / k, "--samples", "3", "--chunk", "3",
                  "--with-passive", "--seed", "7")
        assert res.code == 0, res
    assert _compare(tmp_path / "a", tmp_path / "b") >= 5
    s = json.loads((tmp_path / "a" / "summary.json").read_text())
    assert_provenance(s, {"trial": trial})
    assert s["settings"]["seed"] == 7 and s["settings"]["samples"] == 3


def test_study_summary_provenance_and_rerun_identical(cli, tmp_path, trial, monkeypatch):
    """The study's own outputs (tables, summary) are identical when rebuilt from the same records; the
    summary carries version, settings and every input file's sha256.  (The unit of work is replaced by a
    cheap deterministic one; the real one is covered by test_interrupt_resume.)"""
    from handdyn.commands import study as study_cmd

    data = tmp_path / "data"
    data.mkdir()
    for i in range(2):
        shutil.copyfile(trial, data / f"t{i}.csv")
        shutil.copyfile(trial.with_suffix(".json"), data / f"t{i}.json")
    (data / "t1.csv").write_text((data / "t1.csv").read_text() + "\n")   # distinct content, distinct checksum

    def fake_trial(task):
        name = Path(task["path"]).stem
        return {"name": name, "status": "ok", "message": "", "labels": {"movement": "grasp"},
                "config_hash": task["config_hash"], "rmse_deg": {"index_mcp": 1.0 + len(name)}}

    monkeypatch.setattr(study_cmd, "study_trial", fake_trial)
    for k in ("a", "b"):
        assert cli("-q", "study", data, "-o", tmp_path / k).code == 0
    assert _compare(tmp_path / "a", tmp_path / "b") >= 5
    s = json.loads((tmp_path / "a" / "summary.json").read_text())
    assert_provenance(s, {"t0": data / "t0.csv", "t1": data / "t1.csv"})
