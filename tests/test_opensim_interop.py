"""Issue 8: .mot/.sto written by handdyn open in OpenSim 4.6 with the right labels and units, and .mot/.sto
written by OpenSim are read by handdyn."""

from __future__ import annotations

import numpy as np
import pytest

from handdyn.core.io import read_trial, write_mot

osim = pytest.importorskip("opensim", reason="the PyPI 'opensim' package (test extra) is not installed")


def test_handdyn_mot_opens_in_opensim(tmp_path):
    t = np.linspace(0, 1, 25)
    cols = {f"{d}_{j}": 10 + 40 * t * (i + 1) / 4 for i, d in enumerate(("index", "middle"))
            for j in ("mcp", "pip", "dip")}
    p = tmp_path / "sim.mot"
    write_mot(p, t, cols, in_degrees=True, name="simulated")
    tab = osim.TimeSeriesTable(str(p))
    assert list(tab.getColumnLabels()) == list(cols)
    assert tab.getNumRows() == t.size
    assert tab.getTableMetaDataAsString("inDegrees") == "yes"
    got = np.array([tab.getDependentColumn("middle_pip")[i] for i in range(t.size)])
    np.testing.assert_allclose(got, cols["middle_pip"], rtol=1e-7)
    st = osim.Storage(str(p))
    assert st.isInDegrees()


def test_handdyn_sto_forces_open_in_opensim(tmp_path):
    t = np.linspace(0, 1, 10)
    cols = {"index_fdp": 0.5 + t, "index_fds": 0.2 + 0 * t}
    p = tmp_path / "forces.sto"
    write_mot(p, t, cols, in_degrees=False, name="tendon forces", kind="sto", metadata={"units": "N"})
    tab = osim.TimeSeriesTable(str(p))
    assert list(tab.getColumnLabels()) == ["index_fdp", "index_fds"]
    assert tab.getTableMetaDataAsString("units") == "N"
    assert tab.getTableMetaDataAsString("inDegrees") == "no"
    np.testing.assert_allclose([tab.getDependentColumn("index_fdp")[i] for i in range(10)], cols["index_fdp"])


def test_opensim_written_file_reads_in_handdyn(tmp_path):
    t = np.linspace(0, 1, 30)
    tab = osim.TimeSeriesTable()
    tab.setColumnLabels(osim.StdVectorString(["2mcp_flexion", "pip2_flexion", "dip_2_flexion", "wrist_flex"]))
    for ti in t:
        tab.appendRow(float(ti), osim.RowVector([0.2 + 0.8 * ti, 0.1 + 0.7 * ti, 0.05 + 0.3 * ti, 0.0]))
    tab.addTableMetaDataString("inDegrees", "no")
    p = tmp_path / "opensim.sto"
    osim.STOFileAdapter.write(tab, str(p))
    tr = read_trial(p, hand_length_mm=190)
    assert tr.digits_complete == ("index",)
    np.testing.assert_allclose(np.degrees(tr.angles[:, 0, 0]), np.degrees(0.2 + 0.8 * t), rtol=1e-9)
    # and the same through OpenSim's legacy Storage writer (.mot)
    st = osim.Storage(str(p))
    mot = tmp_path / "legacy.mot"
    st.printResult(st, "legacy", str(tmp_path), -1.0, ".mot")
    assert mot.exists()
    tr2 = read_trial(mot, hand_length_mm=190)
    np.testing.assert_allclose(np.degrees(tr2.angles[:, 0, 1]), np.degrees(0.1 + 0.7 * t), atol=1e-4)
