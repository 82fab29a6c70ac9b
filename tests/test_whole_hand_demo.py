"""Issue 20, items 5 and 6: the whole hand in the demo and in 3-D.

1. The bundled whole-hand example (``data/example_whole_hand.csv``) is what the project's generator makes
   (:func:`handdyn.examples.make_whole_hand_example`): regenerating it gives the bundled numbers.
2. The demo runs the whole hand on it (inverse dynamics, the Stage I fit of every chain, Stage II forces):
   every degree of freedom of the fit within 1 deg RMSE (a generated trial with 0.5 deg noise), digits 2-5
   solved on every frame, the thumb reported without a network.
3. The joint positions of the 3-D view (:func:`handdyn.model.kinematics.chain_points`) are Pinocchio's
   forward kinematics of the URDF the project writes from the same model; the ``hand3d.json`` that inverse
   and fit write is those positions of the angles they report.
"""

from __future__ import annotations

import json
from importlib import resources

import numpy as np
import pandas as pd
import pytest

from handdyn.model import hand_to_urdf, load_hand_model
from handdyn.model.kinematics import chain_points, hand_view

HAND_M = 0.185


@pytest.fixture(scope="module")
def whole_hand():
    return load_hand_model("whole-hand")


def test_bundled_whole_hand_example_is_the_generators(whole_hand):
    from handdyn.examples import make_whole_hand_example

    cols, meta = make_whole_hand_example()
    data = resources.files("handdyn").joinpath("data")
    bundled = pd.read_csv(data.joinpath("example_whole_hand.csv"))
    assert list(bundled.columns) == list(cols)
    for c, v in cols.items():
        np.testing.assert_allclose(bundled[c].to_numpy(), v, atol=1.5e-6, err_msg=c)   # CSV: 6 decimals
    assert json.loads(data.joinpath("example_whole_hand.json").read_text()) == meta
    # every modelled column and the glove's unmodelled ones
    assert set(whole_hand.columns) | set(whole_hand.unmodelled_columns) == set(cols) - {"time"}


def test_demo_runs_the_whole_hand(demo_run, whole_hand):
    code, err, out = demo_run
    assert code == 0, err
    steps = json.loads((out / "demo.json").read_text())["steps"]
    assert {"whole-hand inverse", "whole-hand fit", "whole-hand forces"} <= set(steps)
    fit = json.loads((out / "whole-hand" / "fit" / "summary.json").read_text())
    assert set(fit["rmse_deg"]) == set(whole_hand.chain_names)
    worst = max(v for c in fit["rmse_deg"].values() for v in c.values())
    assert worst < 1.0, fit["rmse_deg"]
    forces = json.loads((out / "whole-hand" / "forces" / "summary.json").read_text())
    assert list(forces["not_computed"]) == ["thumb"]
    for d in ("index", "middle", "ring", "little"):
        counts = forces["status_counts_per_digit"][d]
        assert counts["optimal"] == sum(counts.values()) > 0, (d, counts)


def test_chain_points_are_pinocchios_forward_kinematics(whole_hand):
    pin = pytest.importorskip("pinocchio", reason="Pinocchio (package pin) is not installed")
    pm = pin.buildModelFromXML(hand_to_urdf(whole_hand, HAND_M))
    pd_ = pm.createData()
    rng = np.random.default_rng(4)
    for _ in range(5):
        q_model = {c.name: rng.uniform(-1.0, 1.0, c.n_joints) for c in whole_hand.chains}
        q = np.zeros(pm.nq)
        for c in whole_hand.chains:
            for k, j in enumerate(c.joints):
                q[pm.joints[pm.getJointId(f"{c.name}_{j.name}")].idx_q] = q_model[c.name][k]
        pin.forwardKinematics(pm, pd_, q)
        for c in whole_hand.chains:
            pts = chain_points(whole_hand, c.name, q_model[c.name], HAND_M)
            assert pts.shape == (c.n_joints + 1, 3)
            for k, j in enumerate(c.joints):
                np.testing.assert_allclose(pts[k], pd_.oMi[pm.getJointId(f"{c.name}_{j.name}")].translation,
                                           atol=1e-12)
            # the tip: the last segment's length along its x axis
            last = pd_.oMi[pm.getJointId(f"{c.name}_{c.joints[-1].name}")]
            L = whole_hand.segment_arrays(c, HAND_M)["length"][-1]
            np.testing.assert_allclose(pts[-1], last.translation + last.rotation[:, 0] * L, atol=1e-12)


def test_hand3d_files_are_the_reported_angles(demo_run, whole_hand):
    """inverse writes the smoothed angles' positions, fit the measured and the simulated ones, in mm."""
    _, _, out = demo_run
    for sub, labels in (("inverse", ("measured",)), ("fit", ("measured", "simulated"))):
        folder = out / "whole-hand" / sub
        view = json.loads((folder / "hand3d.json").read_text())
        assert tuple(view["series"]) == labels and view["chains"] == list(whole_hand.chain_names)
        table = pd.read_csv(folder / ("angles.csv" if sub == "inverse" else "simulated.csv"))
        t = table["time"].to_numpy()
        f = len(view["time"]) // 2
        row = int(np.argmin(np.abs(t - view["time"][f])))
        assert abs(t[row] - view["time"][f]) < 1e-4
        hl = view["hand_length_mm"] / 1e3
        for label in labels:
            prefix = "measured_" if (sub == "fit" and label == "measured") else ""
            for i, c in enumerate(whole_hand.chains):
                th = np.radians([table[f"{prefix}{c.name}_{j.name}"][row] for j in c.joints])
                np.testing.assert_allclose(view["series"][label][f][i], 1e3 * chain_points(whole_hand, i, th, hl),
                                           atol=2e-3)


def test_hand_view_marks_missing_frames_and_subsamples(whole_hand):
    t = np.arange(1000) / 120.0
    th = np.zeros((1000, 4))
    th[10, 2] = np.nan
    v = hand_view(whole_hand, HAND_M, None, t, {"measured": {1: th}}, max_frames=500)
    assert len(v["time"]) == 500 and v["chains"] == ["index"]
    assert v["series"]["measured"][5] == [None]           # frame 10 of the input, a NaN angle
    assert v["series"]["measured"][4][0][-1] == pytest.approx(
        (1e3 * chain_points(whole_hand, 1, np.zeros(4), HAND_M)[-1]).round(3).tolist())
