"""Issue 9.3: faults of the output location.  A read-only or impossible location and a full disk (ENOSPC,
injected into the writers) give one clear line and exit code 2; no partial folder is left, and with
``--force`` the previous results folder survives a failed write untouched."""

from __future__ import annotations

import errno
import json
import os
import shutil
from pathlib import Path

import numpy as np
import pytest

HEADER = "time,index_mcp,index_pip,index_dip"


@pytest.fixture(scope="module")
def trial(tmp_path_factory):
    d = tmp_path_factory.mktemp("trial")
    t = np.linspace(0, 0.5, 40)
    u = t / t[-1]
    rows = [f"{a:.4f},{20 + 40 * b:.3f},{15 + 30 * b:.3f},{5 + 10 * b:.3f}" for a, b in zip(t, u)]
    p = d / "t.csv"
    p.write_text("\n".join([HEADER, *rows]) + "\n")
    p.with_suffix(".json").write_text(json.dumps({"hand_length_mm": 190}))
    return p


def _one_line(res, *frags):
    assert res.code == 2, res
    assert "Traceback" not in res.err and "internal error" not in res.err, res.err
    lines = [ln for ln in res.err.splitlines() if ln.strip()]
    assert len(lines) == 1, res.err
    for f in frags:
        assert f in lines[0], (f, lines[0])


def _no_partial(folder: Path):
    left = [p.name for p in folder.iterdir()
            if ".partial-" in p.name or ".tmp-" in p.name or p.name.endswith(".tmp") or ".old-" in p.name]
    assert not left, left


def _tree(folder: Path) -> dict:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


@pytest.mark.parametrize("command", ["inverse", "fit", "forces", "montecarlo", "study", "demo", "report"])
def test_output_under_a_regular_file(cli, tmp_path, trial, command):
    """``-o somefile/out``: impossible whoever runs the tests (root included)."""
    blocker = tmp_path / "somefile"
    blocker.write_text("not a folder")
    out = blocker / "out"
    if command == "study":
        args = ["study", trial.parent, "-o", out]
    elif command == "demo":
        args = ["demo", "-o", out]
    elif command == "report":
        res_dir = tmp_path / "res"
        res_dir.mkdir()
        (res_dir / "summary.json").write_text('{"command": "inverse"}')
        args = ["report", res_dir, "-o", blocker / "r.html"]
    else:
        args = [command, trial, "-o", out]
    _one_line(cli("-q", *args), "somefile")
    assert blocker.read_text() == "not a folder"
    _no_partial(tmp_path)


def test_read_only_parent(cli, tmp_path, trial):
    if os.geteuid() == 0:
        pytest.skip("running as root: permissions do not stop writes (the regular-file and ENOSPC tests cover "
                    "the same code paths)")
    parent = tmp_path / "ro"
    parent.mkdir()
    parent.chmod(0o500)
    try:
        _one_line(cli("-q", "inverse", trial, "-o", parent / "out"), "ro/out")
        assert list(parent.iterdir()) == []
    finally:
        parent.chmod(0o700)


def _enospc(*_a, **_k):
    raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))


@pytest.mark.parametrize("writer", ["csv", "json", "netcdf", "png", "rename"])
def test_full_disk_keeps_previous_results(cli, tmp_path, trial, monkeypatch, writer):
    out = tmp_path / "out"
    assert cli("-q", "inverse", trial, "-o", out).code == 0
    before = _tree(out)
    import h5netcdf
    import pandas as pd
    from matplotlib.figure import Figure

    from handdyn.core import results

    if writer == "csv":
        monkeypatch.setattr(pd.DataFrame, "to_csv", _enospc)
    elif writer == "json":
        monkeypatch.setattr(Path, "write_text", _enospc)
    elif writer == "netcdf":
        monkeypatch.setattr(h5netcdf, "File", _enospc)      # the file of the netCDF writer (core.netcdf)
    elif writer == "png":
        monkeypatch.setattr(Figure, "savefig", _enospc)
    else:  # the final rename of the finished folder into place
        real = os.replace

        def replace(src, dst):
            if ".partial-" in str(src):
                _enospc()
            return real(src, dst)

        monkeypatch.setattr(results.os, "replace", replace)
    res = cli("-q", "inverse", trial, "-o", out, "--force")
    _one_line(res, "out", "No space left on device")
    assert _tree(out) == before, "the previous results folder was changed by a failed write"
    _no_partial(tmp_path)


def test_full_disk_without_previous_results_leaves_nothing(cli, tmp_path, trial, monkeypatch):
    import pandas as pd

    monkeypatch.setattr(pd.DataFrame, "to_csv", _enospc)
    out = tmp_path / "new"
    _one_line(cli("-q", "inverse", trial, "-o", out), "new", "No space left")
    assert not out.exists()
    _no_partial(tmp_path)


def test_report_full_disk(cli, tmp_path, monkeypatch):
    res_dir = tmp_path / "res"
    res_dir.mkdir()
    (res_dir / "summary.json").write_text('{"command": "inverse"}')
    from handdyn.core import atomic

    # the report is written through the package's one atomic write; the full disk shows when it is flushed
    monkeypatch.setattr(atomic.os, "fsync", _enospc)
    _one_line(cli("-q", "report", res_dir), "report.html", "No space left")
    assert sorted(p.name for p in res_dir.iterdir()) == ["summary.json"]


def test_study_full_disk_keeps_finished_records(cli, tmp_path, trial, monkeypatch):
    """A study whose record store fills up stops with one line (exit 2); the records written before are
    intact and a re-run on a healthy disk finishes only the rest."""
    from handdyn.analysis import study as S
    from handdyn.commands import study as study_cmd

    data = tmp_path / "data"
    data.mkdir()
    for i in range(3):
        shutil.copyfile(trial, data / f"t{i}.csv")
        shutil.copyfile(trial.with_suffix(".json"), data / f"t{i}.json")
    calls = []

    def fake_trial(task):  # the study's unit of work, replaced by a cheap deterministic one
        calls.append(Path(task["path"]).stem)
        return {"name": Path(task["path"]).stem, "status": "ok", "message": "", "labels": {"movement": "grasp"},
                "config_hash": task["config_hash"], "rmse_deg": {"index_mcp": 1.0}}

    monkeypatch.setattr(study_cmd, "study_trial", fake_trial)
    real = S.atomic_write_json
    n = {"writes": 0}

    def flaky(path, obj):
        n["writes"] += 1
        if n["writes"] == 2:
            _enospc()
        return real(path, obj)

    monkeypatch.setattr(S, "atomic_write_json", flaky)
    out = tmp_path / "out"
    _one_line(cli("-q", "study", data, "-o", out), "t1.json", "No space left")
    assert sorted(p.name for p in (out / "trials").iterdir()) == ["t0.json"]
    assert not (out / "summary.json").exists()
    monkeypatch.setattr(S, "atomic_write_json", real)
    calls.clear()
    res = cli("-q", "study", data, "-o", out)
    assert res.code == 0, res
    assert calls == ["t1", "t2"]
    assert json.loads((out / "summary.json").read_text())["n_trials"] == 3
    _no_partial(out)
    _no_partial(out / "trials")
